add_library(ct4d_sorting
  src/extrema.cpp
  src/binning.cpp
  src/signals.cpp
  src/cine.cpp
  src/output.cpp
  src/run.cpp)
target_include_directories(ct4d_sorting PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(ct4d_sorting PUBLIC ct4d_core PRIVATE opencv_core opencv_imgproc opencv_imgcodecs)
ct4d_warnings(ct4d_sorting)
