add_library(ct4d_core
  src/errors.cpp
  src/file_io.cpp
  src/utf8.cpp
  src/volume.cpp
  src/projections.cpp
  src/signal.cpp
  src/geometry.cpp
  src/xml_lite.cpp
  src/parallel.cpp
  src/backend.cpp)
target_include_directories(ct4d_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/include)
target_link_libraries(ct4d_core PUBLIC Threads::Threads)
ct4d_warnings(ct4d_core)
if(CT4D_HAVE_CUDA)
  target_compile_definitions(ct4d_core PRIVATE CT4D_HAVE_CUDA)
  target_link_libraries(ct4d_core PUBLIC CUDA::cudart)
  target_compile_definitions(ct4d_core PUBLIC CT4D_BUILT_WITH_CUDA=1)
endif()
