ct4d_add_test(ct4d_pipeline_tests SOURCES settings_test.cpp cli_test.cpp cli_export_test.cpp cli_fdk_test.cpp
              LIBS ct4d_pipeline_base ct4d_imageio DCMTK::dcmdata)
target_include_directories(ct4d_pipeline_tests SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})
add_dependencies(ct4d_pipeline_tests ct4d)
target_compile_definitions(ct4d_pipeline_tests PRIVATE CT4D_BIN="$<TARGET_FILE:ct4d>")
