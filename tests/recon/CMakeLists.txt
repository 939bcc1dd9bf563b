ct4d_add_test(ct4d_recon_tests
  SOURCES fft_test.cpp projector_test.cpp fdk_test.cpp fdk_weights_test.cpp fdk_plan_test.cpp fdk_motion_test.cpp
  LIBS ct4d_recon_internal ct4d_phantom_model
  TIMEOUT 300)
if(CT4D_HAVE_CUDA)
  ct4d_add_test(ct4d_device_projector_tests SOURCES device_projector_test.cpp LIBS ct4d_recon ct4d_phantom_model CUDA::cudart)
endif()

# Our FDK against RTK's (itk-rtk from PyPI); skipped where it is not importable, failed
# there where references are required (CI=true, CT4D_REQUIRE_REFERENCES=1).
add_executable(ct4d_recon_rtk_dump rtk_dump.cpp)
target_link_libraries(ct4d_recon_rtk_dump PRIVATE ct4d_recon ct4d_phantom_model GTest::gtest)
target_include_directories(ct4d_recon_rtk_dump PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
find_package(Python3 COMPONENTS Interpreter QUIET)
if(Python3_Interpreter_FOUND)
  add_test(NAME recon_fdk_vs_rtk COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/rtk_compare.py $<TARGET_FILE:ct4d_recon_rtk_dump>)
  set_tests_properties(recon_fdk_vs_rtk PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 LABELS "rtk;reference")
endif()
