ct4d_add_test(ct4d_sorting_tests
  SOURCES synthetic_test.cpp
  LIBS ct4d_sorting
  TIMEOUT 120)
if(TARGET ct4d_ingest)
  ct4d_add_test(ct4d_sorting_real_tests
    SOURCES rpm_real_test.cpp
    LIBS ct4d_sorting ct4d_ingest
    TIMEOUT 120)
endif()
if(TARGET ct4d_phantom_model)
  ct4d_add_test(ct4d_sorting_phantom_tests
    SOURCES phantom_test.cpp
    LIBS ct4d_sorting ct4d_phantom_model
    TIMEOUT 300)
endif()
if(TARGET ct4d_phantom_writer)
  ct4d_add_test(ct4d_sorting_cine_tests
    SOURCES cine_test.cpp
    LIBS ct4d_sorting ct4d_phantom_writer
    TIMEOUT 300)
endif()
