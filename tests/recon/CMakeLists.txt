ct4d_add_test(ct4d_recon_tests
  SOURCES fft_test.cpp projector_test.cpp fdk_test.cpp
  LIBS ct4d_recon_internal ct4d_phantom_model
  TIMEOUT 300)
