ct4d_add_test(export_ct_series_test SOURCES ct_series_test.cpp LIBS ct4d_export ct4d_imageio DCMTK::dcmdata TIMEOUT 120)
ct4d_add_test(export_registration_test SOURCES registration_test.cpp LIBS ct4d_export DCMTK::dcmdata TIMEOUT 60)
