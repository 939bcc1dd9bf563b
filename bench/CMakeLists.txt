# Benchmarks of the recon stage (speed beside error). Not tests: run by hand or on the
# GPU machine; results go to bench/RESULTS.md with card and commit.
if(TARGET ct4d_recon AND TARGET ct4d_phantom_model)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench_fdk_cpu.cpp)
    add_executable(bench_fdk_cpu bench_fdk_cpu.cpp)
    target_link_libraries(bench_fdk_cpu PRIVATE ct4d_recon ct4d_phantom_model)
    ct4d_warnings(bench_fdk_cpu)
  endif()
  add_executable(bench_projector_cpu bench_projector_cpu.cpp)
  target_link_libraries(bench_projector_cpu PRIVATE ct4d_recon ct4d_phantom_model)
  ct4d_warnings(bench_projector_cpu)
  add_executable(bench_packing_cost bench_packing_cost.cpp)
  target_link_libraries(bench_packing_cost PRIVATE ct4d_recon ct4d_phantom_model)
  ct4d_warnings(bench_packing_cost)
  if(CT4D_HAVE_CUDA)
    # fdk_bench_cuda.cu drives recon's FdkGpu (private headers of ct4d_recon_internal).
    add_executable(bench_recon_gpu bench_recon_gpu.cpp fdk_bench_cuda.cu)
    target_link_libraries(bench_recon_gpu PRIVATE ct4d_recon_internal ct4d_phantom_model CUDA::cudart CUDA::cufft)
    ct4d_warnings(bench_recon_gpu)
  endif()
endif()

# The restore: one evaluation by part and one phase, beside its error (CPU or CUDA).
if(TARGET ct4d_restore AND TARGET ct4d_phantom_model)
  add_executable(bench_restore bench_restore.cpp)
  target_link_libraries(bench_restore PRIVATE ct4d_restore_internal ct4d_phantom_model)
  if(CT4D_HAVE_CUDA)
    target_compile_definitions(bench_restore PRIVATE CT4D_BENCH_CUDA=1)
    target_link_libraries(bench_restore PRIVATE CUDA::cudart)
  endif()
  ct4d_warnings(bench_restore)
endif()

# The compute of a whole 10-phase run (prior FDK, each phase's FDK and restore) on one device.
if(TARGET ct4d_restore AND TARGET ct4d_phantom_model)
  add_executable(bench_phases bench_phases.cpp)
  target_link_libraries(bench_phases PRIVATE ct4d_restore ct4d_recon ct4d_phantom_model)
  ct4d_warnings(bench_phases)
endif()

# Ingest speed (ingest/): decode MB/s and the whole ingest of 680 HND views.
if(TARGET ct4d_ingest)
  add_executable(ingest_bench ingest_bench.cpp)
  target_link_libraries(ingest_bench PRIVATE ct4d_ingest)
  target_compile_definitions(ingest_bench PRIVATE CT4D_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
  ct4d_warnings(ingest_bench)
endif()

# Export speed (export/): 10 phases of 512x512x200 written as DICOM, then sent by C-STORE
# (bench/export_bench.sh starts a loopback Orthanc).
if(TARGET ct4d_export)
  add_executable(export_bench export_bench.cpp)
  target_link_libraries(export_bench PRIVATE ct4d_export)
  ct4d_warnings(export_bench)
endif()
