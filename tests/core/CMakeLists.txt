ct4d_add_test(ct4d_core_tests SOURCES geometry_test.cpp volume_test.cpp xml_lite_test.cpp LIBS ct4d_core)
