# The export stage: DICOM CT series (DCMTK).
add_library(ct4d_export src/ct_series.cpp src/registration.cpp src/send.cpp src/hu_calibration.cpp src/dicom_text.cpp)
target_include_directories(ct4d_export PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(ct4d_export PUBLIC ct4d_core PRIVATE DCMTK::dcmdata DCMTK::dcmnet DCMTK::dcmtls nlohmann_json::nlohmann_json Threads::Threads)
ct4d_warnings(ct4d_export)
