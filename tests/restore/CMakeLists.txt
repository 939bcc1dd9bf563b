ct4d_add_test(ct4d_restore_tests
  SOURCES bspline_test.cpp restore_test.cpp method_experiment_test.cpp
  LIBS ct4d_restore_internal ct4d_phantom_model
  TIMEOUT 600)
target_include_directories(ct4d_restore_tests PRIVATE ${PROJECT_SOURCE_DIR}/tests/recon)
