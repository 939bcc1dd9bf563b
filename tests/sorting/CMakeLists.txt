ct4d_add_test(ct4d_sorting_tests
  SOURCES synthetic_test.cpp
  LIBS ct4d_sorting
  TIMEOUT 120)
