ct4d_add_test(export_ct_series_test SOURCES ct_series_test.cpp LIBS ct4d_export DCMTK::dcmdata TIMEOUT 120)
ct4d_add_test(export_hu_calibration_test SOURCES hu_calibration_test.cpp LIBS ct4d_export ct4d_phantom_model TIMEOUT 60)
