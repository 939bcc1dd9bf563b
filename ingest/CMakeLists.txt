# The ingest stage: vendor projection files, acquisition XML, RPM traces, planning CT.
add_library(ct4d_ingest
  src/util.cpp
  src/rpm.cpp
  src/varian.cpp
  src/intensity.cpp
  src/sha256.cpp
  src/acquisition.cpp
  src/dicom.cpp
  src/align_itk.cpp)
target_include_directories(ct4d_ingest PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(ct4d_ingest SYSTEM PRIVATE ${DCMTK_INCLUDE_DIRS})
target_link_libraries(ct4d_ingest PUBLIC ct4d_core PRIVATE DCMTK::dcmdata nlohmann_json::nlohmann_json)
# XXH3 of the run records' content hashes (sha256.cpp), header only (libxxhash-dev).
find_path(XXHASH_INCLUDE_DIR xxhash.h REQUIRED)
target_include_directories(ct4d_ingest SYSTEM PRIVATE ${XXHASH_INCLUDE_DIR})
# ITK's registration framework for the planning CT's rigid alignment (align_itk.cpp only).
find_package(ITK REQUIRED COMPONENTS ITKCommon ITKTransform ITKImageGrid ITKMetricsv4 ITKOptimizersv4 ITKRegistrationMethodsv4)
target_include_directories(ct4d_ingest SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
target_link_libraries(ct4d_ingest PRIVATE ${ITK_LIBRARIES})
ct4d_warnings(ct4d_ingest)
