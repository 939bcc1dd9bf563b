# Benchmarks of the recon stage (speed beside error). Not tests: run by hand or on the
# GPU machine; results go to bench/RESULTS.md with card and commit.
if(TARGET ct4d_recon AND TARGET ct4d_phantom_model)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/bench_fdk_cpu.cpp)
    add_executable(bench_fdk_cpu bench_fdk_cpu.cpp)
    target_link_libraries(bench_fdk_cpu PRIVATE ct4d_recon ct4d_phantom_model)
    ct4d_warnings(bench_fdk_cpu)
  endif()
  if(CT4D_HAVE_CUDA)
    add_executable(bench_recon_gpu bench_recon_gpu.cpp)
    target_link_libraries(bench_recon_gpu PRIVATE ct4d_recon_internal ct4d_phantom_model CUDA::cudart)
    ct4d_warnings(bench_recon_gpu)
  endif()
endif()

# Ingest speed (ingest/): decode MB/s and the whole ingest of 680 HND views.
if(TARGET ct4d_ingest)
  add_executable(ingest_bench ingest_bench.cpp)
  target_link_libraries(ingest_bench PRIVATE ct4d_ingest)
  target_compile_definitions(ingest_bench PRIVATE CT4D_SHARED_DIR="${PROJECT_SOURCE_DIR}/../shared")
  ct4d_warnings(ingest_bench)
endif()
