# The ingest stage: vendor projection files, acquisition XML, RPM traces, planning CT.
add_library(ct4d_ingest
  src/util.cpp
  src/rpm.cpp
  src/varian.cpp
  src/intensity.cpp
  src/sha256.cpp
  src/acquisition.cpp
  src/dicom.cpp)
target_include_directories(ct4d_ingest PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(ct4d_ingest SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})
target_link_libraries(ct4d_ingest PUBLIC ct4d_core PRIVATE DCMTK::dcmdata nlohmann_json::nlohmann_json)
ct4d_warnings(ct4d_ingest)
