#include "ct4d/core/parallel.hpp"

#include <algorithm>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

#include "ct4d/core/backend.hpp"
#include "ct4d/core/buffer.hpp"

namespace ct4d {

void parallel_for(std::int64_t n, const std::function<void(std::int64_t, std::int64_t)>& body,
                  std::int64_t min_chunk) {
  if (n <= 0) return;
  const std::int64_t threads =
      std::max<std::int64_t>(1, std::min<std::int64_t>(cpu_threads(), (n + min_chunk - 1) / std::max<std::int64_t>(1, min_chunk)));
  if (threads == 1) {
    body(0, n);
    return;
  }
  std::vector<std::thread> pool;
  std::exception_ptr first;
  std::mutex m;
  const std::int64_t chunk = (n + threads - 1) / threads;
  const int inherited = thread_cpu_threads();  // a nested parallel_for keeps the caller's share
  for (std::int64_t t = 0; t < threads; ++t) {
    const std::int64_t b = t * chunk, e = std::min(n, b + chunk);
    if (b >= e) break;
    pool.emplace_back([&, b, e] {
      const ScopedCpuThreads share(inherited);
      try {
        body(b, e);
      } catch (...) {
        std::lock_guard<std::mutex> lk(m);
        if (!first) first = std::current_exception();
      }
    });
  }
  for (auto& th : pool) th.join();
  if (first) std::rethrow_exception(first);
}

void fill_parallel(FloatBuffer& v, std::size_t n, float x) {
  v.resize(n);
  float* d = v.data();
  parallel_for(static_cast<std::int64_t>(n), [&](std::int64_t a, std::int64_t b) {
    std::fill(d + a, d + b, x);
  }, std::int64_t{1} << 20);
}

}  // namespace ct4d
