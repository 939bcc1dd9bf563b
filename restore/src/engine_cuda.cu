// The CUDA engine: everything of a level on the card (prior, warped image, field, views,
// weights, residual, the B-spline tables and intermediates, the solver's coefficient
// slots); the projector pair on device buffers (recon::DeviceProjector). Per solver call
// only scalars cross the bus. Reductions are per block into partial sums, then one block
// (deterministic, no global atomics); the B-spline transpose gathers per control plane.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <string>
#include <vector>

#include "ct4d/core/buffer.hpp"
#include "ct4d/core/parallel.hpp"
#include "cuda_common.cuh"  // recon's RAII device buffers, streams, events and error mapping
#include "ct4d/recon_device.hpp"
#include "engine.hpp"
#include "pointwise.hpp"

namespace ct4d::restore::detail {

namespace {

using recon::cuda::check;
using recon::cuda::check_launch;
using recon::cuda::DeviceBuffer;
using recon::cuda::Event;
using recon::cuda::Stream;

constexpr int kThreads = 256;
constexpr int kPartials = 1024;  ///< blocks of a reduction's first pass

inline unsigned blocks_for(std::size_t n) {
  return static_cast<unsigned>(std::max<std::size_t>(1, std::min<std::size_t>((n + kThreads - 1) / kThreads, 1u << 20)));
}

/// The launch over a volume's voxels of the per-voxel kernels: a thread per voxel, i from
/// the block's x and the thread, j and k from the block's y and z (no division a voxel).
constexpr int kVoxelThreads = 128;
inline dim3 voxel_grid(const Dims& d) { return dim3((d.nx + kVoxelThreads - 1) / kVoxelThreads, d.ny, d.nz); }

/// This thread's voxel of a voxel_grid launch: false past the row's end.
__device__ inline bool this_voxel(const Dims& d, int& i, int& j, int& k, size_t& q) {
  i = blockIdx.x * blockDim.x + threadIdx.x;
  j = blockIdx.y;
  k = blockIdx.z;
  q = static_cast<size_t>(vindex(d, i, j, k));
  return i < d.nx;
}

/// One axis's B-spline tables on the device.
struct AxisTables {
  DeviceBuffer<int> base, lo, hi;
  DeviceBuffer<float> w;
};

struct AxisView {
  const int* base;
  const float* w;
  const int* lo;
  const int* hi;
};

/// Block sum (or max) of per-thread doubles into out[blockIdx.x].
template <bool Max>
__device__ inline void block_reduce(double v, double* out) {
  __shared__ double sh[kThreads];
  sh[threadIdx.x] = v;
  __syncthreads();
  for (int s = kThreads / 2; s > 0; s >>= 1) {
    if (static_cast<int>(threadIdx.x) < s) sh[threadIdx.x] = Max ? fmax(sh[threadIdx.x], sh[threadIdx.x + s]) : sh[threadIdx.x] + sh[threadIdx.x + s];
    __syncthreads();
  }
  if (threadIdx.x == 0) out[blockIdx.x] = sh[0];
}

template <bool Max, typename F>
__global__ void partial_kernel(long n, F f, double* part) {
  double acc = 0;
  for (long q = blockIdx.x * static_cast<long>(blockDim.x) + threadIdx.x; q < n; q += static_cast<long>(gridDim.x) * blockDim.x) {
    const double v = f(q);
    acc = Max ? fmax(acc, v) : acc + v;
  }
  block_reduce<Max>(acc, part);
}

template <bool Max>
__global__ void final_kernel(const double* part, int n, double* out) {
  double acc = 0;
  for (int q = threadIdx.x; q < n; q += blockDim.x) acc = Max ? fmax(acc, part[q]) : acc + part[q];
  block_reduce<Max>(acc, out);
}

/// The sum (or max) of f(q) over [0, n) into device `scalar`, enqueued on `st`: per-block
/// partials into `part` (kPartials doubles), one block's final pass (deterministic).
template <bool Max, typename F>
void device_reduce_async(F f, std::size_t n, double* part, double* scalar, cudaStream_t st) {
  const unsigned nb = std::min<unsigned>(kPartials, blocks_for(n));
  partial_kernel<Max><<<nb, kThreads, 0, st>>>(static_cast<long>(n), f, part);
  check_launch("reduction");
  final_kernel<Max><<<1, kThreads, 0, st>>>(part, static_cast<int>(nb), scalar);
  check_launch("reduction");
}

/// The same, read back.
template <bool Max, typename F>
double device_reduce(F f, std::size_t n, double* part, double* scalar, const Stream& stream) {
  device_reduce_async<Max>(f, n, part, scalar, stream.get());
  double h = 0;
  check(cudaMemcpyAsync(&h, scalar, sizeof(double), cudaMemcpyDeviceToHost, stream.get()), "reduction result");
  stream.sync("reduction");
  return h;
}

// --- B-spline evaluation (x, y stages) and the fused z stage + warp ------------------------

/// A[c][(qz * cy + qy) * nx + i] = sum_l wx(i, l) phi_c[base(i) + l, qy, qz]
__global__ void bs_eval_x(const float* __restrict__ phi, float* __restrict__ A, AxisView X, int nx, int cx, int cy, int cz) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int r = blockIdx.y;  // qy + cy * qz
  const int c = blockIdx.z;
  if (i >= nx) return;
  const float* row = phi + static_cast<size_t>(c) * cx * cy * cz + static_cast<size_t>(r) * cx + X.base[i];
  const float* w = X.w + 4 * i;
  A[(static_cast<size_t>(c) * cy * cz + r) * nx + i] = w[0] * row[0] + w[1] * row[1] + w[2] * row[2] + w[3] * row[3];
}

/// Bq[c][(qz * ny + j) * nx + i] = sum_m wy(j, m) A[c][(qz * cy + base(j) + m) * nx + i]
__global__ void bs_eval_y(const float* __restrict__ A, float* __restrict__ Bq, AxisView Y, int nx, int ny, int cy, int cz) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y;
  const int qz = blockIdx.z % cz, c = blockIdx.z / cz;
  if (i >= nx) return;
  const float* w = Y.w + 4 * j;
  const size_t pl = static_cast<size_t>(nx);
  const float* a = A + (static_cast<size_t>(c) * cy * cz + static_cast<size_t>(qz) * cy + Y.base[j]) * pl + i;
  Bq[((static_cast<size_t>(c) * cz + qz) * ny + j) * pl + i] = w[0] * a[0] + w[1] * a[pl] + w[2] * a[2 * pl] + w[3] * a[3 * pl];
}

/// The field at voxel (i, j, k), the z stage: D_c = sum_n wz(k, n) Bq[c][base(k) + n][j][i]
/// (Bq holds 3 cz planes of nx ny: a few MB, read from the L2 cache). The warp and the
/// chain rule both take it from here, bit for bit the same, so the field's three volumes
/// are neither written nor read per evaluation.
__device__ inline void field_at(const float* __restrict__ Bq, const AxisView& Z, const Dims& d, int cz, int i, int j, int k, float D[3]) {
  const size_t plane = static_cast<size_t>(d.nx) * d.ny;
  const size_t ij = static_cast<size_t>(j) * d.nx + i;
  const float* w = Z.w + 4 * k;
  const size_t b = static_cast<size_t>(Z.base[k]) * plane + ij;
#pragma unroll
  for (int c = 0; c < 3; ++c) {
    const float* p = Bq + static_cast<size_t>(c) * cz * plane + b;
    D[c] = w[0] * p[0] + w[1] * p[plane] + w[2] * p[2 * plane] + w[3] * p[3 * plane];
  }
}

/// f = prior(x + D) per voxel, D by field_at; the field itself into Dx, Dy, Dz where they
/// are not null (the mass-preserving warp's Jacobian, the field's download).
__global__ void bs_eval_z_warp(const float* __restrict__ Bq, AxisView Z, Dims d, int cz, const float* __restrict__ prior,
                               float* __restrict__ f, float* __restrict__ Dx, float* __restrict__ Dy, float* __restrict__ Dz) {
  int i, j, k;
  size_t q;
  if (!this_voxel(d, i, j, k, q)) return;
  float D[3];
  field_at(Bq, Z, d, cz, i, j, k, D);
  if (Dx) {
    Dx[q] = D[0];
    Dy[q] = D[1];
    Dz[q] = D[2];
  }
  if (f) f[q] = sample(prior, d, i + D[0] / d.sx, j + D[1] / d.sy, k + D[2] / d.sz);
}

// --- TV, the chain rule (the residual is the projector's: forward_residual) ----------------

/// The gradient's per-voxel part in one pass: s = wd2 adj + wtv dTV/df (the combined
/// adjoint; also into adj_out where it is not null, the mass-preserving source's input),
/// then G_c = s d prior(x + D) / dD_c, times J where it is not null (mass preserving). D by
/// field_at from the last evaluation's Bq, bit for bit the warp's, so the field's volumes
/// are neither written nor read here. adj_out may be adj (each voxel reads its own first).
__global__ void combine_chain_kernel(const float* adj, const float* __restrict__ f, const float* __restrict__ prior,
                                     const float* __restrict__ Bq, AxisView Z, Dims d, int cz, float wd2, float wtv, float eta,
                                     const float* __restrict__ J, float* adj_out, float* __restrict__ Gx, float* __restrict__ Gy,
                                     float* __restrict__ Gz) {
  int i, j, k;
  size_t q;
  if (!this_voxel(d, i, j, k, q)) return;
  float s = wd2 * adj[q];
  if (wtv != 0.f) s += wtv * tv_gradient(f, d, i, j, k, eta);
  if (adj_out) adj_out[q] = s;
  float D[3], g[3];
  field_at(Bq, Z, d, cz, i, j, k, D);
  warp_derivative(prior, d, i + D[0] / d.sx, j + D[1] / d.sy, k + D[2] / d.sz, g);
  if (J) s *= J[q];
  Gx[q] = s * g[0];
  Gy[q] = s * g[1];
  Gz[q] = s * g[2];
}

/// Mass preserving, after the warp: sampled = f (the prior at x + D), J = det(I + grad D),
/// f = sampled J.
__global__ void jacobian_kernel(float* __restrict__ f, float* __restrict__ sampled, float* __restrict__ J, Dims d,
                                const float* __restrict__ Dx, const float* __restrict__ Dy, const float* __restrict__ Dz) {
  int i, j, k;
  size_t q;
  if (!this_voxel(d, i, j, k, q)) return;
  const float jq = jacobian(Dx, Dy, Dz, d, i, j, k);
  const float v = f[q];
  sampled[q] = v;
  J[q] = jq;
  f[q] = v * jq;
}

/// s = adj * sampled (the mass-preserving gradient's source through J)
__global__ void mass_source_kernel(const float* __restrict__ adj, const float* __restrict__ sampled, float* __restrict__ s, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    s[q] = adj[q] * sampled[q];
}

/// G_c += dE/dD_c through J (jacobian_gradient)
__global__ void jacobian_gradient_kernel(const float* __restrict__ s, Dims d, const float* __restrict__ Dx, const float* __restrict__ Dy,
                                         const float* __restrict__ Dz, float* __restrict__ Gx, float* __restrict__ Gy,
                                         float* __restrict__ Gz) {
  int i, j, k;
  size_t q;
  if (!this_voxel(d, i, j, k, q)) return;
  float h[3];
  jacobian_gradient(s, Dx, Dy, Dz, d, i, j, k, h);
  Gx[q] += h[0];
  Gy[q] += h[1];
  Gz[q] += h[2];
}

// --- the B-spline transpose: gathers, one output element per thread ------------------------

/// Bq[c][qz][j][i] = sum over k in qz's support of wz(k, qz) G_c[k][j][i]
__global__ void bs_adj_z(const float* __restrict__ Gx, const float* __restrict__ Gy, const float* __restrict__ Gz, float* __restrict__ Bq,
                         AxisView Z, int nx, int ny, int cz) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y;
  const int qz = blockIdx.z;
  if (i >= nx) return;
  const size_t plane = static_cast<size_t>(nx) * ny, ij = static_cast<size_t>(j) * nx + i;
  double s0 = 0, s1 = 0, s2 = 0;
  for (int k = Z.lo[qz]; k < Z.hi[qz]; ++k) {
    const float w = Z.w[4 * k + (qz - Z.base[k])];
    const size_t q = static_cast<size_t>(k) * plane + ij;
    s0 += w * Gx[q];
    s1 += w * Gy[q];
    s2 += w * Gz[q];
  }
  const size_t o = static_cast<size_t>(qz) * plane + ij, cs = static_cast<size_t>(cz) * plane;
  Bq[o] = static_cast<float>(s0);
  Bq[cs + o] = static_cast<float>(s1);
  Bq[2 * cs + o] = static_cast<float>(s2);
}

/// A[c][qz][qy][i] = sum over j in qy's support of wy(j, qy) Bq[c][qz][j][i]
__global__ void bs_adj_y(const float* __restrict__ Bq, float* __restrict__ A, AxisView Y, int nx, int ny, int cy, int cz) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int qy = blockIdx.y;
  const int qz = blockIdx.z % cz, c = blockIdx.z / cz;
  if (i >= nx) return;
  const float* src = Bq + ((static_cast<size_t>(c) * cz + qz) * ny) * nx + i;
  double s = 0;
  for (int j = Y.lo[qy]; j < Y.hi[qy]; ++j) s += Y.w[4 * j + (qy - Y.base[j])] * src[static_cast<size_t>(j) * nx];
  A[((static_cast<size_t>(c) * cz + qz) * cy + qy) * nx + i] = static_cast<float>(s);
}

/// grad[c][qz][qy][qx] = sum over i in qx's support of wx(i, qx) A[c][qz][qy][i]
__global__ void bs_adj_x(const float* __restrict__ A, float* __restrict__ grad, AxisView X, int nx, int cx, int rows) {
  const int qx = blockIdx.x * blockDim.x + threadIdx.x;
  const int r = blockIdx.y;  // c * cy * cz + qz * cy + qy
  if (qx >= cx || r >= rows) return;
  const float* src = A + static_cast<size_t>(r) * nx;
  double s = 0;
  for (int i = X.lo[qx]; i < X.hi[qx]; ++i) s += X.w[4 * i + (qx - X.base[i])] * src[i];
  grad[static_cast<size_t>(r) * cx + qx] = static_cast<float>(s);
}

__global__ void bending_gradient_kernel(const float* __restrict__ phi, float* __restrict__ grad, BendGrid g, double s) {
  const long np = static_cast<long>(g.n[0]) * g.n[1] * g.n[2];
  for (long q = blockIdx.x * static_cast<long>(blockDim.x) + threadIdx.x; q < 3 * np; q += static_cast<long>(gridDim.x) * blockDim.x) {
    const long c = q / np, p = q % np;
    const int x = static_cast<int>(p % g.n[0]), y = static_cast<int>((p / g.n[0]) % g.n[1]), z = static_cast<int>(p / (static_cast<long>(g.n[0]) * g.n[1]));
    grad[q] += static_cast<float>(s * bend_gradient_at(g, phi + c * np, x, y, z));
  }
}

// --- vectors -------------------------------------------------------------------------------

__global__ void add_scaled_kernel(float* __restrict__ dst, const float* __restrict__ a, double s, const float* __restrict__ x, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    dst[q] = static_cast<float>(a[q] + s * x[q]);
}

__global__ void direction_kernel(float* __restrict__ d, const float* __restrict__ g, double beta, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    d[q] = static_cast<float>(-g[q] + beta * d[q]);
}

__global__ void multiply_kernel(float* __restrict__ a, const float* __restrict__ m, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    a[q] *= m[q];
}

__global__ void affine_kernel(float* __restrict__ v, float a, float b, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    v[q] = a * v[q] + b;
}

__global__ void fill_kernel(float* __restrict__ v, float x, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x) v[q] = x;
}

/// The image engine's gradient: g = wd2 adj + wtv d((1 - alpha) TV(f) + alpha TV(change))/df
/// + wp2 (f - start), change = f - start (read only where alpha > 0).
__global__ void image_gradient_kernel(const float* __restrict__ adj, const float* __restrict__ f, const float* __restrict__ start,
                                      const float* __restrict__ change, Dims d, float wd2, float wtv, float alpha, float wp2, float eta,
                                      float* __restrict__ g) {
  int i, j, k;
  size_t q;
  if (!this_voxel(d, i, j, k, q)) return;
  float v = wd2 * adj[q];
  if (wtv != 0.f) {
    if (alpha < 1.f) v += wtv * (1.f - alpha) * tv_gradient(f, d, i, j, k, eta);
    if (alpha > 0.f) v += wtv * alpha * tv_gradient(change, d, i, j, k, eta);
  }
  if (wp2 != 0.f) v += wp2 * (f[q] - start[q]);
  g[q] = v;
}

// Per-element terms of the reductions (functors: no extended lambdas needed).
struct WeightedProduct {
  const float *w, *a, *b;
  __device__ double operator()(long i) const { return double(w[i]) * a[i] * b[i]; }
};
struct Product {
  const float *a, *b;
  __device__ double operator()(long i) const { return double(a[i]) * b[i]; }
};
struct SquaredDistance {
  const float *a, *b;
  __device__ double operator()(long i) const {
    const double r = double(a[i]) - b[i];
    return r * r;
  }
};
struct Magnitude {
  const float* a;
  __device__ double operator()(long i) const { return fabs(double(a[i])); }
};
struct TvTerm {
  const float* f;
  Dims d;
  float eta;
  __device__ double operator()(long q) const {
    // 32-bit divisions (a fraction of 64-bit ones' cost): the engine holds fewer than 2^32 voxels.
    const unsigned u = static_cast<unsigned>(q), plane = static_cast<unsigned>(d.nx) * static_cast<unsigned>(d.ny);
    const unsigned k = u / plane, r = u - k * plane, j = r / static_cast<unsigned>(d.nx), i = r - j * static_cast<unsigned>(d.nx);
    return double(tv_term(f, d, static_cast<int>(i), static_cast<int>(j), static_cast<int>(k), eta));
  }
};
struct BendTerm {
  const float* phi;
  BendGrid g;
  long np;
  __device__ double operator()(long q) const {
    const long c = q / np, p = q % np;
    const int x = static_cast<int>(p % g.n[0]), y = static_cast<int>((p / g.n[0]) % g.n[1]),
              z = static_cast<int>(p / (static_cast<long>(g.n[0]) * g.n[1]));
    return bend_energy_at(g, phi + c * np, x, y, z);
  }
};

template <typename T>
DeviceBuffer<T> to_device(const std::vector<T>& h, const char* what, cudaStream_t st) {
  DeviceBuffer<T> d(std::max<std::size_t>(1, h.size()), what);
  if (!h.empty()) check(cudaMemcpyAsync(d.get(), h.data(), h.size() * sizeof(T), cudaMemcpyHostToDevice, st), what);
  return d;
}

/// Maps the pages of a new host buffer from every thread before a copy fills it (a
/// pageable download into untouched memory takes its page faults one by one).
void touch(FloatBuffer& b) {
  float* d = b.data();
  parallel_for(static_cast<std::int64_t>(b.size()), [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t q = lo; q < hi; q += 1024) d[q] = 0.f;
  }, 1 << 20);
}

/// The per-voxel kernels index rows by the launch grid (at most 65535 rows and planes)
/// and the reductions by 32-bit voxel numbers: a larger grid is refused, naming `who`.
void check_grid(const Dims& d, std::size_t nvox, const char* who) {
  if (d.ny > 65535 || d.nz > 65535 || nvox >= (std::size_t{1} << 32))
    throw InvalidArgument(std::string(who) + ": a grid of " + std::to_string(d.nx) + " x " + std::to_string(d.ny) + " x " +
                          std::to_string(d.nz) + " voxels is larger than the engine takes (65535 rows and planes, 2^32 voxels)");
}

/// A volume of `grid`'s size from device memory (n voxels), on `stream`.
Volume download_volume(const Volume& grid, const float* dev, std::size_t n, const Stream& stream, const char* what) {
  Volume v = grid;
  v.data.resize(n);
  touch(v.data);
  check(cudaMemcpyAsync(v.data.data(), dev, n * 4, cudaMemcpyDeviceToHost, stream.get()), what);
  stream.sync(what);
  return v;
}

/// The slots of a CUDA engine: kSlots device vectors of n floats and their arithmetic on
/// one stream, the sums deterministic (per-block partials, one final block); only scalars
/// come back. The engines above it hold the problem.
class CudaSlotEngine : public Engine {
 public:
  std::size_t size() const override { return n_; }
  Device device() const override { return Device::Cuda; }
  void upload(int s, const std::vector<float>& h) override {
    if (h.size() != size()) throw InvalidArgument("restore: a vector of the wrong size for the engine's slots");
    set();
    check(cudaMemcpyAsync(slots_[s].get(), h.data(), h.size() * 4, cudaMemcpyHostToDevice, stream_.get()), "upload slot");
    stream_.sync("upload slot");
  }
  std::vector<float> download(int s) override {
    set();
    std::vector<float> h(size());
    check(cudaMemcpyAsync(h.data(), slots_[s].get(), h.size() * 4, cudaMemcpyDeviceToHost, stream_.get()), "download slot");
    stream_.sync("download slot");
    return h;
  }
  void zero(int s) override { check(cudaMemsetAsync(slots_[s].get(), 0, size() * 4, stream_.get()), "zero slot"); }
  void copy(int d, int s) override {
    check(cudaMemcpyAsync(slots_[d].get(), slots_[s].get(), size() * 4, cudaMemcpyDeviceToDevice, stream_.get()), "copy slot");
  }
  double dot(int a, int b) override { return sum(Product{slots_[a].get(), slots_[b].get()}, size()); }
  double max_abs(int a) override { return reduce<true>(Magnitude{slots_[a].get()}, size()); }
  void axpy(double s, int x, int y) override { add_scaled(y, y, s, x); }
  void add_scaled(int d, int a, double s, int x) override {
    add_scaled_kernel<<<blocks_for(size()), kThreads, 0, stream_.get()>>>(slots_[d].get(), slots_[a].get(), s, slots_[x].get(), size());
    check_launch("add scaled");
  }
  void direction_update(int d, int g, double beta) override {
    direction_kernel<<<blocks_for(size()), kThreads, 0, stream_.get()>>>(slots_[d].get(), slots_[g].get(), beta, size());
    check_launch("direction");
  }
  void multiply(int a, int m) override {
    multiply_kernel<<<blocks_for(size()), kThreads, 0, stream_.get()>>>(slots_[a].get(), slots_[m].get(), size());
    check_launch("multiply");
  }

 protected:
  explicit CudaSlotEngine(int device) : device_(device) { check(cudaSetDevice(device), "set device"); }
  /// The slots (n floats each, zeroed) and the reductions' buffers; `what` names them in
  /// an out-of-memory error.
  void allocate_slots(std::size_t n, const char* what) {
    n_ = n;
    for (auto& b : slots_) {
      b = DeviceBuffer<float>(std::max<std::size_t>(1, n), what);
      check(cudaMemsetAsync(b.get(), 0, n * 4, stream_.get()), what);
    }
    part_ = DeviceBuffer<double>(kPartials, "restore reduction");
    scalar_ = DeviceBuffer<double>(1 + kScalars, "restore reduction");
  }
  void set() const { check(cudaSetDevice(device_), "set device"); }
  template <bool Max, typename F>
  double reduce(F f, std::size_t n) {
    return device_reduce<Max>(f, n, part_.get(), scalar_.get(), stream_);
  }
  template <typename F>
  double sum(F f, std::size_t n) {
    return reduce<false>(f, n);
  }
  /// The sum of f into device scalar `k` (< kScalars), not read back: fetch_sums reads them.
  template <typename F>
  void sum_async(F f, std::size_t n, int k) {
    device_reduce_async<false>(f, n, part_.get(), scalar_.get() + 1 + k, stream_.get());
  }
  /// Device scalars 0..N-1 of sum_async, after one copy and one wait.
  template <int N>
  std::array<double, N> fetch_sums() {
    static_assert(N <= kScalars, "restore: too many device scalars");
    std::array<double, N> h{};
    check(cudaMemcpyAsync(h.data(), scalar_.get() + 1, N * sizeof(double), cudaMemcpyDeviceToHost, stream_.get()), "reduction result");
    stream_.sync("reduction");
    return h;
  }
  static constexpr int kScalars = 4;

  int device_;
  Stream stream_;
  std::array<DeviceBuffer<float>, kSlots> slots_;

 private:
  std::size_t n_ = 0;
  DeviceBuffer<double> part_, scalar_;
};

class CudaEngine final : public CudaSlotEngine {
 public:
  CudaEngine(const LevelProblem& p, int device)
      : CudaSlotEngine(device), g_(p.control), eta_(static_cast<float>(p.tv_eta)), mass_(p.mass_preserving) {
    grid_ = p.prior.grid();  // its voxels are uploaded below
    d_ = dims_of(p.prior);
    geometry_ = p.views.geometry;
    nvox_ = p.prior.voxel_count();
    npix_ = p.views.data.size();
    check_grid(d_, nvox_, "restore on the GPU");
    proj_ = std::make_unique<recon::DeviceProjector>(p.views.geometry, p.prior, p.step_fraction, device, p.reproducible);
    const cudaStream_t st = stream_.get();
    prior_ = DeviceBuffer<float>(nvox_, "restore prior");
    check(cudaMemcpyAsync(prior_.get(), p.prior.data.data(), nvox_ * 4, cudaMemcpyHostToDevice, st), "upload prior");
    f_ = DeviceBuffer<float>(nvox_, "restore warped prior");
    adj_ = DeviceBuffer<float>(nvox_, "restore adjoint");
    if (mass_)  // the Jacobian's differences read the field's volumes; else field_at gives it
      for (auto& b : D_) b = DeviceBuffer<float>(nvox_, "restore field");
    for (auto& b : G_) b = DeviceBuffer<float>(nvox_, "restore field gradient");
    if (mass_)
      for (auto* b : {&sampled_, &J_, &source_}) *b = DeviceBuffer<float>(nvox_, "restore mass-preserving warp");
    y_ = DeviceBuffer<float>(npix_, "restore views");
    check(cudaMemcpyAsync(y_.get(), p.views.data.data(), npix_ * 4, cudaMemcpyHostToDevice, st), "upload views");
    w_ = to_device(p.weights, "restore data weights", st);
    model_ = DeviceBuffer<float>(npix_, "restore residual");
    for (int a = 0; a < 3; ++a) {
      tab_[a].base = to_device(g_.axis[a].base, "restore basis", st);
      tab_[a].w = to_device(g_.axis[a].w, "restore basis", st);
      tab_[a].lo = to_device(g_.axis[a].lo, "restore basis", st);
      tab_[a].hi = to_device(g_.axis[a].hi, "restore basis", st);
    }
    const size_t nx = static_cast<size_t>(d_.nx), ny = static_cast<size_t>(d_.ny);
    A_ = DeviceBuffer<float>(3 * nx * g_.n[1] * g_.n[2], "restore B-spline intermediate");
    Bq_ = DeviceBuffer<float>(3 * nx * ny * g_.n[2], "restore B-spline intermediate");
    BqT_ = DeviceBuffer<float>(3 * nx * ny * g_.n[2], "restore B-spline intermediate");
    allocate_slots(g_.coefficients(), "restore coefficients");
    last_phi_ = DeviceBuffer<float>(g_.coefficients(), "restore coefficients");
    bend_ = BendGrid{{g_.n[0], g_.n[1], g_.n[2]},
                     {static_cast<float>(1 / g_.h_mm[0]), static_cast<float>(1 / g_.h_mm[1]), static_cast<float>(1 / g_.h_mm[2])},
                     {static_cast<float>(1 / std::sqrt(g_.h_mm[0] * g_.h_mm[1])), static_cast<float>(1 / std::sqrt(g_.h_mm[0] * g_.h_mm[2])),
                      static_cast<float>(1 / std::sqrt(g_.h_mm[1] * g_.h_mm[2]))}};
    stream_.sync("restore setup");
  }

  std::array<double, 2> fit_intensity(bool offset) override {
    set();
    const cudaStream_t st = stream_.get();
    DeviceBuffer<float> q1(npix_, "restore intensity fit"), q2(npix_, "restore intensity fit");
    proj_->forward(prior_.get(), q1.get(), st);
    fill_kernel<<<blocks_for(nvox_), kThreads, 0, st>>>(f_.get(), 1.f, nvox_);
    check_launch("fill");
    proj_->forward(f_.get(), q2.get(), st);
    const float *a = q1.get(), *b = q2.get(), *y = y_.get(), *w = w_.get();
    const double s11 = sum(WeightedProduct{w, a, a}, npix_), s12 = sum(WeightedProduct{w, a, b}, npix_),
                 s22 = sum(WeightedProduct{w, b, b}, npix_), s1y = sum(WeightedProduct{w, a, y}, npix_),
                 s2y = sum(WeightedProduct{w, b, y}, npix_);
    return solve_map(s11, s12, s22, s1y, s2y, offset);
  }

  void map_intensity(double a, double b) override {
    set();
    affine_kernel<<<blocks_for(nvox_), kThreads, 0, stream_.get()>>>(prior_.get(), static_cast<float>(a), static_cast<float>(b), nvox_);
    check_launch("intensity map");
  }

  void warp(int slot) override {
    set();
    Event e0, e1, e2;
    eval_warp(slot, e0, e1, e2);
    times_.bspline += Event::ms(e0, e1) * 1e-3;
    times_.warp += Event::ms(e1, e2) * 1e-3;
  }

  Terms cost(int slot, bool tv, bool bending) override {
    set();
    const cudaStream_t st = stream_.get();
    Terms t;
    Event e0, e1, e2, e3, e4;
    eval_warp(slot, e0, e1, e2);
    proj_->forward_residual(f_.get(), y_.get(), w_.get(), model_.get(), st);  // model = w (P f - y)
    // The three sums into three device scalars, then one read back and one wait.
    sum_async(Product{model_.get(), model_.get()}, npix_, 0);
    e3.record(st);
    if (tv) sum_async(TvTerm{f_.get(), d_, eta_}, nvox_, 1);
    e4.record(st);
    if (bending) sum_async(BendTerm{slots_[slot].get(), bend_, static_cast<long>(g_.points())}, 3 * g_.points(), 2);
    const std::array<double, 3> r = fetch_sums<3>();
    t.data = r[0];
    if (tv) t.tv = r[1];
    if (bending) t.bending = r[2] / bend_count(bend_);
    times_.bspline += Event::ms(e0, e1) * 1e-3;
    times_.warp += Event::ms(e1, e2) * 1e-3;
    times_.forward += Event::ms(e2, e3) * 1e-3;
    times_.tv += Event::ms(e3, e4) * 1e-3;
    if (!std::isfinite(t.data)) t.data = std::numeric_limits<double>::infinity();
    return t;
  }

  void gradient(const Weights& w, int out) override {
    set();
    const cudaStream_t st = stream_.get();
    Event e0, e1, e2, e3, e4;
    e0.record(st);
    proj_->back(model_.get(), adj_.get(), st);
    e1.record(st);
    const int cx = g_.n[0], cy = g_.n[1], cz = g_.n[2];
    // Combine and chain rule in one pass (its time counts as the chain rule's); mass
    // preserving, the combined adjoint is kept in adj_ for the source through J.
    e2.record(st);
    combine_chain_kernel<<<voxel_grid(d_), kVoxelThreads, 0, st>>>(
        adj_.get(), f_.get(), prior_.get(), Bq_.get(), view(2), d_, cz, static_cast<float>(2 * w.data), static_cast<float>(w.tv), eta_,
        mass_ ? J_.get() : nullptr, mass_ ? adj_.get() : nullptr, G_[0].get(), G_[1].get(), G_[2].get());
    check_launch("chain rule");
    if (mass_) {
      mass_source_kernel<<<blocks_for(nvox_), kThreads, 0, st>>>(adj_.get(), sampled_.get(), source_.get(), nvox_);
      check_launch("mass-preserving source");
      jacobian_gradient_kernel<<<voxel_grid(d_), kVoxelThreads, 0, st>>>(source_.get(), d_, D_[0].get(), D_[1].get(), D_[2].get(),
                                                                      G_[0].get(), G_[1].get(), G_[2].get());
      check_launch("mass-preserving chain rule");
    }
    e3.record(st);
    bs_adj_z<<<dim3((d_.nx + 127) / 128, d_.ny, cz), 128, 0, st>>>(G_[0].get(), G_[1].get(), G_[2].get(), BqT_.get(), view(2), d_.nx, d_.ny, cz);
    check_launch("B-spline transpose z");
    bs_adj_y<<<dim3((d_.nx + 127) / 128, cy, 3 * cz), 128, 0, st>>>(BqT_.get(), A_.get(), view(1), d_.nx, d_.ny, cy, cz);
    check_launch("B-spline transpose y");
    const int rows = 3 * cy * cz;
    bs_adj_x<<<dim3((cx + 63) / 64, rows), 64, 0, st>>>(A_.get(), slots_[out].get(), view(0), d_.nx, cx, rows);
    check_launch("B-spline transpose x");
    if (w.bending != 0) {
      bending_gradient_kernel<<<blocks_for(3 * g_.points()), kThreads, 0, st>>>(last_phi_.get(), slots_[out].get(), bend_,
                                                                                w.bending / bend_count(bend_));
      check_launch("bending gradient");
    }
    e4.record(st);
    times_.adjoint += Event::ms(e0, e1) * 1e-3;
    times_.tv += Event::ms(e1, e2) * 1e-3;
    times_.warp += Event::ms(e2, e3) * 1e-3;
    times_.bspline += Event::ms(e3, e4) * 1e-3;
  }

  Volume warped() override {
    set();
    return download_volume(grid_, f_.get(), nvox_, stream_, "download restored volume");
  }
  /// The field of the last cost() or warp(): kept in D_ (mass preserving), else evaluated
  /// again from those coefficients (the same Bq, bit for bit) into the gradient's G_.
  FloatBuffer field() override {
    set();
    const cudaStream_t st = stream_.get();
    const std::array<DeviceBuffer<float>, 3>& D = mass_ ? D_ : G_;
    if (!mass_) {
      eval_xy(last_phi_.get());
      bs_eval_z_warp<<<voxel_grid(d_), kVoxelThreads, 0, st>>>(Bq_.get(), view(2), d_, g_.n[2], nullptr, nullptr, G_[0].get(),
                                                            G_[1].get(), G_[2].get());
      check_launch("field");
    }
    FloatBuffer planar(3 * nvox_);
    touch(planar);
    for (int c = 0; c < 3; ++c)
      check(cudaMemcpyAsync(planar.data() + c * nvox_, D[c].get(), nvox_ * 4, cudaMemcpyDeviceToHost, st), "download field");
    stream_.sync("download field");
    return planar;
  }
  const PartTimes& times() const override { return times_; }

 private:
  /// The B-spline's x and y stages of coefficients phi into Bq_ (the z stage's input).
  void eval_xy(const float* phi) {
    const cudaStream_t st = stream_.get();
    const int cx = g_.n[0], cy = g_.n[1], cz = g_.n[2];
    bs_eval_x<<<dim3((d_.nx + 127) / 128, cy * cz, 3), 128, 0, st>>>(phi, A_.get(), view(0), d_.nx, cx, cy, cz);
    check_launch("B-spline x");
    bs_eval_y<<<dim3((d_.nx + 127) / 128, d_.ny, 3 * cz), 128, 0, st>>>(A_.get(), Bq_.get(), view(1), d_.nx, d_.ny, cy, cz);
    check_launch("B-spline y");
  }
  /// The field (x, y stages between e0 and e1) and the z stage with the warp (to e2); the
  /// coefficients kept in last_phi_ (field() and the bending gradient read them).
  void eval_warp(int slot, Event& e0, Event& e1, Event& e2) {
    const cudaStream_t st = stream_.get();
    e0.record(st);
    eval_xy(slots_[slot].get());
    e1.record(st);
    bs_eval_z_warp<<<voxel_grid(d_), kVoxelThreads, 0, st>>>(Bq_.get(), view(2), d_, g_.n[2], prior_.get(), f_.get(), D_[0].get(),
                                                          D_[1].get(), D_[2].get());  // null unless mass preserving
    check_launch("warp");
    if (mass_) {
      jacobian_kernel<<<voxel_grid(d_), kVoxelThreads, 0, st>>>(f_.get(), sampled_.get(), J_.get(), d_, D_[0].get(), D_[1].get(), D_[2].get());
      check_launch("Jacobian");
    }
    e2.record(st);
    check(cudaMemcpyAsync(last_phi_.get(), slots_[slot].get(), size() * 4, cudaMemcpyDeviceToDevice, st), "keep coefficients");
  }
  AxisView view(int a) const { return {tab_[a].base.get(), tab_[a].w.get(), tab_[a].lo.get(), tab_[a].hi.get()}; }

  ControlGrid g_;
  float eta_;
  bool mass_ = false;
  Volume grid_;
  Dims d_{};
  ScanGeometry geometry_;
  std::size_t nvox_ = 0, npix_ = 0;
  std::unique_ptr<recon::DeviceProjector> proj_;
  /// Bq_: the last evaluation's z-stage input (field_at reads it in gradient()); BqT_ the
  /// transpose's, so that gradient() leaves the evaluation's state as it found it.
  DeviceBuffer<float> prior_, f_, adj_, y_, w_, model_, A_, Bq_, BqT_, last_phi_;
  DeviceBuffer<float> sampled_, J_, source_;  ///< mass preserving: prior o phi, det(D phi), dE/df prior o phi
  std::array<DeviceBuffer<float>, 3> D_, G_;  ///< D_: mass preserving only
  std::array<AxisTables, 3> tab_;
  BendGrid bend_{};
  PartTimes times_;
};

/// The image refinement's CUDA engine: the slots are images on the card, the projector
/// pair on device buffers; per solver call only scalars cross the bus.
class CudaImageEngine final : public CudaSlotEngine {
 public:
  CudaImageEngine(const ImageProblem& p, int device)
      : CudaSlotEngine(device), eta_(static_cast<float>(p.tv_eta)), alpha_(static_cast<float>(p.prior_tv)) {
    grid_ = p.start.grid();
    d_ = dims_of(p.start);
    nvox_ = p.start.voxel_count();
    npix_ = p.views.data.size();
    check_grid(d_, nvox_, "image refinement on the GPU");
    proj_ = std::make_unique<recon::DeviceProjector>(p.views.geometry, p.start, p.step_fraction, device, p.reproducible);
    const cudaStream_t st = stream_.get();
    start_ = DeviceBuffer<float>(nvox_, "refine start image");
    check(cudaMemcpyAsync(start_.get(), p.start.data.data(), nvox_ * 4, cudaMemcpyHostToDevice, st), "upload start image");
    f_ = DeviceBuffer<float>(nvox_, "refine image");
    check(cudaMemcpyAsync(f_.get(), start_.get(), nvox_ * 4, cudaMemcpyDeviceToDevice, st), "copy start image");
    adj_ = DeviceBuffer<float>(nvox_, "refine adjoint");
    y_ = DeviceBuffer<float>(npix_, "refine views");
    check(cudaMemcpyAsync(y_.get(), p.views.data.data(), npix_ * 4, cudaMemcpyHostToDevice, st), "upload views");
    w_ = to_device(p.weights, "refine data weights", st);
    has_check_ = p.check_weights.size() == npix_;
    if (has_check_) c_ = to_device(p.check_weights, "refine check weights", st);
    model_ = DeviceBuffer<float>(npix_, "refine residual");
    if (alpha_ > 0.f) change_ = DeviceBuffer<float>(nvox_, "refine change from the start image");
    allocate_slots(nvox_, "refine solver vectors");
    check(cudaMemcpyAsync(slots_[0].get(), start_.get(), nvox_ * 4, cudaMemcpyDeviceToDevice, st), "start image");
    stream_.sync("refine setup");
  }

  std::array<double, 2> fit_intensity(bool) override { throw InvalidArgument("restore: the image engine maps no intensity"); }
  void map_intensity(double, double) override { throw InvalidArgument("restore: the image engine maps no intensity"); }

  void warp(int slot) override {
    set();
    check(cudaMemcpyAsync(f_.get(), slots_[slot].get(), nvox_ * 4, cudaMemcpyDeviceToDevice, stream_.get()), "refine image");
  }

  Terms cost(int slot, bool tv, bool penalty) override {
    set();
    const cudaStream_t st = stream_.get();
    Terms t;
    warp(slot);
    Event e0, e1, e2;
    e0.record(st);
    proj_->forward_residual(f_.get(), y_.get(), w_.get(), model_.get(), st);  // model = w (P f - y)
    sum_async(Product{model_.get(), model_.get()}, npix_, 0);
    e1.record(st);
    if (alpha_ > 0.f) {  // change = f - start, for the TV term and its gradient
      add_scaled_kernel<<<blocks_for(nvox_), kThreads, 0, st>>>(change_.get(), f_.get(), -1.0, start_.get(), nvox_);
      check_launch("refine change");
    }
    if (tv && alpha_ < 1.f) sum_async(TvTerm{f_.get(), d_, eta_}, nvox_, 1);
    if (tv && alpha_ > 0.f) sum_async(TvTerm{change_.get(), d_, eta_}, nvox_, 3);
    if (penalty) sum_async(SquaredDistance{f_.get(), start_.get()}, nvox_, 2);
    e2.record(st);
    const std::array<double, 4> r = fetch_sums<4>();
    t.data = r[0];
    if (tv) t.tv = (alpha_ < 1.f ? (1.0 - alpha_) * r[1] : 0.0) + (alpha_ > 0.f ? alpha_ * r[3] : 0.0);
    if (penalty) t.bending = r[2];
    times_.forward += Event::ms(e0, e1) * 1e-3;
    times_.tv += Event::ms(e1, e2) * 1e-3;
    if (!std::isfinite(t.data)) t.data = std::numeric_limits<double>::infinity();
    return t;
  }

  void gradient(const Weights& w, int out) override {
    set();
    const cudaStream_t st = stream_.get();
    Event e0, e1, e2;
    e0.record(st);
    proj_->back(model_.get(), adj_.get(), st);
    e1.record(st);
    image_gradient_kernel<<<voxel_grid(d_), kVoxelThreads, 0, st>>>(
        adj_.get(), f_.get(), start_.get(), alpha_ > 0.f ? change_.get() : f_.get(), d_, static_cast<float>(2 * w.data),
        static_cast<float>(w.tv), alpha_, static_cast<float>(2 * w.bending), eta_, slots_[out].get());
    check_launch("image gradient");
    e2.record(st);
    times_.adjoint += Event::ms(e0, e1) * 1e-3;
    times_.tv += Event::ms(e1, e2) * 1e-3;
  }

  Volume warped() override {
    set();
    return download_volume(grid_, f_.get(), nvox_, stream_, "download refined volume");
  }
  double check_data(int slot) override {
    if (!has_check_) throw InvalidArgument("restore: the image engine has no check views");
    set();
    const cudaStream_t st = stream_.get();
    warp(slot);
    Event e0, e1;
    e0.record(st);
    proj_->forward_residual(f_.get(), y_.get(), c_.get(), model_.get(), st);
    const double d = sum(Product{model_.get(), model_.get()}, npix_);
    e1.record(st);
    times_.forward += Event::ms(e0, e1) * 1e-3;
    return std::isfinite(d) ? d : std::numeric_limits<double>::infinity();
  }
  FloatBuffer field() override { return FloatBuffer(); }
  const PartTimes& times() const override { return times_; }

 private:
  float eta_, alpha_;
  Volume grid_;
  Dims d_{};
  std::size_t nvox_ = 0, npix_ = 0;
  std::unique_ptr<recon::DeviceProjector> proj_;
  DeviceBuffer<float> start_, f_, adj_, y_, w_, c_, model_, change_;
  bool has_check_ = false;
  PartTimes times_;
};

void require_device(int device_index) {
  const CudaInfo ci = cuda_info();
  if (!ci.available) throw DeviceError("restore: no CUDA device answers: " + ci.reason);
  if (device_index >= ci.device_count)
    throw DeviceError("restore: CUDA device " + std::to_string(device_index) + " does not exist (" + std::to_string(ci.device_count) +
                      " found)");
}

}  // namespace

std::unique_ptr<Engine> make_cuda_image_engine(const ImageProblem& p, int device_index) {
  require_device(device_index);
  return std::make_unique<CudaImageEngine>(p, device_index);
}

std::unique_ptr<Engine> make_cuda_engine(const LevelProblem& p, int device_index) {
  require_device(device_index);
  return std::make_unique<CudaEngine>(p, device_index);
}

}  // namespace ct4d::restore::detail
