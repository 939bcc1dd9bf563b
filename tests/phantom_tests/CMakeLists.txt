ct4d_add_test(phantom_model_test SOURCES model_test.cpp LIBS ct4d_phantom_model TIMEOUT 120)
