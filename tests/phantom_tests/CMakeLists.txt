ct4d_add_test(phantom_model_test SOURCES model_test.cpp LIBS ct4d_phantom_model TIMEOUT 120)
if(TARGET ct4d_phantom_writer AND TARGET ct4d_ingest)
  ct4d_add_test(phantom_acquisition_test SOURCES acquisition_test.cpp
                LIBS ct4d_phantom_writer ct4d_ingest ct4d_imageio DCMTK::dcmdata TIMEOUT 300)
endif()
