#pragma once
/// @file backend.hpp
/// The compute backend choice, made in one place at run time.

#include <string>

namespace ct4d {

enum class Device { Auto, Cpu, Cuda };

Device parse_device(const std::string& s);  ///< "auto" | "cpu" | "cuda"; throws ConfigError
std::string to_string(Device d);

/// What the CUDA runtime reports; never throws, never aborts.
struct CudaInfo {
  bool compiled = false;     ///< this build has CUDA code
  bool available = false;    ///< a device answers
  int device_count = 0;
  std::string name;          ///< device 0
  std::size_t total_bytes = 0;
  std::string reason;        ///< why not available
};
CudaInfo cuda_info();

/// Resolves Auto to Cuda when a device answers, else Cpu. Asking for Cuda where none
/// answers throws DeviceError naming the reason.
Device resolve_device(Device requested);

/// Threads for CPU kernels: 0 means all hardware threads.
void set_cpu_threads(int n);
/// The CPU kernels' thread count on the calling thread: its own (ScopedCpuThreads) if
/// set, else the process-wide one (set_cpu_threads).
int cpu_threads();

/// Gives the calling thread, and the parallel_for threads it starts, `n` CPU threads
/// (n > 0) instead of the process-wide count while it lives: one worker among several
/// (`ct4d run --devices cpu,cpu`) then keeps to its share.
class ScopedCpuThreads {
 public:
  explicit ScopedCpuThreads(int n);
  ~ScopedCpuThreads();
  ScopedCpuThreads(const ScopedCpuThreads&) = delete;
  ScopedCpuThreads& operator=(const ScopedCpuThreads&) = delete;

 private:
  int previous_;
};

/// The calling thread's own count (0: none, the process-wide count applies).
int thread_cpu_threads();

}  // namespace ct4d
