# The synthetic 4D breathing phantom.
# ct4d_phantom_model: compute only (ct4d_core), builds in the core-only build too.
add_library(ct4d_phantom_model src/model.cpp)
target_include_directories(ct4d_phantom_model PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(ct4d_phantom_model PUBLIC ct4d_core)
ct4d_warnings(ct4d_phantom_model)

if(NOT CT4D_CORE_ONLY AND EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/src/writer.cpp)
  add_library(ct4d_phantom_writer src/hnd_encode.cpp src/rtimage_encode.cpp src/writer.cpp src/presets.cpp)
  target_include_directories(ct4d_phantom_writer PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
  target_link_libraries(ct4d_phantom_writer PUBLIC ct4d_phantom_model PRIVATE ct4d_export ct4d_imageio ct4d_recon)
  ct4d_warnings(ct4d_phantom_writer)
endif()
