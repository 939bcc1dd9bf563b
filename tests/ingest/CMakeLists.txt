ct4d_add_test(ct4d_ingest_tests SOURCES rpm_test.cpp varian_test.cpp ingest_test.cpp LIBS ct4d_ingest TIMEOUT 120)
