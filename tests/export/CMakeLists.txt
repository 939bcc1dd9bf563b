ct4d_add_test(export_ct_series_test SOURCES ct_series_test.cpp LIBS ct4d_export DCMTK::dcmdata TIMEOUT 120)
