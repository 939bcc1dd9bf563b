# Helpers shared by every folder.

# Finds GoogleTest: the installed package (Debian, Ubuntu), else builds it from
# /usr/src/googletest (the GPU machine has the sources there).
macro(ct4d_find_gtest)
  find_package(GTest QUIET)
  if(NOT TARGET GTest::gtest_main)
    if(EXISTS /usr/src/googletest/CMakeLists.txt)
      set(INSTALL_GTEST OFF CACHE BOOL "" FORCE)
      set(BUILD_GMOCK ON CACHE BOOL "" FORCE)
      add_subdirectory(/usr/src/googletest ${CMAKE_BINARY_DIR}/_googletest EXCLUDE_FROM_ALL)
      if(NOT TARGET GTest::gtest_main)
        add_library(GTest::gtest_main ALIAS gtest_main)
        add_library(GTest::gtest ALIAS gtest)
      endif()
      if(TARGET gmock AND NOT TARGET GTest::gmock)
        add_library(GTest::gmock ALIAS gmock)
      endif()
    else()
      message(FATAL_ERROR "GoogleTest not found (no package, no /usr/src/googletest)")
    endif()
  endif()
  include(GoogleTest)
endmacro()

# ct4d_add_test(NAME SOURCES a.cpp b.cu LIBS x y [LABELS l] [TIMEOUT s])
# One GoogleTest binary; its tests are listed when ctest runs (never at build time,
# so listing never touches CUDA).
function(ct4d_add_test name)
  cmake_parse_arguments(T "" "TIMEOUT" "SOURCES;LIBS;LABELS" ${ARGN})
  add_executable(${name} ${T_SOURCES})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest_main Threads::Threads)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests/common)
  target_compile_definitions(${name} PRIVATE CT4D_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                                             CT4D_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 300)
  endif()
  set(props TIMEOUT ${T_TIMEOUT})
  if(T_LABELS)
    list(APPEND props LABELS "${T_LABELS}")
  endif()
  gtest_discover_tests(${name} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60 PROPERTIES ${props})
endfunction()

function(ct4d_warnings target)
  target_compile_options(${target} PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-Wall -Wextra -Wno-unused-parameter>)
endfunction()
