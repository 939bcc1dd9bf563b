ct4d_add_test(ct4d_pipeline_tests SOURCES settings_test.cpp cli_test.cpp csv_test.cpp cli_export_test.cpp cli_fdk_test.cpp
              LIBS ct4d_pipeline_base ct4d_imageio DCMTK::dcmdata)
target_include_directories(ct4d_pipeline_tests SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})
add_dependencies(ct4d_pipeline_tests ct4d)
target_compile_definitions(ct4d_pipeline_tests PRIVATE CT4D_BIN="$<TARGET_FILE:ct4d>")

# The ct4d command against hostile paths, full disks (a tmpfs the test mounts; skipped
# where mounting is not allowed) and usage errors.
ct4d_add_test(ct4d_reliability_tests SOURCES reliability_test.cpp LIBS ct4d_pipeline_base LABELS cli TIMEOUT 300)
add_dependencies(ct4d_reliability_tests ct4d)
target_compile_definitions(ct4d_reliability_tests PRIVATE CT4D_BIN="$<TARGET_FILE:ct4d>")
