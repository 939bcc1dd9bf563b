ct4d_add_test(ct4d_ingest_tests SOURCES rpm_test.cpp varian_test.cpp ingest_test.cpp ct_series_test.cpp
              LIBS ct4d_ingest DCMTK::dcmdata TIMEOUT 120)
target_include_directories(ct4d_ingest_tests SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})

# Mutation fuzzing of every parser (100000 inputs per parser).
ct4d_add_test(ct4d_ingest_fuzz SOURCES fuzz_test.cpp LIBS ct4d_ingest DCMTK::dcmdata LABELS fuzz TIMEOUT 300)
target_include_directories(ct4d_ingest_fuzz SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})

# The same fuzz test with the ingest sources rebuilt under AddressSanitizer and
# UndefinedBehaviorSanitizer, 100000 inputs per parser (label sanitize).
# Off by default in the plain build (it doubles the ingest compile time); CI turns it on.
option(CT4D_INGEST_FUZZ_SANITIZE "Build ct4d_ingest_fuzz_asan (ASan+UBSan fuzz of the ingest parsers)" OFF)
if(CT4D_INGEST_FUZZ_SANITIZE OR CT4D_SANITIZE)
  get_target_property(_ingest_sources ct4d_ingest SOURCES)
  # The planning CT's alignment is ITK's registration on volumes, no parser: left out.
  list(FILTER _ingest_sources EXCLUDE REGEX "align_itk")
  list(TRANSFORM _ingest_sources PREPEND ${PROJECT_SOURCE_DIR}/ingest/)
  # core's sources too (the XML reader the acquisition XML goes through), instrumented.
  get_target_property(_core_sources ct4d_core SOURCES)
  list(TRANSFORM _core_sources PREPEND ${PROJECT_SOURCE_DIR}/core/)
  list(APPEND _ingest_sources ${_core_sources})
  add_executable(ct4d_ingest_fuzz_asan fuzz_test.cpp ${_ingest_sources})
  target_link_libraries(ct4d_ingest_fuzz_asan PRIVATE ct4d_core DCMTK::dcmdata nlohmann_json::nlohmann_json
                                                      GTest::gtest_main Threads::Threads)
  target_compile_definitions(ct4d_ingest_fuzz_asan PRIVATE CT4D_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
  gtest_discover_tests(ct4d_ingest_fuzz_asan TEST_PREFIX "asan." DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 900 LABELS sanitize)
  target_include_directories(ct4d_ingest_fuzz_asan PRIVATE ${PROJECT_SOURCE_DIR}/ingest/include ${PROJECT_SOURCE_DIR}/ingest/src
                             ${PROJECT_SOURCE_DIR}/tests/common)
  target_include_directories(ct4d_ingest_fuzz_asan SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})
  target_compile_definitions(ct4d_ingest_fuzz_asan PRIVATE CT4D_FUZZ_DEFAULT_ITERATIONS=100000)
  # The unit tests too, under the same sanitizers.
  add_executable(ct4d_ingest_tests_asan rpm_test.cpp varian_test.cpp ingest_test.cpp ct_series_test.cpp ${_ingest_sources})
  target_link_libraries(ct4d_ingest_tests_asan PRIVATE ct4d_core DCMTK::dcmdata nlohmann_json::nlohmann_json
                                                       GTest::gtest_main Threads::Threads)
  target_include_directories(ct4d_ingest_tests_asan PRIVATE ${PROJECT_SOURCE_DIR}/ingest/include ${PROJECT_SOURCE_DIR}/ingest/src
                             ${PROJECT_SOURCE_DIR}/tests/common)
  target_include_directories(ct4d_ingest_tests_asan SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})
  target_compile_definitions(ct4d_ingest_tests_asan PRIVATE CT4D_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
  target_compile_options(ct4d_ingest_tests_asan PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer
                                                        -fno-sanitize-recover=undefined -O1 -g)
  target_link_options(ct4d_ingest_tests_asan PRIVATE -fsanitize=address,undefined)
  gtest_discover_tests(ct4d_ingest_tests_asan TEST_PREFIX "asan." DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60
                       PROPERTIES TIMEOUT 300 LABELS sanitize)
  target_compile_options(ct4d_ingest_fuzz_asan PRIVATE -fsanitize=address,undefined -fno-omit-frame-pointer
                                                       -fno-sanitize-recover=undefined -O1 -g)
  target_link_options(ct4d_ingest_fuzz_asan PRIVATE -fsanitize=address,undefined)
endif()

# The ingest against RTK's own Varian readers (geometry, half-fan side, row and column
# order); skipped (exit 77) where itk-rtk is not importable.
add_executable(ct4d_ingest_rtk_dump rtk_dump.cpp)
target_link_libraries(ct4d_ingest_rtk_dump PRIVATE ct4d_ingest)
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME ingest_against_rtk COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/rtk_ingest_compare.py
                                           $<TARGET_FILE:ct4d_ingest_rtk_dump>)
  set_tests_properties(ingest_against_rtk PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 LABELS "rtk;reference")
endif()

# `ct4d ingest` / `ct4d info` end to end on the tiny phantom.
if(TARGET ct4d AND TARGET ct4d_phantom_writer)
  add_test(NAME ingest_cli COMMAND sh ${CMAKE_CURRENT_SOURCE_DIR}/cli_ingest_test.sh $<TARGET_FILE:ct4d>)
  set_tests_properties(ingest_cli PROPERTIES TIMEOUT 120 LABELS cli)
endif()

# Half-fan side and angle direction proved by reconstructing the phantom (needs the
# phantom writer and the recon stage).
if(TARGET ct4d_phantom_writer AND TARGET ct4d_recon)
  ct4d_add_test(ct4d_ingest_phantom_tests SOURCES halffan_phantom_test.cpp rtimage_phantom_test.cpp
                LIBS ct4d_ingest ct4d_phantom_writer ct4d_recon ct4d_imageio TIMEOUT 300)
endif()

# Rigid alignment of the planning CT (ITK registration) on analytic phantoms.
if(TARGET ct4d_phantom_model)
  ct4d_add_test(ct4d_ingest_align_tests SOURCES align_test.cpp LIBS ct4d_ingest ct4d_phantom_model TIMEOUT 300)
endif()
