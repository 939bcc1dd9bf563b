# The ct4d executable: CLI, settings, logging and the subcommands.
# Each stage engineer adds its cmd_<name>.cpp to CT4D_COMMANDS and its library to the link.
set(CT4D_COMMANDS cmd_foundation.cpp)
foreach(cmd phantom ingest info sort fdk align restore export send run watch bench)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_${cmd}.cpp)
    list(APPEND CT4D_COMMANDS cmd_${cmd}.cpp)
  endif()
endforeach()

add_library(ct4d_pipeline_base STATIC settings.cpp settings_table.cpp log.cpp outputs.cpp csv.cpp volume_label.cpp)
target_include_directories(ct4d_pipeline_base PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(ct4d_pipeline_base PUBLIC ct4d_core yaml-cpp spdlog::spdlog nlohmann_json::nlohmann_json)
ct4d_warnings(ct4d_pipeline_base)

add_executable(ct4d main.cpp cli.cpp inputs.cpp ${CT4D_COMMANDS})
target_compile_definitions(ct4d PRIVATE CT4D_VERSION="${PROJECT_VERSION}")
target_link_libraries(ct4d PRIVATE ct4d_pipeline_base CLI11::CLI11 ct4d_imageio)
foreach(lib ct4d_ingest ct4d_sorting ct4d_recon ct4d_restore ct4d_export ct4d_phantom_writer ct4d_phantom_model)
  if(TARGET ${lib})
    target_link_libraries(ct4d PRIVATE ${lib})
  endif()
endforeach()
ct4d_warnings(ct4d)
# `ct4d run` calls scripts/report.py for the quality against a phantom's truth.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_run.cpp)
  set_source_files_properties(cmd_run.cpp PROPERTIES COMPILE_DEFINITIONS CT4D_REPORT_SCRIPT="${PROJECT_SOURCE_DIR}/scripts/report.py")
endif()
set_target_properties(ct4d PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
# `ct4d bench` runs bench/ct4d_bench.py and names the commit it was built from (git
# describe, rewritten at every build by cmake/GitDescribe.cmake; "unknown" without git).
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_bench.cpp)
  set(CT4D_COMMIT_HEADER ${CMAKE_BINARY_DIR}/generated/ct4d_commit.h)
  add_custom_target(ct4d_commit_header
                    COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DOUT=${CT4D_COMMIT_HEADER}
                            -P ${PROJECT_SOURCE_DIR}/cmake/GitDescribe.cmake
                    BYPRODUCTS ${CT4D_COMMIT_HEADER}
                    COMMENT "ct4d: commit of the build")
  add_dependencies(ct4d ct4d_commit_header)
  target_include_directories(ct4d PRIVATE ${CMAKE_BINARY_DIR}/generated)
  set_source_files_properties(cmd_bench.cpp PROPERTIES COMPILE_DEFINITIONS
                              CT4D_BENCH_SCRIPT="${PROJECT_SOURCE_DIR}/bench/ct4d_bench.py")
endif()
# `ct4d watch`: Boost.Asio (event loop, signals, timers, inotify) and Boost.Interprocess
# (file locks), both header-only.
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_watch.cpp)
  find_package(Boost 1.71 REQUIRED)
  find_package(Threads REQUIRED)
  target_link_libraries(ct4d PRIVATE Boost::headers Threads::Threads)
endif()
