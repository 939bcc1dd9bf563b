ct4d_add_test(phantom_model_test SOURCES model_test.cpp LIBS ct4d_phantom_model TIMEOUT 120)
if(TARGET ct4d_phantom_writer AND TARGET ct4d_ingest)
  ct4d_add_test(phantom_acquisition_test SOURCES acquisition_test.cpp
                LIBS ct4d_phantom_writer ct4d_ingest ct4d_imageio DCMTK::dcmdata TIMEOUT 300)
  # RTK's Varian readers on the phantom's folder (about 30 s, mostly importing itk).
  # One label only: ct4d_add_test hands a label list to gtest_discover_tests unescaped,
  # which would read its second element as a property name.
  ct4d_add_test(phantom_rtk_check_test SOURCES rtk_check_test.cpp LIBS ct4d_phantom_writer LABELS reference TIMEOUT 300)
endif()
if(TARGET ct4d AND TARGET ct4d_phantom_writer)
  # The CLI: a tiny acquisition with overrides, and a bad key refused with exit code 2.
  set(_d ${CMAKE_CURRENT_BINARY_DIR}/cli_phantom)
  add_test(NAME phantom_cli_tiny
           COMMAND sh -c "rm -rf '${_d}' '${_d}_bad' && \
'$<TARGET_FILE:ct4d>' phantom --preset tiny --out '${_d}' --seed 3 --set views=16 --set planning_ct=false && \
test -f '${_d}/acquisition/Proj_00015.hnd' && test ! -e '${_d}/acquisition/Proj_00016.hnd' && \
test -f '${_d}/truth/views.csv' && grep -q '\"seed\": 3' '${_d}/phantom.json' && \
{ '$<TARGET_FILE:ct4d>' phantom --preset tiny --out '${_d}_bad' --set no_such_key=1; test $? -eq 2; } && \
test ! -e '${_d}_bad' && rm -rf '${_d}'")
  set_tests_properties(phantom_cli_tiny PROPERTIES TIMEOUT 120)
endif()
