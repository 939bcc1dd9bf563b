# End to end: the ct4d executable through every stage on the tiny phantom, output
# checked with independent tools (pydicom, dciodvfy, ITK's Python reader).
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME E2E.TinyPhantomThroughEveryStage
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/chain_test.py $<TARGET_FILE:ct4d>)
  set_tests_properties(E2E.TinyPhantomThroughEveryStage PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600 LABELS e2e)
endif()
# The restore of every phase of the tiny phantom, each better than its prior and its FDK.
if(Python3_Interpreter_FOUND)
  add_test(NAME E2E.TinyPhantomRestoreEveryPhase
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/restore_test.py $<TARGET_FILE:ct4d> ${PROJECT_SOURCE_DIR})
  set_tests_properties(E2E.TinyPhantomRestoreEveryPhase PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1500 LABELS "e2e;slow")
endif()
