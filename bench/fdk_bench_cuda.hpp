#pragma once
/// @file fdk_bench_cuda.hpp
/// Device-side timings of the CUDA FDK and the copy rates of the machine, for
/// bench_recon_gpu only (built with CUDA; not part of ct4d_recon). Free of CUDA types.

#include <cstddef>

#include "cuda_backend.hpp"

namespace ct4d::bench {

/// The device-resident parts of FDK (no host transfers: projections and volume stay on
/// the GPU), medians over `repeats` runs after a warm-up, measured with CUDA events.
/// `plain` false: only the packed path, compared with the plain image already in `vol`.
recon::cuda::DeviceTimings fdk_bench(const ProjectionStack& p, const recon::detail::FdkPrep& prep, Volume& vol, int repeats,
                                     bool plain = true);

/// Copy rates of this machine in GB/s: host<->device from pageable and from page-locked
/// memory, and a host memcpy on cpu_threads() threads.
struct TransferRates {
  double h2d_pageable = 0, d2h_pageable = 0, h2d_pinned = 0, d2h_pinned = 0, host_memcpy = 0;
};
TransferRates transfer_bench(std::size_t bytes);

}  // namespace ct4d::bench
