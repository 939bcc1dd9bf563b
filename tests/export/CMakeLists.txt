ct4d_add_test(export_ct_series_test SOURCES ct_series_test.cpp LIBS ct4d_export ct4d_imageio DCMTK::dcmdata TIMEOUT 120)
ct4d_add_test(export_registration_test SOURCES registration_test.cpp LIBS ct4d_export DCMTK::dcmdata TIMEOUT 60)
# C-STORE to real peers on loopback (storescp, Orthanc): delivery, and a node that is
# down, refuses the association, drops the connection mid-series or refuses one
# instance, each queued, reported and delivered exactly once by a later retry.
find_package(Python3 COMPONENTS Interpreter)
if(Python3_Interpreter_FOUND AND TARGET ct4d)
  add_test(NAME Export.SendToStorescpAndOrthanc
           COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/send_test.py $<TARGET_FILE:ct4d>)
  set_tests_properties(Export.SendToStorescpAndOrthanc PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 300 LABELS "export;send")
endif()
ct4d_add_test(export_outbox_test SOURCES outbox_test.cpp LIBS ct4d_export TIMEOUT 60)
ct4d_add_test(export_hu_calibration_test SOURCES hu_calibration_test.cpp LIBS ct4d_export ct4d_phantom_model TIMEOUT 60)
ct4d_add_test(export_dicom_text_test SOURCES dicom_text_test.cpp LIBS ct4d_export TIMEOUT 60)
target_include_directories(export_dicom_text_test PRIVATE ${PROJECT_SOURCE_DIR}/export/src)
