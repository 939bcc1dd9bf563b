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
if(TARGET ct4d_phantom_writer AND TARGET ct4d_ingest)
  ct4d_add_test(ct4d_sorting_cine_tests
    SOURCES cine_test.cpp
    LIBS ct4d_sorting ct4d_ingest ct4d_phantom_writer
    TIMEOUT 300)
endif()
# `ct4d sort` on an acquisition written by the phantom and read by `ct4d ingest`.
if(TARGET ct4d_pipeline_base AND TARGET ct4d_phantom_writer AND TARGET ct4d_ingest AND TARGET ct4d_imageio)
  ct4d_add_test(ct4d_sorting_cli_tests
    SOURCES cli_sort_test.cpp ${PROJECT_SOURCE_DIR}/pipeline/cmd_sort.cpp ${PROJECT_SOURCE_DIR}/pipeline/cmd_ingest.cpp
    LIBS ct4d_sorting ct4d_ingest ct4d_phantom_writer ct4d_pipeline_base ct4d_imageio
    TIMEOUT 300)
  target_include_directories(ct4d_sorting_cli_tests PRIVATE ${PROJECT_SOURCE_DIR}/pipeline)
endif()
