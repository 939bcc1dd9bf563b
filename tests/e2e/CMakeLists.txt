# End to end: the ct4d executable through every stage on the tiny phantom, output
# checked with independent tools (pydicom, dciodvfy, ITK's Python reader).
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND)
  add_test(NAME E2E.TinyPhantomThroughEveryStage
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/chain_test.py $<TARGET_FILE:ct4d>)
  set_tests_properties(E2E.TinyPhantomThroughEveryStage PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600 LABELS e2e)
endif()
# `ct4d run`: killed during the restore and resumed, repeated, a setting changed (4 bins,
# few restore iterations); two CPU workers against one, and a failing phase; restore.prior mc-fdk (3 bins); and the whole 10-phase run of the tiny phantom, every restored
# phase better than its prior and its FDK, then `ct4d rerun` of one phase.
if(Python3_Interpreter_FOUND)
  add_test(NAME E2E.RunResumesAfterKill
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/run_test.py $<TARGET_FILE:ct4d> ${PROJECT_SOURCE_DIR} resume)
  set_tests_properties(E2E.RunResumesAfterKill PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 LABELS "e2e;run")
  add_test(NAME E2E.RunPhasesAsClusterTasks
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/run_test.py $<TARGET_FILE:ct4d> ${PROJECT_SOURCE_DIR} cluster)
  set_tests_properties(E2E.RunPhasesAsClusterTasks PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 LABELS "e2e;run")
  add_test(NAME E2E.RunPhasesOnWorkers
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/run_test.py $<TARGET_FILE:ct4d> ${PROJECT_SOURCE_DIR} workers)
  set_tests_properties(E2E.RunPhasesOnWorkers PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 400 LABELS "e2e;run")
  add_test(NAME E2E.RunWithTheMotionCompensatedPrior
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/run_test.py $<TARGET_FILE:ct4d> ${PROJECT_SOURCE_DIR} mc)
  set_tests_properties(E2E.RunWithTheMotionCompensatedPrior PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 700 LABELS "e2e;run")
  add_test(NAME E2E.TinyPhantomRunEveryPhase
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/run_test.py $<TARGET_FILE:ct4d> ${PROJECT_SOURCE_DIR} full)
  set_tests_properties(E2E.TinyPhantomRunEveryPhase PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 1500 LABELS "e2e;slow;run")
endif()
# `ct4d watch`: five acquisitions (two corrupt) into an inbox watched by two services;
# SIGTERM in the middle of a run, then a restart that resumes it. And the five through a
# service that delivers to an Orthanc on loopback (skipped without Orthanc, except in CI).
if(Python3_Interpreter_FOUND)
  add_test(NAME E2E.WatchInbox
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/watch_test.py $<TARGET_FILE:ct4d>)
  set_tests_properties(E2E.WatchInbox PROPERTIES TIMEOUT 600 LABELS "e2e;run")
  add_test(NAME E2E.WatchInboxDeliversToOrthanc
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/watch_test.py $<TARGET_FILE:ct4d> orthanc)
  set_tests_properties(E2E.WatchInboxDeliversToOrthanc PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 600 LABELS "e2e;run;send")
endif()
# `ct4d bench --case quick` (about 2 minutes on 2 cores): the table, the plot and sane
# figures; plastimatch and RTK measured where installed, else rows that say why.
if(Python3_Interpreter_FOUND)
  add_test(NAME E2E.BenchQuick COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/bench_test.py $<TARGET_FILE:ct4d>)
  set_tests_properties(E2E.BenchQuick PROPERTIES TIMEOUT 900 LABELS "e2e;slow;bench")
endif()
# bench/plot_time_error.py: a sweep table to its SVG, refusals named (a second).
if(Python3_Interpreter_FOUND)
  add_test(NAME Bench.PlotTimeError COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/plot_test.py ${PROJECT_SOURCE_DIR})
  set_tests_properties(Bench.PlotTimeError PROPERTIES TIMEOUT 60 LABELS bench)
endif()
