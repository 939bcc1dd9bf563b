ct4d_add_test(ct4d_core_tests SOURCES geometry_test.cpp volume_test.cpp xml_lite_test.cpp file_io_test.cpp parallel_test.cpp LIBS ct4d_core)

add_executable(ct4d_geometry_dump geometry_dump.cpp)
target_link_libraries(ct4d_geometry_dump PRIVATE ct4d_core)
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME Geometry.MatchesRtkReference
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/rtk_geometry_check.py $<TARGET_FILE:ct4d_geometry_dump>)
  set_tests_properties(Geometry.MatchesRtkReference PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 LABELS "rtk;reference")
endif()
