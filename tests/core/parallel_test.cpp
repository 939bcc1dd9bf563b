#include <gtest/gtest.h>

#include <mutex>
#include <set>
#include <thread>
#include <vector>

#include "ct4d/core/backend.hpp"
#include "ct4d/core/parallel.hpp"

using namespace ct4d;

// One worker among several (`ct4d run --devices cpu,cpu`) keeps to its share of the CPU
// threads, in its own kernels and in those its parallel_for threads start.
TEST(CpuThreads, AScopedCountHoldsForItsThreadAndTheThreadsItStarts) {
  set_cpu_threads(6);
  std::vector<int> seen(2, 0), nested(2, 0);
  std::vector<std::thread> workers;
  for (int w = 0; w < 2; ++w)
    workers.emplace_back([&, w] {
      const ScopedCpuThreads share(w + 2);
      seen[w] = cpu_threads();
      std::mutex m;
      std::set<int> inner;
      parallel_for(100, [&](std::int64_t, std::int64_t) {
        const std::lock_guard<std::mutex> lk(m);
        inner.insert(cpu_threads());
      });
      nested[w] = inner.size() == 1 ? *inner.begin() : -1;
    });
  for (auto& t : workers) t.join();
  EXPECT_EQ(seen[0], 2);
  EXPECT_EQ(seen[1], 3);
  EXPECT_EQ(nested[0], 2);
  EXPECT_EQ(nested[1], 3);
  EXPECT_EQ(cpu_threads(), 6);  // the process-wide count elsewhere
  {
    const ScopedCpuThreads share(1);
    EXPECT_EQ(cpu_threads(), 1);
  }
  EXPECT_EQ(cpu_threads(), 6);
  set_cpu_threads(0);
}

TEST(CpuThreads, AParallelForUsesAtMostTheScopedCount) {
  const ScopedCpuThreads share(3);
  std::mutex m;
  std::set<std::thread::id> ids;
  parallel_for(1000, [&](std::int64_t, std::int64_t) {
    const std::lock_guard<std::mutex> lk(m);
    ids.insert(std::this_thread::get_id());
  });
  EXPECT_EQ(ids.size(), 3u);
}
