# The ingest stage: vendor projection files, acquisition XML, RPM traces, planning CT.
add_library(ct4d_ingest
  src/util.cpp
  src/rpm.cpp)
target_include_directories(ct4d_ingest PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(ct4d_ingest PUBLIC ct4d_core)
ct4d_warnings(ct4d_ingest)
