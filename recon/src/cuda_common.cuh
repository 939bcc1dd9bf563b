#pragma once
/// @file cuda_common.cuh
/// RAII wrappers and error mapping for the CUDA backend (private to recon).

#include <cuda_runtime.h>
#include <cufft.h>

#include <algorithm>
#include <cstdint>
#include <map>
#include <mutex>
#include <string>
#include <tuple>
#include <utility>
#include <vector>

#include "ct4d/core/errors.hpp"

namespace ct4d::recon::cuda {

/// Process-wide cache of device blocks, cudaArrays, pinned host blocks and cuFFT plans.
/// Reconstructions of one size repeat (the prior, then every phase; the benchmark's
/// repeats): allocating 1 GB and planning the FFT again each time costs tens of
/// milliseconds. A block is reused only at its exact size and on its own device. When an
/// allocation fails, everything cached is freed and the allocation tried once more, so the
/// cache never turns a fit into an out-of-memory. release() (recon::release_gpu_cache()) empties it.
/// Never destroyed (freed by the driver at exit: a static destructor may run after the
/// CUDA runtime has gone).
class DeviceCache {
 public:
  static DeviceCache& get() {
    static DeviceCache* c = new DeviceCache;
    return *c;
  }
  enum Kind { DeviceMem = 0, PinnedMem = 1, ArrayMem = 2, PlanMem = 3 };
  struct Key {
    int kind, device;
    std::size_t a, b, c, d;
    bool operator<(const Key& o) const {
      return std::tie(kind, device, a, b, c, d) < std::tie(o.kind, o.device, o.a, o.b, o.c, o.d);
    }
  };
  /// A cached object of this key, or null.
  void* take(Key k) {
    std::lock_guard<std::mutex> lock(m_);
    auto it = free_.find(k);
    if (it == free_.end()) return nullptr;
    void* p = it->second.ptr;
    bytes_[pool(k)] -= it->second.bytes;
    free_.erase(it);
    return p;
  }
  /// Keeps an object for reuse; `bytes` is what it holds on the device (or pinned host).
  /// Past the pool's cap it is freed instead: half the card (leave it to other processes
  /// too), 1 GiB of page-locked memory (that is the host's).
  void give(Key k, void* p, std::size_t bytes) {
    std::lock_guard<std::mutex> lock(m_);
    const int q = pool(k);
    if (bytes_[q] + bytes > (q ? kPinnedCap : device_cap())) {
      destroy(k, p);
      return;
    }
    free_.emplace(k, Entry{p, bytes});
    bytes_[q] += bytes;
  }
  /// Runs an allocation; where it fails for want of memory (status `oom`), empties the
  /// cache and runs it once more. Returns the last status.
  template <typename F, typename R>
  R allocate(F&& f, R oom) {
    R r = f();
    if (r == oom) {
      cudaGetLastError();
      release();
      r = f();
    }
    return r;
  }
  /// Device bytes held by cached objects (counted as free by the planners).
  std::size_t cached_device_bytes() {
    std::lock_guard<std::mutex> lock(m_);
    return bytes_[0];
  }
  /// Plans are kept as handle + 1 (a handle may be 0, a null pointer means "none").
  static void* pointer_of(cufftHandle h) { return reinterpret_cast<void*>(static_cast<std::uintptr_t>(h) + 1); }
  static cufftHandle plan_of(void* p) { return static_cast<cufftHandle>(reinterpret_cast<std::uintptr_t>(p) - 1); }
  /// Frees everything cached.
  void release() {
    std::multimap<Key, Entry> f;
    {
      std::lock_guard<std::mutex> lock(m_);
      f.swap(free_);
      bytes_[0] = bytes_[1] = 0;
    }
    for (auto& [k, e] : f) destroy(k, e.ptr);
  }

 private:
  static constexpr std::size_t kPinnedCap = std::size_t(1) << 30;
  static int pool(const Key& k) { return k.kind == PinnedMem ? 1 : 0; }
  /// Half of the card's memory.
  static std::size_t device_cap() {
    static const std::size_t cap = [] {
      std::size_t f = 0, t = 0;
      if (cudaMemGetInfo(&f, &t) != cudaSuccess) {
        cudaGetLastError();
        return std::size_t(0);
      }
      return t / 2;
    }();
    return cap;
  }
  static void destroy(const Key& k, void* p) {
    int cur = 0;
    cudaGetDevice(&cur);
    if (k.device >= 0) cudaSetDevice(k.device);
    switch (k.kind) {
      case DeviceMem: cudaFree(p); break;
      case PinnedMem: cudaFreeHost(p); break;
      case ArrayMem: cudaFreeArray(static_cast<cudaArray_t>(p)); break;
      case PlanMem: cufftDestroy(plan_of(p)); break;
    }
    cudaSetDevice(cur);
    cudaGetLastError();
  }
  struct Entry {
    void* ptr;
    std::size_t bytes;
  };
  std::mutex m_;
  std::multimap<Key, Entry> free_;
  std::size_t bytes_[2] = {0, 0};
};

inline int current_device() {
  int d = 0;
  cudaGetDevice(&d);
  return d;
}

/// Free device memory, cached blocks included.
inline std::uint64_t free_device_bytes() {
  std::size_t f = 0, t = 0;
  if (cudaMemGetInfo(&f, &t) != cudaSuccess) {
    cudaGetLastError();
    return 0;
  }
  return f + DeviceCache::get().cached_device_bytes();
}

/// Maps a CUDA status to ct4d errors (never aborts).
inline void check(cudaError_t e, const char* what) {
  if (e == cudaSuccess) return;
  cudaGetLastError();
  if (e == cudaErrorMemoryAllocation) throw DeviceOutOfMemory(what, 0, free_device_bytes());
  throw DeviceError(std::string("CUDA ") + what + ": " + cudaGetErrorString(e));
}
inline void check_launch(const char* what) { check(cudaGetLastError(), what); }
inline void check_fft(cufftResult r, const char* what) {
  if (r == CUFFT_SUCCESS) return;
  if (r == CUFFT_ALLOC_FAILED) throw DeviceOutOfMemory(what, 0, free_device_bytes());
  throw DeviceError(std::string("cuFFT ") + what + ": error " + std::to_string(static_cast<int>(r)));
}

/// A block of n T's, on the device (DeviceMem) or page-locked on the host (PinnedMem:
/// the copy engines read and write it at full speed and asynchronously, which pageable
/// memory does not allow); taken from and given back to the cache.
template <typename T, DeviceCache::Kind K>
class CachedBuffer {
 public:
  CachedBuffer() = default;
  CachedBuffer(std::size_t n, const char* what) : n_(n), dev_(K == DeviceCache::PinnedMem ? -1 : current_device()) {
    if (n == 0) return;
    DeviceCache& c = DeviceCache::get();
    if ((p_ = static_cast<T*>(c.take(key())))) return;
    void** out = reinterpret_cast<void**>(&p_);
    const cudaError_t e = c.allocate(
        [&] { return K == DeviceCache::PinnedMem ? cudaHostAlloc(out, n * sizeof(T), cudaHostAllocPortable) : cudaMalloc(out, n * sizeof(T)); },
        cudaErrorMemoryAllocation);
    if (e != cudaSuccess) {
      cudaGetLastError();
      p_ = nullptr;
      if (K == DeviceCache::PinnedMem) throw DeviceOutOfMemory(std::string(what) + " (page-locked host memory)", n * sizeof(T), 0);
      throw DeviceOutOfMemory(what, n * sizeof(T), free_device_bytes());
    }
  }
  ~CachedBuffer() {
    if (p_) DeviceCache::get().give(key(), p_, n_ * sizeof(T));
  }
  CachedBuffer(CachedBuffer&& o) noexcept : p_(std::exchange(o.p_, nullptr)), n_(o.n_), dev_(o.dev_) {}
  CachedBuffer& operator=(CachedBuffer&& o) noexcept {
    std::swap(p_, o.p_);
    std::swap(n_, o.n_);
    std::swap(dev_, o.dev_);
    return *this;
  }
  CachedBuffer(const CachedBuffer&) = delete;
  CachedBuffer& operator=(const CachedBuffer&) = delete;
  T* get() const { return p_; }
  std::size_t size() const { return n_; }

 private:
  DeviceCache::Key key() const { return {K, dev_, n_ * sizeof(T), 0, 0, 0}; }
  T* p_ = nullptr;
  std::size_t n_ = 0;
  int dev_ = -1;
};
template <typename T>
using DeviceBuffer = CachedBuffer<T, DeviceCache::DeviceMem>;
template <typename T>
using PinnedBuffer = CachedBuffer<T, DeviceCache::PinnedMem>;

/// A float cudaArray (2D layered or 3D) with a linear-filtering, zero-border texture.
class TextureArray {
 public:
  /// layered: w x h x layers as a 2D layered texture; else a 3D texture w x h x d.
  /// channels: 1 (float texels), 2 (float2 texels: two values per filtered fetch) or 4
  /// (half4 texels: four half-precision values per fetch, read as float4).
  TextureArray(std::size_t w, std::size_t h, std::size_t d, bool layered, const char* what, int channels = 1)
      : w_(w), h_(h), d_(d), elem_(channels == 1 ? 4 : 8),
        key_{DeviceCache::ArrayMem, current_device(), w, h, d, static_cast<std::size_t>(channels * 2 + (layered ? 1 : 0))} {
    cudaChannelFormatDesc ch = channels == 4   ? cudaCreateChannelDescHalf4()
                               : channels == 2 ? cudaCreateChannelDesc<float2>()
                                               : cudaCreateChannelDesc<float>();
    a_ = static_cast<cudaArray_t>(DeviceCache::get().take(key_));
    if (!a_) {
      const cudaError_t e = DeviceCache::get().allocate(
          [&] { return cudaMalloc3DArray(&a_, &ch, make_cudaExtent(w, h, d), layered ? cudaArrayLayered : 0); },
          cudaErrorMemoryAllocation);
      if (e != cudaSuccess) {
        cudaGetLastError();
        a_ = nullptr;
        if (e == cudaErrorMemoryAllocation) throw DeviceOutOfMemory(what, w * h * d * elem_, free_device_bytes());
        check(e, what);
      }
    }
    cudaResourceDesc res{};
    res.resType = cudaResourceTypeArray;
    res.res.array.array = a_;
    cudaTextureDesc td{};
    for (int i = 0; i < 3; ++i) td.addressMode[i] = cudaAddressModeBorder;
    td.filterMode = cudaFilterModeLinear;
    td.readMode = cudaReadModeElementType;
    td.normalizedCoords = 0;
    check(cudaCreateTextureObject(&tex_, &res, &td, nullptr), what);
  }
  ~TextureArray() {
    if (tex_) cudaDestroyTextureObject(tex_);
    if (a_) DeviceCache::get().give(key_, a_, w_ * h_ * d_ * elem_);
  }
  TextureArray(const TextureArray&) = delete;
  TextureArray& operator=(const TextureArray&) = delete;
  cudaTextureObject_t tex() const { return tex_; }
  /// Copies `layers` planes of w x h floats from src (device or host) into planes [z0, z0+layers).
  void copy_in(const void* src, std::size_t z0, std::size_t layers, cudaMemcpyKind kind, cudaStream_t st) {
    cudaMemcpy3DParms p{};
    p.srcPtr = make_cudaPitchedPtr(const_cast<void*>(src), w_ * elem_, w_, h_);
    p.dstArray = a_;
    p.dstPos = make_cudaPos(0, 0, z0);
    p.extent = make_cudaExtent(w_, h_, layers);
    p.kind = kind;
    check(cudaMemcpy3DAsync(&p, st), "copy into texture array");
  }

 private:
  cudaArray_t a_ = nullptr;
  cudaTextureObject_t tex_ = 0;
  std::size_t w_, h_, d_, elem_;
  DeviceCache::Key key_;
};

class Stream {
 public:
  Stream() { check(cudaStreamCreateWithFlags(&s_, cudaStreamNonBlocking), "stream"); }
  ~Stream() {
    if (s_) cudaStreamDestroy(s_);
  }
  Stream(const Stream&) = delete;
  Stream& operator=(const Stream&) = delete;
  cudaStream_t get() const { return s_; }
  void sync(const char* what) const { check(cudaStreamSynchronize(s_), what); }

 private:
  cudaStream_t s_ = nullptr;
};

class Event {
 public:
  Event() { check(cudaEventCreate(&e_), "event"); }
  ~Event() {
    if (e_) cudaEventDestroy(e_);
  }
  Event(const Event&) = delete;
  Event& operator=(const Event&) = delete;
  void record(cudaStream_t s) { check(cudaEventRecord(e_, s), "event record"); }
  void sync(const char* what) const { check(cudaEventSynchronize(e_), what); }
  cudaEvent_t get() const { return e_; }
  /// Milliseconds from a to b (b synchronised).
  static double ms(const Event& a, const Event& b) {
    check(cudaEventSynchronize(b.e_), "event sync");
    float t = 0;
    check(cudaEventElapsedTime(&t, a.e_, b.e_), "event time");
    return t;
  }

 private:
  cudaEvent_t e_ = nullptr;
};

/// Median of kernel timings (benchmarks); 0 when there are none.
inline double median_ms(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

class FftPlan {
 public:
  FftPlan(int n, int batch, cudaStream_t s)
      : key_{DeviceCache::PlanMem, current_device(), static_cast<std::size_t>(n), static_cast<std::size_t>(batch), 0, 0} {
    if (void* c = DeviceCache::get().take(key_)) {
      h_ = DeviceCache::plan_of(c);
    } else {
      check_fft(DeviceCache::get().allocate([&] { return cufftPlan1d(&h_, n, CUFFT_C2C, batch); }, CUFFT_ALLOC_FAILED), "plan");
    }
    ok_ = true;
    check_fft(cufftSetStream(h_, s), "set stream");
  }
  ~FftPlan() {
    if (ok_) DeviceCache::get().give(key_, DeviceCache::pointer_of(h_), estimate_bytes(static_cast<int>(key_.a), static_cast<int>(key_.b)));
  }
  FftPlan(const FftPlan&) = delete;
  FftPlan& operator=(const FftPlan&) = delete;
  cufftHandle get() const { return h_; }
  static std::size_t estimate_bytes(int n, int batch) {
    std::size_t b = 0;
    if (cufftEstimate1d(n, CUFFT_C2C, batch, &b) != CUFFT_SUCCESS) return std::size_t(n) * batch * 8;
    return b;
  }

 private:
  DeviceCache::Key key_;
  cufftHandle h_ = 0;
  bool ok_ = false;
};

}  // namespace ct4d::recon::cuda
