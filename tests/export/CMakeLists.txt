ct4d_add_test(export_ct_series_test SOURCES ct_series_test.cpp LIBS ct4d_export DCMTK::dcmdata TIMEOUT 120)
ct4d_add_test(export_hu_calibration_test SOURCES hu_calibration_test.cpp LIBS ct4d_export ct4d_phantom_model TIMEOUT 60)
ct4d_add_test(export_dicom_text_test SOURCES dicom_text_test.cpp LIBS ct4d_export TIMEOUT 60)
target_include_directories(export_dicom_text_test PRIVATE ${PROJECT_SOURCE_DIR}/export/src)
