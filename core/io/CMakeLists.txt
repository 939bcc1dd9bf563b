# Image I/O through ITK: the only ITK user besides tests. Full build only.
add_library(ct4d_imageio image_io_itk.cpp)
target_include_directories(ct4d_imageio PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_include_directories(ct4d_imageio SYSTEM PRIVATE ${ITK_INCLUDE_DIRS})
target_link_libraries(ct4d_imageio PUBLIC ct4d_core PRIVATE ${ITK_LIBRARIES})
ct4d_warnings(ct4d_imageio)
