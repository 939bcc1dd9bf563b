#pragma once
/// @file parallel.hpp
/// A minimal parallel-for over std::thread for the CPU reference kernels.

#include <cstdint>
#include <functional>

namespace ct4d {

/// Calls body(begin, end) on disjoint chunks of [0, n) from cpu_threads() threads.
/// Exceptions from a chunk are rethrown on the calling thread.
void parallel_for(std::int64_t n, const std::function<void(std::int64_t, std::int64_t)>& body,
                  std::int64_t min_chunk = 1);

/// Progress callback: fraction done in [0,1] and a short message. May be empty.
using ProgressFn = std::function<void(double fraction, const char* what)>;

}  // namespace ct4d
