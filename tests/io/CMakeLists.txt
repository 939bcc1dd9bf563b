ct4d_add_test(ct4d_io_tests SOURCES image_io_test.cpp LIBS ct4d_imageio)
