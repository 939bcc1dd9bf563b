#include "ct4d/core/backend.hpp"

#include <algorithm>
#include <atomic>
#include <mutex>
#include <thread>

#include "ct4d/core/errors.hpp"

#ifdef CT4D_HAVE_CUDA
#include <cuda_runtime_api.h>
#endif

namespace ct4d {

Device parse_device(const std::string& s) {
  if (s == "auto") return Device::Auto;
  if (s == "cpu") return Device::Cpu;
  if (s == "cuda") return Device::Cuda;
  throw ConfigError("device", s, "expected auto, cpu or cuda");
}

std::string to_string(Device d) {
  switch (d) {
    case Device::Auto: return "auto";
    case Device::Cpu: return "cpu";
    case Device::Cuda: return "cuda";
  }
  return "?";
}

CudaInfo cuda_info() {
  static std::once_flag once;
  static CudaInfo info;
  std::call_once(once, [] {
#ifdef CT4D_HAVE_CUDA
    info.compiled = true;
    int n = 0;
    cudaError_t e = cudaGetDeviceCount(&n);
    if (e != cudaSuccess) {
      info.reason = std::string("cudaGetDeviceCount: ") + cudaGetErrorString(e);
      cudaGetLastError();
      return;
    }
    if (n <= 0) {
      info.reason = "no CUDA device";
      return;
    }
    info.device_count = n;
    cudaDeviceProp prop{};
    if (cudaGetDeviceProperties(&prop, 0) == cudaSuccess) {
      info.name = prop.name;
      info.total_bytes = prop.totalGlobalMem;
    }
    info.available = true;
#else
    info.reason = "built without CUDA";
#endif
  });
  return info;
}

Device resolve_device(Device requested) {
  if (requested == Device::Cpu) return Device::Cpu;
  const CudaInfo ci = cuda_info();
  if (requested == Device::Cuda && !ci.available) throw DeviceError("--device cuda: no CUDA device (" + ci.reason + ")");
  return ci.available ? Device::Cuda : Device::Cpu;
}

namespace {
std::atomic<int> g_threads{0};
thread_local int t_threads = 0;
}  // namespace

void set_cpu_threads(int n) { g_threads = std::max(0, n); }

ScopedCpuThreads::ScopedCpuThreads(int n) : previous_(t_threads) { t_threads = std::max(0, n); }
ScopedCpuThreads::~ScopedCpuThreads() { t_threads = previous_; }

int thread_cpu_threads() { return t_threads; }

int cpu_threads() {
  if (t_threads > 0) return t_threads;
  const int n = g_threads.load();
  if (n > 0) return n;
  return std::max(1u, std::thread::hardware_concurrency());
}

}  // namespace ct4d
