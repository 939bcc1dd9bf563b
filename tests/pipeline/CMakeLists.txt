ct4d_add_test(ct4d_pipeline_tests SOURCES settings_test.cpp cli_test.cpp LIBS ct4d_pipeline_base)
add_dependencies(ct4d_pipeline_tests ct4d)
target_compile_definitions(ct4d_pipeline_tests PRIVATE CT4D_BIN="$<TARGET_FILE:ct4d>")
