// Ray-driven trilinear forward projector and its exact adjoint on the GPU. A volume too
// large for the card is processed in slabs along its third index axis (see
// project_split.hpp): every ray is set up against the whole volume, as when unsplit, and
// each slab takes the samples it owns, so each sample is computed once, by the same
// arithmetic, whatever the split.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "cuda_backend.hpp"
#include "cuda_common.cuh"
#include "project_split.hpp"

namespace ct4d::recon::cuda {

namespace {

constexpr int kMaxViews = detail::kProjectorViewsPerLaunch;  // views per launch

struct Grid {
  int nx, ny, nz;
  float sx, sy, sz;
};

/// The part of the volume on the GPU: samples with lo <= z < hi (z the third index
/// position in the whole volume) are taken; planes [k0, k0 + planes) are held, the
/// buffer's plane q being the volume's plane k0 + q.
struct Slab {
  float lo, hi;
  int k0, planes;
};

Slab slab_of(const detail::SlabBounds& b) { return {b.lo, b.hi, b.k0, b.planes_held}; }

/// Sets up the ray of pixel (i, j) of view p: base position of its first sample, the
/// step between samples (voxel index units), its length in mm (*st) and the sample
/// count. The samples lie `frac` of a voxel apart along the index axis the ray crosses
/// fastest: *st = frac / max_a |d_a|, d the direction in voxels per mm (so no axis
/// advances by more than `frac` of a voxel a sample). Same arithmetic in forward and
/// back, so the pair is an exact adjoint. `rays`: 12 floats per view (source, pixel
/// (0,0), u step, v step in voxel indices) in device memory, passed with each launch
/// (every thread of a block reads the same view: one broadcast).
__device__ inline int setup_ray(const float* __restrict__ rays, int p, int i, int j, const Grid& g, float frac, float b[3],
                                float ds[3], float* st) {
  const float* r = rays + 12 * p;
  float v[3], o[3], d[3];
  float len2 = 0.f;
  const float sp[3] = {g.sx, g.sy, g.sz};
  const float n[3] = {static_cast<float>(g.nx), static_cast<float>(g.ny), static_cast<float>(g.nz)};
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    o[a] = r[a];
    v[a] = fmaf(static_cast<float>(i), r[6 + a], fmaf(static_cast<float>(j), r[9 + a], r[3 + a])) - o[a];
    len2 += sp[a] * sp[a] * v[a] * v[a];
  }
  const float len = sqrtf(len2);
#pragma unroll
  for (int a = 0; a < 3; ++a) d[a] = v[a] / len;
  const float dmax = fmaxf(fabsf(d[0]), fmaxf(fabsf(d[1]), fabsf(d[2])));
  *st = 0.f;
  if (!(dmax > 0.f) || !isfinite(dmax)) return 0;
  const float step = frac / dmax;
  *st = step;
  float t0 = 0.f, t1 = len;
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    if (fabsf(d[a]) < 1e-12f) {
      if (o[a] <= -1.f || o[a] >= n[a]) return 0;
      continue;
    }
    float ta = (-1.f - o[a]) / d[a], tb = (n[a] - o[a]) / d[a];
    t0 = fmaxf(t0, fminf(ta, tb));
    t1 = fminf(t1, fmaxf(ta, tb));
  }
  if (t1 <= t0) return 0;
  const int m0 = static_cast<int>(ceilf(t0 / step - 0.5f));
  const int m1 = static_cast<int>(floorf(t1 / step - 0.5f));
  const float tb = (static_cast<float>(m0) + 0.5f) * step;
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    b[a] = fmaf(tb, d[a], o[a]);
    ds[a] = step * d[a];
  }
  return m1 >= m0 ? m1 - m0 + 1 : 0;
}

/// Sample m of the ray (b, ds): its trilinear cell (ci, cj, ck), the cell's lowest
/// corner, and its fractions (a, bb, c) along the three index axes.
struct SampleCell {
  int ci, cj, ck;
  float a, bb, c;
};
__device__ inline SampleCell sample_cell(int m, const float b[3], const float ds[3]) {
  const float fm = static_cast<float>(m);
  const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
  const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
  return {static_cast<int>(fx), static_cast<int>(fy), static_cast<int>(fz), x - fx, y - fy, z - fz};
}

/// Visits the rows (dk, dj) of the trilinear box of (x, y, z) that lie inside the volume
/// and the slab: f(offset of the row's voxel 0 in the slab's buffer, i, a, wj), the
/// box's corners of that row being i and i + 1 with weights wj (1 - a) and wj a.
template <typename F>
__device__ inline void box_rows(float x, float y, float z, const Grid& g, const Slab& sl, F&& f) {
  const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
  const int i = static_cast<int>(fx), j = static_cast<int>(fy), k = static_cast<int>(fz);
  const float a = x - fx, b = y - fy, c = z - fz;
#pragma unroll
  for (int dk = 0; dk < 2; ++dk) {
    const int kk = k + dk;
    if (kk < 0 || kk >= g.nz) continue;
    const int kl = kk - sl.k0;
    if (kl < 0 || kl >= sl.planes) continue;
    const float wk = dk ? c : 1.f - c;
#pragma unroll
    for (int dj = 0; dj < 2; ++dj) {
      const int jj = j + dj;
      if (jj < 0 || jj >= g.ny) continue;
      f(static_cast<size_t>(g.nx) * (static_cast<size_t>(jj) + static_cast<size_t>(g.ny) * kl), i, a, wk * (dj ? b : 1.f - b));
    }
  }
}

/// Whether the eight corners of the cell (i, j, k) (k - sl.k0 = kl in the slab's buffer)
/// all lie inside the volume and the slab.
__device__ inline bool corners_inside(int i, int j, int k, int kl, const Grid& g, const Slab& sl) {
  return i >= 0 && j >= 0 && k >= 0 && kl >= 0 && i + 1 < g.nx && j + 1 < g.ny && k + 1 < g.nz && kl + 1 < sl.planes;
}

/// Visits the trilinear corners of (x, y, z) inside the volume: f(index into the slab's
/// buffer, weight). Positions and weights are those of the whole volume; only the plane
/// index is shifted to the slab (the second test never fails for a sample the slab owns;
/// it keeps memory safe regardless).
/// `fast`: a sample whose eight corners are all inside the volume and the slab skips
/// the tests (same indices, same weights, same order).
template <typename F>
__device__ inline void corners(float x, float y, float z, const Grid& g, const Slab& sl, bool fast, F&& f) {
  if (fast) {
    const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
    const int i = static_cast<int>(fx), j = static_cast<int>(fy), k = static_cast<int>(fz);
    const float a = x - fx, b = y - fy, c = z - fz;
    const int kl = k - sl.k0;
    if (corners_inside(i, j, k, kl, g, sl)) {
      const size_t sy = static_cast<size_t>(g.nx), sz = sy * static_cast<size_t>(g.ny);
      const size_t base = static_cast<size_t>(i) + sy * static_cast<size_t>(j) + sz * static_cast<size_t>(kl);
#pragma unroll
      for (int dk = 0; dk < 2; ++dk) {
        const float wk = dk ? c : 1.f - c;
#pragma unroll
        for (int dj = 0; dj < 2; ++dj) {
          const float wj = wk * (dj ? b : 1.f - b);
          const size_t row = base + (dk ? sz : 0) + (dj ? sy : 0);
          f(row, wj * (1.f - a));
          f(row + 1, wj * a);
        }
      }
      return;
    }
  }
  box_rows(x, y, z, g, sl, [&](size_t row, int i, float a, float wj) {
#pragma unroll
    for (int di = 0; di < 2; ++di) {
      const int ii = i + di;
      if (ii >= 0 && ii < g.nx) f(row + static_cast<size_t>(ii), wj * (di ? a : 1.f - a));
    }
  });
}

/// The trilinear value of corners v (index 4 dk + 2 dj + di) at fractions (a, b, c), by
/// seven lerps (14 operations against the weighted sum's 23; 7% faster a forward on an
/// H200). Every exact CUDA forward kernel uses it, so their sums agree bit for bit; the
/// linear map is the weighted sum's (the CPU path's and the back projection's), so the
/// back projection stays its adjoint up to rounding.
__device__ inline float lerp3(const float v[8], float a, float b, float c) {
  const float x00 = fmaf(a, v[1] - v[0], v[0]), x01 = fmaf(a, v[3] - v[2], v[2]);
  const float x10 = fmaf(a, v[5] - v[4], v[4]), x11 = fmaf(a, v[7] - v[6], v[6]);
  const float y0 = fmaf(b, x01 - x00, x00), y1 = fmaf(b, x11 - x10, x10);
  return fmaf(c, y1 - y0, y0);
}

/// The exact sample at (x, y, z) of the slab's buffer by lerp3: corners outside
/// the volume or the slab read as zero. `fast` as in corners().
__device__ inline float sample_lerp(const float* __restrict__ vol, float x, float y, float z, const Grid& g, const Slab& sl, bool fast) {
  const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
  const int i = static_cast<int>(fx), j = static_cast<int>(fy), k = static_cast<int>(fz);
  const int kl = k - sl.k0;
  const size_t sy = static_cast<size_t>(g.nx), sz = sy * static_cast<size_t>(g.ny);
  float v[8];
  if (fast && corners_inside(i, j, k, kl, g, sl)) {
    const float* r = vol + static_cast<size_t>(i) + sy * static_cast<size_t>(j) + sz * static_cast<size_t>(kl);
#pragma unroll
    for (int n = 0; n < 8; ++n) v[n] = __ldg(r + (n & 1) + ((n >> 1) & 1) * sy + (n >> 2) * sz);
  } else {
#pragma unroll
    for (int n = 0; n < 8; ++n) {
      const int ii = i + (n & 1), jj = j + ((n >> 1) & 1), kk = k + (n >> 2), kq = kl + (n >> 2);
      const bool in = ii >= 0 && ii < g.nx && jj >= 0 && jj < g.ny && kk >= 0 && kk < g.nz && kq >= 0 && kq < sl.planes;
      v[n] = in ? __ldg(vol + static_cast<size_t>(ii) + sy * static_cast<size_t>(jj) + sz * static_cast<size_t>(kq)) : 0.f;
    }
  }
  return lerp3(v, x - fx, y - fy, z - fz);
}

/// Sums the samples of each ray that the slab owns. `out` carries the raw sum of a ray
/// from slab to slab: `begin` starts it at 0 (first slab), `end` scales it by the ray's step
/// (last slab); unsplit, one launch does both. Slabs in increasing z then add a ray's
/// samples in the order of the unsplit loop where the ray runs towards increasing z.
template <bool Tex, int Unroll>
__global__ void forward_kernel(const float* __restrict__ rays, cudaTextureObject_t tex, const float* __restrict__ vol,
                               float* __restrict__ out, Grid g, Slab sl, int nu, int nv, float frac, bool begin, bool end,
                               bool fast) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int p = blockIdx.z;
  if (i >= nu || j >= nv) return;
  float b[3], ds[3], step;
  const int ns = setup_ray(rays, p, i, j, g, frac, b, ds, &step);
  int ma, mb;
  detail::owned_samples(b[2], ds[2], ns, sl.lo, sl.hi, &ma, &mb);
  float* o = out + (static_cast<size_t>(p) * nv + j) * nu + i;
  float sum = begin ? 0.f : *o;
  // The texture holds the slab's planes from 0: only z moves (exact for slab 0).
  const float tz = 0.5f - static_cast<float>(sl.k0);
#pragma unroll Unroll
  for (int m = ma; m < mb; ++m) {
    const float fm = static_cast<float>(m);
    const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
    if (Tex) {
      sum += tex3D<float>(tex, x + 0.5f, y + 0.5f, z + tz);
    } else {
      sum += sample_lerp(vol, x, y, z, g, sl, fast);
    }
  }
  *o = end ? sum * step : sum;
}

/// The exact forward with the volume read from shared memory: the block's rays (one tile
/// of pixels of one view) walk the volume in chunks of kTileChunk planes along the
/// tile's dominant axis, in the direction its middle ray runs; each chunk's box of cells
/// is loaded once into a brick of shared memory (zeros outside the volume) and the rays
/// sample it. A ray's samples are taken in the order of forward_kernel's loop (chunk by
/// chunk along the ray, m increasing within a chunk), each by lerp3 on the same corner
/// values, so the sums are forward_kernel's bit for bit; a chunk whose box does not fit
/// the brick reads the volume directly. Whole volumes only.
/// Residual: ym not null, out = wm (P vol - ym) per pixel (ym, wm: the views' pixels, as
/// out), and a pixel of weight 0 is left out: 0, its ray not traced; null, out = P vol.
struct Residual {
  const float* ym = nullptr;
  const float* wm = nullptr;
};
template <int kTileChunk>
__global__ void forward_tiled_kernel(const float* __restrict__ rays, const float* __restrict__ vol, float* __restrict__ out,
                                     Grid g, int nu, int nv, float frac, Residual res);

/// Adds w0 at row[i] and w1 at row[i + 1], each where inside [0, nx). Where both are
/// inside and share one aligned group of four floats, one vector atomic adds them (with
/// zeros for the group's other two), halving the atomic operations; the buffer holds at
/// least three floats past its last plane so the group stays inside it.
__device__ inline void add_pair(float* row, int i, int nx, float w0, float w1) {
  const bool in0 = i >= 0 && i < nx, in1 = i >= -1 && i + 1 < nx;
#if defined(__CUDA_ARCH__) && __CUDA_ARCH__ >= 900
  if (in0 && in1) {
    float* p = row + i;
    const int q = static_cast<int>((reinterpret_cast<uintptr_t>(p) >> 2) & 3);
    if (q < 3) {
      float4 v = make_float4(0.f, 0.f, 0.f, 0.f);
      if (q == 0) v.x = w0, v.y = w1;
      else if (q == 1) v.y = w0, v.z = w1;
      else v.z = w0, v.w = w1;
      atomicAdd(reinterpret_cast<float4*>(p - q), v);
      return;
    }
  }
#endif
  if (in0) atomicAdd(row + i, w0);
  if (in1) atomicAdd(row + i + 1, w1);
}

/// Adds w to the cell (i, j, k) of the whole volume where it lies inside the volume and
/// the slab's planes; zero weights add nothing.
__device__ inline void add_cell(float* vol, int i, int j, int k, float w, const Grid& g, const Slab& sl) {
  if (w == 0.f || i < 0 || i >= g.nx || j < 0 || j >= g.ny || k < 0 || k >= g.nz) return;
  const int kl = k - sl.k0;
  if (kl < 0 || kl >= sl.planes) return;
  atomicAdd(vol + static_cast<size_t>(i) + static_cast<size_t>(g.nx) * (static_cast<size_t>(j) + static_cast<size_t>(g.ny) * kl), w);
}

/// How back projection adds a sample's eight corner shares into the volume.
enum BackMode : int {
  kBackCorners = 0,  ///< one atomic per corner
  kBackVector = 1,   ///< the two x-neighbours of each row in one float4 atomic where they can (add_pair)
  kBackMerge = 2,    ///< a ray's consecutive samples that share cells sum them in registers first
  kBackTiled = 3,    ///< a block's rays sum into a brick of shared memory, flushed once per chunk (back_tiled_kernel)
};

constexpr int kBrickFloats = 12 * 1024 - 64;  ///< the brick: 48 KiB of static shared memory, less the box

/// The exact adjoint with the atomics in shared memory: the block's rays (one tile of
/// pixels of one view) walk the volume in chunks of kTileChunk (8, 16 or 32) planes along the axis the
/// tile's middle ray advances fastest on; a chunk's samples (the same samples, positions
/// and corner weights as the other modes; a sample belongs to the chunk its dominant
/// coordinate falls in, found by bisection on the expression the forward evaluates) add
/// their corner shares into a brick of shared memory spanning the box they touch, and the
/// brick is then added to the volume once, one global atomic per touched cell instead of
/// one per sample and corner. A chunk whose box does not fit the brick adds straight to
/// the volume. Whole volumes only (no slabs); every thread of the block takes part in the
/// barriers, including those past the detector's edge.
/// A tile's dominant axis: the index axis along which the ray through the block's middle
/// pixel of view p advances fastest, and the sign of its advance (the same for every
/// thread of the block).
__device__ inline void tile_axis(const float* __restrict__ rays, int p, int* D, float* dir) {
  const float* r = rays + 12 * p;
  const float ic = static_cast<float>(blockIdx.x * blockDim.x + blockDim.x / 2);
  const float jc = static_cast<float>(blockIdx.y * blockDim.y + blockDim.y / 2);
  float best = -1.f;
  *D = 0;
  *dir = 1.f;
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    const float v = fmaf(ic, r[6 + a], fmaf(jc, r[9 + a], r[3 + a])) - r[a];
    if (fabsf(v) > best) best = fabsf(v), *D = a, *dir = v;
  }
}

/// Chunk q of a tile's walk along axis D (chunk q takes the samples whose D coordinate
/// lies in [q C - 1, (q + 1) C - 1); sample positions along D lie in [-1, n_D]): this
/// thread's samples [*ma, *mb) of its ray (b, ds, ns), found by bisection on the
/// expression the kernels evaluate, and the block's box of the cells they touch, lo and
/// d (cells per axis; d[0] == 0: no sample of the block, the same for every thread).
/// Every thread of the block calls it (three barriers); `box` is 6 ints of shared memory.
template <int C>
__device__ inline void chunk_box(int q, int D, int ns, const float b[3], const float ds[3], int* box, int* ma, int* mb, int lo[3],
                                 int d[3]) {
  if (threadIdx.x == 0 && threadIdx.y == 0) box[0] = box[1] = box[2] = 0x7fffffff, box[3] = box[4] = box[5] = -0x7fffffff;
  __syncthreads();
  *ma = *mb = 0;
  if (ns > 0) {
    detail::owned_samples(b[D], ds[D], ns, static_cast<float>(q * C - 1), static_cast<float>((q + 1) * C - 1), ma, mb);
    if (*mb > *ma) {
      const float f0 = static_cast<float>(*ma), f1 = static_cast<float>(*mb - 1);
#pragma unroll
      for (int a = 0; a < 3; ++a) {
        const float x0 = fmaf(f0, ds[a], b[a]), x1 = fmaf(f1, ds[a], b[a]);
        atomicMin(&box[a], static_cast<int>(floorf(fminf(x0, x1))));
        atomicMax(&box[3 + a], static_cast<int>(floorf(fmaxf(x0, x1))) + 1);
      }
    }
  }
  __syncthreads();
  const bool empty = box[3] < box[0];
#pragma unroll
  for (int a = 0; a < 3; ++a) {
    lo[a] = box[a];
    d[a] = empty ? 0 : box[3 + a] - box[a] + 1;
  }
  __syncthreads();
}

/// Visits this thread's cells of a d0 x d1 x d2 brick whose first cell is lo (brick
/// cells tid, tid + nth, ...): f(e, i, j, k), (i, j, k) the cell in the whole volume. The
/// cell's three indices advance by additions, not by a division and a remainder a cell.
template <typename F>
__device__ inline void brick_cells(int tid, int nth, int lo0, int lo1, int lo2, int d0, int d1, int cells, F&& f) {
  if (tid >= cells) return;
  int ii = tid % d0, jj = (tid / d0) % d1, kk = tid / (d0 * d1);
  const int s0 = nth % d0, s1 = (nth / d0) % d1, s2 = nth / (d0 * d1);
  for (int e = tid; e < cells; e += nth) {
    f(e, lo0 + ii, lo1 + jj, lo2 + kk);
    ii += s0;
    jj += s1;
    kk += s2;
    if (ii >= d0) ii -= d0, ++jj;
    if (jj >= d1) jj -= d1, ++kk;
  }
}

/// brick_cells for a brick wholly inside a volume of fewer than 2^31 voxels, four cells
/// a call: f(e, o, n), the brick cells e[u] at volume offsets o[u] for u < n (the offsets
/// advanced by 32-bit additions along with the cells' indices: no bounds test, no index
/// arithmetic a cell), so that a caller's four loads are in flight together.
template <typename F>
__device__ inline void brick_cells_inside(int tid, int nth, int base, int d0, int d1, int cells, int sy, int sz, F&& f) {
  if (tid >= cells) return;
  int ii = tid % d0, jj = (tid / d0) % d1;
  int off = base + ii + sy * jj + sz * (tid / (d0 * d1));
  const int s0 = nth % d0, s1 = (nth / d0) % d1, s2 = nth / (d0 * d1);
  const int step = s0 + sy * s1 + sz * s2, wrap0 = sy - d0, wrap1 = sz - sy * d1;
  for (int e = tid; e < cells; e += 4 * nth) {
    int o[4], es[4];
#pragma unroll
    for (int u = 0; u < 4; ++u) {
      es[u] = e + u * nth;
      o[u] = off;
      ii += s0;
      jj += s1;
      off += step;
      if (ii >= d0) ii -= d0, ++jj, off += wrap0;
      if (jj >= d1) jj -= d1, off += wrap1;
    }
    f(es, o, 1 + (es[1] < cells) + (es[2] < cells) + (es[3] < cells));
  }
}

/// Whether the box of d0 x d1 x d2 cells at lo lies inside the volume, and the volume's
/// offsets fit brick_cells_inside's 32 bits.
__device__ inline bool box_inside(int lo0, int lo1, int lo2, int d0, int d1, int d2, const Grid& g) {
  return lo0 >= 0 && lo1 >= 0 && lo2 >= 0 && lo0 + d0 <= g.nx && lo1 + d1 <= g.ny && lo2 + d2 <= g.nz &&
         static_cast<long long>(g.nx) * g.ny * g.nz < (1LL << 31);
}

/// The brick offset of cell (fx, fy, fz) (floats holding integers) of a brick of d0 x d1
/// cells at lo, computed in float and read off the bits: integers below 2^24 add and
/// multiply exactly in float, and a float in [2^23, 2^24) holds its integer part in its
/// low bits. `lo0b` is lo0 - 2^23 (the bias folded into the first subtraction). No
/// float-to-integer conversion, the scarce unit of a sample's arithmetic.
__device__ inline int brick_offset(float fx, float fy, float fz, float lo0b, float lo1, float lo2, float d0, float d1) {
  return __float_as_int(fmaf(d0, fmaf(d1, fz - lo2, fy - lo1), fx - lo0b)) - 0x4B000000;
}

/// round(x y) for |x y| < 2^22, by one fused multiply-add: floats near 1.5 x 2^23 are
/// spaced by 1, so the sum rounds the product to the nearest integer (ties to even).
__device__ inline int round_product(float x, float y) {
  return __float_as_int(fmaf(x, y, 12582912.f)) - 0x4B400000;
}

/// Where a deterministic back projection sums: integers (Acc: 32 or 64 bits) in units of
/// 2^-e over the whole volume, e fixed for the call by the largest |view value| (peak,
/// its bits) and `bound`, a bound on any cell's sum of |share| per unit of peak, so that
/// no cell's sum can reach 2^(bits - 2) (bits - 3 for the sum itself, one bit of headroom
/// for the rounding of its shares). Integer sums do not depend on the order of the adds:
/// the same views give the same volume, bit for bit. acc null: float atomics.
/// The 32-bit sums take the geometry's own bound, max (P^T 1) (fixed_bound); the 64-bit
/// ones a bound from the call's size alone (loose_bound), and serve to find the former.
template <typename Acc>
struct FixedSums {
  Acc* acc;
  const unsigned* peak;
  float bound;
};
using Sums32 = FixedSums<unsigned>;
using Sums64 = FixedSums<unsigned long long>;

/// e of s: false where the peak or the bound is zero or either is not finite (then the
/// float path).
template <typename Acc>
__device__ inline bool sums_exponent(const FixedSums<Acc>& s, int* e) {
  if (!s.acc) return false;
  const double pg = static_cast<double>(__uint_as_float(*s.peak)) * static_cast<double>(s.bound);
  if (!(pg > 0.0) || !isfinite(pg)) return false;
  *e = (8 * static_cast<int>(sizeof(Acc)) - 3) - ilogb(pg);
  return true;
}

/// A brick's integer sum in units of 2^-eb as units of 2^-eg (k = eg - eb): exact where
/// k >= 0, else rounded (half up); either way a function of v alone.
__device__ inline long long rescale(int v, int k) {
  return k >= 0 ? static_cast<long long>(v) * (1LL << k) : (static_cast<long long>(v) + (1LL << (-k - 1))) >> (-k);
}

/// The signed value of an accumulator's bits.
__device__ inline long long signed_sum(unsigned a) { return static_cast<int>(a); }
__device__ inline long long signed_sum(unsigned long long a) { return static_cast<long long>(a); }

/// peak = the bits of max |y| (a NaN's bits exceed infinity's); *peak starts at 0.
__global__ void abs_peak_kernel(const float* __restrict__ y, size_t n, unsigned* peak) {
  unsigned m = 0;
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    m = max(m, __float_as_uint(fabsf(y[q])));
  m = __reduce_max_sync(0xffffffffu, m);
  if ((threadIdx.x & 31) == 0) atomicMax(peak, m);
}

/// x = acc 2^-e where the fixed-point sums summed (else x keeps the float path's sums).
template <typename Acc>
__global__ void sums_to_float(FixedSums<Acc> s, float* __restrict__ x, size_t n) {
  int e = 0;
  if (!sums_exponent(s, &e)) return;
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    x[q] = static_cast<float>(ldexp(static_cast<double>(signed_sum(s.acc[q])), -e));
}

/// The brick sums in 32-bit fixed point: shared-memory integer atomics are one
/// instruction, float ones a compare-and-swap loop (3.4x slower on an H200). The scale is
/// the block's: each corner share w val scale (w <= 1) stays below 2^22 and a cell's sum
/// below 2^31, because one ray adds at most |val| (1 / delta + 1) to a cell (its trilinear
/// weights along the axis it advances fastest on, delta its step there, sum to at most
/// that) and the block has nth rays. Each share is rounded to a quantum of about 3e-7 of
/// the block's largest |val|.
/// With fixed-point sums (s.acc set), the bricks' sums go to s.acc at scales that are
/// powers of two, and so do the shares of a box too large for the brick: the result does
/// not depend on the order of the blocks. proj null: every view value is 1 (P^T 1).
template <int kTileChunk, typename Acc>
__global__ void back_tiled_kernel(const float* __restrict__ rays, const float* __restrict__ proj, float* __restrict__ vol,
                                  Grid g, int nu, int nv, float frac, FixedSums<Acc> fs) {
  __shared__ int brick[kBrickFloats];
  __shared__ int box[6];
  __shared__ unsigned peak[2];
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int p = blockIdx.z;
  const int tid = threadIdx.x + blockDim.x * threadIdx.y, nth = blockDim.x * blockDim.y;
  float b[3] = {0.f, 0.f, 0.f}, ds[3] = {0.f, 0.f, 0.f};
  int ns = 0;
  float val = 0.f;
  if (i < nu && j < nv) {
    const float pv = proj ? proj[(static_cast<size_t>(p) * nv + j) * nu + i] : 1.f;
    if (pv != 0.f) {
      float step;
      ns = setup_ray(rays, p, i, j, g, frac, b, ds, &step);
      val = pv * step;
    }
  }
  if (tid == 0) peak[0] = peak[1] = 0u;
  __syncthreads();
  if (ns > 0) {
    const float delta = fmaxf(fabsf(ds[0]), fmaxf(fabsf(ds[1]), fabsf(ds[2])));
    // Non-negative floats order as their bits; a NaN's bits exceed infinity's.
    atomicMax(&peak[0], __float_as_uint(fabsf(val)));
    atomicMax(&peak[1], __float_as_uint(fabsf(val) * (1.f / delta + 1.f)));
  }
  __syncthreads();
  const float vmax = __uint_as_float(peak[0]), bmax = __uint_as_float(peak[1]);
  // A non-finite value (never from the pipeline's data) takes the float path below,
  // which carries it into the volume as before.
  const bool fixed = vmax > 0.f && isfinite(vmax) && isfinite(bmax);
  int eg = 0;
  const bool det = sums_exponent(fs, &eg);
  // The block's scale; a power of two where the sums go on to fs.acc.
  float scale = fixed ? fminf(4.0e6f / vmax, 2.0e9f / (bmax * static_cast<float>(nth))) : 0.f;
  int k64 = 0;
  if (fixed && det) {
    const int eb = ilogbf(scale);
    scale = ldexpf(1.f, eb);
    k64 = eg - eb;
  }
  const float unscale = fixed ? 1.f / scale : 0.f;
  const float vs = val * scale;
  Acc* const acc = fs.acc;
  int D = 0;
  float dir = 1.f;
  tile_axis(rays, p, &D, &dir);
  const int nD = D == 0 ? g.nx : D == 1 ? g.ny : g.nz;
  const size_t sy = static_cast<size_t>(g.nx), sz = sy * static_cast<size_t>(g.ny);
  const int chunks = (nD + 1 + kTileChunk) / kTileChunk;
  for (int q = 0; q < chunks; ++q) {
    int ma, mb, lo[3], d[3];
    chunk_box<kTileChunk>(q, D, ns, b, ds, box, &ma, &mb, lo, d);
    if (d[0] == 0) continue;
    const int lo0 = lo[0], lo1 = lo[1], lo2 = lo[2], d0 = d[0], d1 = d[1], d2 = d[2];
    const bool in_brick = fixed && static_cast<long long>(d0) * d1 * d2 <= kBrickFloats;
    if (!in_brick) {  // straight to the volume, in float
      for (int m = ma; m < mb; ++m) {
        const SampleCell sc = sample_cell(m, b, ds);
        const int ci = sc.ci, cj = sc.cj, ck = sc.ck;
        const float a = sc.a, bb = sc.bb, c = sc.c;
#pragma unroll
        for (int n = 0; n < 8; ++n) {
          const float wk = (n >> 2) ? c : 1.f - c;
          const float wj = wk * ((n >> 1 & 1) ? bb : 1.f - bb);
          const float w = wj * ((n & 1) ? a : 1.f - a) * val;
          const int ii = ci + (n & 1), jj = cj + (n >> 1 & 1), kk = ck + (n >> 2);
          if (w != 0.f && ii >= 0 && ii < g.nx && jj >= 0 && jj < g.ny && kk >= 0 && kk < g.nz) {
            const size_t o = static_cast<size_t>(ii) + sy * static_cast<size_t>(jj) + sz * static_cast<size_t>(kk);
            if (det) atomicAdd(acc + o, static_cast<Acc>(__double2ll_rn(ldexp(static_cast<double>(w), eg))));
            else atomicAdd(vol + o, w);
          }
        }
      }
      continue;  // every thread of the block takes this branch alike (in_brick is the block's)
    }
    const int cells = d0 * d1 * d2, d01 = d0 * d1;
    const float lo0b = static_cast<float>(lo0) - 8388608.f, lo1f = static_cast<float>(lo1), lo2f = static_cast<float>(lo2);
    const float d0f = static_cast<float>(d0), d1f = static_cast<float>(d1);
    for (int e = tid; e < cells; e += nth) brick[e] = 0;
    __syncthreads();
    for (int m = ma; m < mb; ++m) {
      const float fm = static_cast<float>(m);
      const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
      const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
      const float a = x - fx, bb = y - fy, c = z - fz;
      int* r0 = brick + brick_offset(fx, fy, fz, lo0b, lo1f, lo2f, d0f, d1f);
      int* r2 = r0 + d01;
      const float w0 = (1.f - c) * vs, w1 = c * vs;
      const float w00 = w0 * (1.f - bb), w01 = w0 * bb, w10 = w1 * (1.f - bb), w11 = w1 * bb;
      atomicAdd(r0, round_product(w00, 1.f - a));
      atomicAdd(r0 + 1, round_product(w00, a));
      atomicAdd(r0 + d0, round_product(w01, 1.f - a));
      atomicAdd(r0 + d0 + 1, round_product(w01, a));
      atomicAdd(r2, round_product(w10, 1.f - a));
      atomicAdd(r2 + 1, round_product(w10, a));
      atomicAdd(r2 + d0, round_product(w11, 1.f - a));
      atomicAdd(r2 + d0 + 1, round_product(w11, a));
    }
    __syncthreads();
    if (box_inside(lo0, lo1, lo2, d0, d1, d2, g)) {
      brick_cells_inside(tid, nth, lo0 + g.nx * (lo1 + g.ny * lo2), d0, d1, cells, g.nx, g.nx * g.ny, [&](const int* e, const int* o, int n) {
                           int v[4];
#pragma unroll
                           for (int u = 0; u < 4; ++u) v[u] = u < n ? brick[e[u]] : 0;
#pragma unroll
                           for (int u = 0; u < 4; ++u) {
                             if (v[u] == 0) continue;
                             if (det) atomicAdd(acc + o[u], static_cast<Acc>(rescale(v[u], k64)));
                             else atomicAdd(vol + o[u], static_cast<float>(v[u]) * unscale);
                           }
                         });
    } else {
      brick_cells(tid, nth, lo0, lo1, lo2, d0, d1, cells, [&](int e, int ii, int jj, int kk) {
        const int v = brick[e];
        if (v == 0 || ii < 0 || ii >= g.nx || jj < 0 || jj >= g.ny || kk < 0 || kk >= g.nz) return;
        const size_t o = static_cast<size_t>(ii) + sy * static_cast<size_t>(jj) + sz * static_cast<size_t>(kk);
        if (det) atomicAdd(acc + o, static_cast<Acc>(rescale(v, k64)));
        else atomicAdd(vol + o, static_cast<float>(v) * unscale);
      });
    }
    // The next chunk clears the brick only after chunk_box's barriers.
  }
}

/// Scatters each ray's value into the samples the slab owns (the halo plane's share is
/// carried to the next slab by the host loop). Every mode adds the same corner weights of
/// the same samples; they differ in how many atomics carry them (and so in rounding
/// order only).
/// kBackMerge: the ray keeps its last sample's 2x2x2 cell shares in registers; the next
/// sample's box overlaps it (consecutive samples are one step apart, step <= one voxel
/// along the dominant axis), the shared cells carry over and only the cells the ray
/// leaves are written. Along a ray that mostly moves one cell in x per step, that halves
/// the atomics; where it stays in one cell, it writes nothing.
__global__ void back_kernel(const float* __restrict__ rays, const float* __restrict__ proj, float* __restrict__ vol, Grid g,
                            Slab sl, int nu, int nv, float frac, bool fast, int mode) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int p = blockIdx.z;
  if (i >= nu || j >= nv) return;
  const float pv = proj[(static_cast<size_t>(p) * nv + j) * nu + i];
  if (pv == 0.f) return;
  float b[3], ds[3], step;
  const int ns = setup_ray(rays, p, i, j, g, frac, b, ds, &step);
  const float val = pv * step;
  int ma, mb;
  detail::owned_samples(b[2], ds[2], ns, sl.lo, sl.hi, &ma, &mb);
  if (mode == kBackMerge) {
    float pw[8];  // pending shares of cells (pi + (o & 1), pj + (o >> 1 & 1), pk + (o >> 2)), from sample m - 1
    int pi = 0, pj = 0, pk = 0;
    for (int m = ma; m < mb; ++m) {
      const SampleCell sc = sample_cell(m, b, ds);
      const int ci = sc.ci, cj = sc.cj, ck = sc.ck;
      const float a = sc.a, bb = sc.bb, c = sc.c;
      float nw[8];
#pragma unroll
      for (int n = 0; n < 8; ++n) {
        const float wk = (n >> 2) ? c : 1.f - c;
        const float wj = wk * ((n >> 1 & 1) ? bb : 1.f - bb);
        nw[n] = wj * ((n & 1) ? a : 1.f - a) * val;
      }
      if (m > ma) {
        const int dx = ci - pi, dy = cj - pj, dz = ck - pk;
#pragma unroll
        for (int o = 0; o < 8; ++o) {
          const int na = (o & 1) - dx, nb = (o >> 1 & 1) - dy, nc = (o >> 2) - dz;
          if ((na | nb | nc) & ~1) {  // outside the new box: the ray has left this cell
            add_cell(vol, pi + (o & 1), pj + (o >> 1 & 1), pk + (o >> 2), pw[o], g, sl);
          } else {
            const int t = na + 2 * nb + 4 * nc;
#pragma unroll
            for (int n = 0; n < 8; ++n) nw[n] += n == t ? pw[o] : 0.f;
          }
        }
      }
#pragma unroll
      for (int n = 0; n < 8; ++n) pw[n] = nw[n];
      pi = ci, pj = cj, pk = ck;
    }
    if (mb > ma) {
#pragma unroll
      for (int o = 0; o < 8; ++o) add_cell(vol, pi + (o & 1), pj + (o >> 1 & 1), pk + (o >> 2), pw[o], g, sl);
    }
    return;
  }
  for (int m = ma; m < mb; ++m) {
    const float fm = static_cast<float>(m);
    const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
    if (mode == kBackCorners) {
      corners(x, y, z, g, sl, fast, [&](size_t idx, float w) { atomicAdd(vol + idx, w * val); });
      continue;
    }
    box_rows(x, y, z, g, sl, [&](size_t row, int ci, float a, float wj) {
      add_pair(vol + row, ci, g.nx, wj * (1.f - a) * val, wj * a * val);
    });
  }
}

template <int kTileChunk>
__global__ void forward_tiled_kernel(const float* __restrict__ rays, const float* __restrict__ vol, float* __restrict__ out,
                                     Grid g, int nu, int nv, float frac, Residual res) {
  __shared__ float brick[kBrickFloats];
  __shared__ int box[6];
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  const int j = blockIdx.y * blockDim.y + threadIdx.y;
  const int p = blockIdx.z;
  const int tid = threadIdx.x + blockDim.x * threadIdx.y, nth = blockDim.x * blockDim.y;
  const bool mine = i < nu && j < nv;
  const size_t o = (static_cast<size_t>(p) * nv + j) * nu + i;
  const bool traced = mine && !(res.ym && res.wm[o] == 0.f);
  float b[3] = {0.f, 0.f, 0.f}, ds[3] = {0.f, 0.f, 0.f}, step = 0.f;
  const int ns = traced ? setup_ray(rays, p, i, j, g, frac, b, ds, &step) : 0;
  int D = 0;
  float dir = 1.f;
  tile_axis(rays, p, &D, &dir);
  const int nD = D == 0 ? g.nx : D == 1 ? g.ny : g.nz;
  const size_t sy = static_cast<size_t>(g.nx), sz = sy * static_cast<size_t>(g.ny);
  const Slab whole{-INFINITY, INFINITY, 0, g.nz};
  const int chunks = (nD + 1 + kTileChunk) / kTileChunk;
  float sum = 0.f;
  for (int c = 0; c < chunks; ++c) {
    int ma, mb, lo[3], d[3];
    chunk_box<kTileChunk>(dir >= 0.f ? c : chunks - 1 - c, D, ns, b, ds, box, &ma, &mb, lo, d);
    if (d[0] == 0) continue;
    const int lo0 = lo[0], lo1 = lo[1], lo2 = lo[2], d0 = d[0], d1 = d[1], d2 = d[2];
    const bool in_brick = static_cast<long long>(d0) * d1 * d2 <= kBrickFloats;
    const int cells = in_brick ? d0 * d1 * d2 : 0;
    if (box_inside(lo0, lo1, lo2, d0, d1, d2, g)) {
      brick_cells_inside(tid, nth, lo0 + g.nx * (lo1 + g.ny * lo2), d0, d1, cells, g.nx, g.nx * g.ny,
                         [&](const int* e, const int* o, int n) {
                           float v[4];
#pragma unroll
                           for (int u = 0; u < 4; ++u) v[u] = u < n ? __ldg(vol + o[u]) : 0.f;
#pragma unroll
                           for (int u = 0; u < 4; ++u)
                             if (u < n) brick[e[u]] = v[u];
                         });
    } else {
      brick_cells(tid, nth, lo0, lo1, lo2, d0, d1, cells, [&](int e, int ii, int jj, int kk) {
        brick[e] = ii >= 0 && ii < g.nx && jj >= 0 && jj < g.ny && kk >= 0 && kk < g.nz
                       ? __ldg(vol + static_cast<size_t>(ii) + sy * static_cast<size_t>(jj) + sz * static_cast<size_t>(kk))
                       : 0.f;
      });
    }
    __syncthreads();
    if (in_brick) {
      const float lo0b = static_cast<float>(lo0) - 8388608.f, lo1f = static_cast<float>(lo1), lo2f = static_cast<float>(lo2);
      const float d0f = static_cast<float>(d0), d1f = static_cast<float>(d1);
      const int d01 = d0 * d1;
      for (int m = ma; m < mb; ++m) {
        const float fm = static_cast<float>(m);
        const float x = fmaf(fm, ds[0], b[0]), y = fmaf(fm, ds[1], b[1]), z = fmaf(fm, ds[2], b[2]);
        const float fx = floorf(x), fy = floorf(y), fz = floorf(z);
        const float* r0 = brick + brick_offset(fx, fy, fz, lo0b, lo1f, lo2f, d0f, d1f);
        const float* r2 = r0 + d01;
        const float v[8] = {r0[0], r0[1], r0[d0], r0[d0 + 1], r2[0], r2[1], r2[d0], r2[d0 + 1]};
        sum += lerp3(v, x - fx, y - fy, z - fz);
      }
    } else {
      for (int m = ma; m < mb; ++m) {
        const float fm = static_cast<float>(m);
        sum += sample_lerp(vol, fmaf(fm, ds[0], b[0]), fmaf(fm, ds[1], b[1]), fmaf(fm, ds[2], b[2]), g, whole, false);
      }
    }
  }
  if (mine) {
    const float v = __fmul_rn(sum, step);  // rounded as forward() stores it: never fused into the difference
    out[o] = !res.ym ? v : traced ? res.wm[o] * (v - res.ym[o]) : 0.f;
  }
}

/// out = w (out - y), n pixels, 0 where w is 0: the residual where the forward is not the
/// tiled kernel (as forward_tiled_kernel's with a Residual).
__global__ void residual_pixels(float* __restrict__ out, const float* __restrict__ y, const float* __restrict__ w, size_t n) {
  for (size_t q = blockIdx.x * static_cast<size_t>(blockDim.x) + threadIdx.x; q < n; q += static_cast<size_t>(gridDim.x) * blockDim.x)
    out[q] = w[q] == 0.f ? 0.f : w[q] * (out[q] - y[q]);
}

/// forward_tiled_kernel with `chunk` planes a brick (8, 16 or 32; anything else 16).
void launch_forward_tiled(int chunk, dim3 gr, dim3 bl, cudaStream_t st, const float* rays, const float* vol, float* out, const Grid& g,
                          int nu, int nv, float frac, Residual res = {}) {
  if (chunk == 8) forward_tiled_kernel<8><<<gr, bl, 0, st>>>(rays, vol, out, g, nu, nv, frac, res);
  else if (chunk == 32) forward_tiled_kernel<32><<<gr, bl, 0, st>>>(rays, vol, out, g, nu, nv, frac, res);
  else forward_tiled_kernel<16><<<gr, bl, 0, st>>>(rays, vol, out, g, nu, nv, frac, res);
}

/// back_tiled_kernel with `chunk` planes a brick (8, 16 or 32; anything else 16).
template <typename Acc>
void launch_tiled(int chunk, dim3 gr, dim3 bl, cudaStream_t st, const float* rays, const float* proj, float* vol, const Grid& g,
                  int nu, int nv, float frac, const FixedSums<Acc>& s) {
  if (chunk == 8) back_tiled_kernel<8, Acc><<<gr, bl, 0, st>>>(rays, proj, vol, g, nu, nv, frac, s);
  else if (chunk == 32) back_tiled_kernel<32, Acc><<<gr, bl, 0, st>>>(rays, proj, vol, g, nu, nv, frac, s);
  else back_tiled_kernel<16, Acc><<<gr, bl, 0, st>>>(rays, proj, vol, g, nu, nv, frac, s);
}

/// The 64-bit sums' bound for a call of `rays` rays through grid g at `frac`: a ray adds
/// at most (1 / delta + 1) of its value to a cell, delta = frac its step along the axis it
/// crosses fastest (index units), and its value is the view's times its step, at most
/// frac |s| mm (frac / max_a |d_a| with sum_a (s_a d_a)^2 = 1); 1% margin each for rounding.
float loose_bound(double rays, const Grid& g, double frac) {
  const double sx = g.sx, sy = g.sy, sz = g.sz;
  const double step = 1.01 * frac * std::sqrt(sx * sx + sy * sy + sz * sz);
  return static_cast<float>(1.01 * rays * (1.0 / frac + 1.0) * step);
}

/// Clears acc and peak and finds the peak of the views at y (device); the caller then
/// launches the tiled kernels with the returned sums and calls finish_sums.
template <typename Acc>
FixedSums<Acc> start_sums(Acc* acc, unsigned* peak, size_t voxels, const float* y, size_t pixels, float bound, cudaStream_t st) {
  check(cudaMemsetAsync(acc, 0, voxels * sizeof(Acc), st), "back projection sums");
  check(cudaMemsetAsync(peak, 0, sizeof(unsigned), st), "back projection peak");
  const unsigned blocks = static_cast<unsigned>(std::min<size_t>((pixels + 255) / 256, 4096));
  abs_peak_kernel<<<std::max(1u, blocks), 256, 0, st>>>(y, pixels, peak);
  check_launch("back projection peak");
  return {acc, peak, bound};
}

template <typename Acc>
void finish_sums(const FixedSums<Acc>& s, float* x, size_t voxels, cudaStream_t st) {
  const unsigned blocks = static_cast<unsigned>(std::min<size_t>((voxels + 255) / 256, 1u << 16));
  sums_to_float<<<std::max(1u, blocks), 256, 0, st>>>(s, x, voxels);
  check_launch("back projection sums to float");
}

dim3 launch_grid(dim3 b, int nu, int nv, int views) { return dim3((nu + b.x - 1) / b.x, (nv + b.y - 1) / b.y, views); }

/// The 32-bit sums' bound of a geometry (views rays at `rays`, device): max over the
/// cells of P^T 1, the sum of every ray's step times its weights there, found by the
/// tiled back projection of ones in 64-bit sums (so the same geometry gives the same
/// bound, bit for bit), plus 1% for the rounding of the shares. A cell's sum of the
/// shares of views y is then at most max |y| times the bound. Synchronises the stream.
float fixed_bound(const float* rays, std::int64_t views, const Grid& g, int nu, int nv, float frac, int chunk, dim3 bl,
                  cudaStream_t st) {
  const size_t n = static_cast<size_t>(g.nx) * g.ny * g.nz;
  DeviceBuffer<unsigned long long> acc(n, "back projection bound sums");
  DeviceBuffer<float> ones(n, "back projection bound volume");
  DeviceBuffer<unsigned> peak(2, "back projection bound peak");
  check(cudaMemsetAsync(acc.get(), 0, n * sizeof(unsigned long long), st), "back projection bound sums");
  check(cudaMemsetAsync(ones.get(), 0, n * sizeof(float), st), "back projection bound volume");
  const unsigned bits[2] = {0x3f800000u, 0u};  // the views' peak, 1; the volume's, found below
  check(cudaMemcpyAsync(peak.get(), bits, sizeof(bits), cudaMemcpyHostToDevice, st), "back projection bound peak");
  const Sums64 s{acc.get(), peak.get(), loose_bound(static_cast<double>(views) * nu * nv, g, frac)};
  for (std::int64_t c = 0; c < views; c += kMaxViews) {
    const int nc = static_cast<int>(std::min<std::int64_t>(kMaxViews, views - c));
    launch_tiled(chunk, launch_grid(bl, nu, nv, nc), bl, st, rays + 12 * static_cast<size_t>(c), nullptr, ones.get(), g, nu, nv, frac, s);
    check_launch("back projection bound");
  }
  finish_sums(s, ones.get(), n, st);
  const unsigned blocks = static_cast<unsigned>(std::min<size_t>((n + 255) / 256, 4096));
  abs_peak_kernel<<<std::max(1u, blocks), 256, 0, st>>>(ones.get(), n, peak.get() + 1);
  check_launch("back projection bound peak");
  unsigned m = 0;
  check(cudaMemcpyAsync(&m, peak.get() + 1, sizeof(m), cudaMemcpyDeviceToHost, st), "back projection bound peak");
  check(cudaStreamSynchronize(st), "back projection bound");
  float v;
  std::memcpy(&v, &m, sizeof(v));
  return 1.01f * v;
}

/// The ray geometry of every view in device memory (12 floats a view).
DeviceBuffer<float> upload_rays(const std::vector<detail::RayView>& rv, cudaStream_t st) {
  const int count = static_cast<int>(rv.size());
  std::vector<float> h(static_cast<size_t>(count) * 12);
  for (int q = 0; q < count; ++q) {
    const auto& r = rv[q];
    for (int a = 0; a < 3; ++a) {
      h[q * 12 + a] = static_cast<float>(r.src[a]);
      h[q * 12 + 3 + a] = static_cast<float>(r.det0[a]);
      h[q * 12 + 6 + a] = static_cast<float>(r.du[a]);
      h[q * 12 + 9 + a] = static_cast<float>(r.dv[a]);
    }
  }
  DeviceBuffer<float> d(h.size(), "ray geometry");
  check(cudaMemcpyAsync(d.get(), h.data(), h.size() * sizeof(float), cudaMemcpyHostToDevice, st), "ray geometry");
  // The host copy must outlive the asynchronous copy.
  check(cudaStreamSynchronize(st), "ray geometry");
  return d;
}

Grid grid_of(const Volume& x) {
  return {static_cast<int>(x.size[0]), static_cast<int>(x.size[1]), static_cast<int>(x.size[2]),
          static_cast<float>(x.spacing_mm[0]), static_cast<float>(x.spacing_mm[1]), static_cast<float>(x.spacing_mm[2])};
}

/// The memory plan for this card under the caller's cap (see detail::plan_projector).
detail::ProjectorPlan plan_for(const Volume& x, const ProjectionStack& y, std::uint64_t mem_limit, const char* what) {
  std::uint64_t limit = static_cast<std::uint64_t>(0.9 * static_cast<double>(free_device_bytes()));
  if (mem_limit) limit = std::min(limit, mem_limit);
  return detail::plan_projector(limit, x.size[0], x.size[1], x.size[2], y.pixels_per_view(), y.count(), what);
}

void record(const detail::ProjectorPlan& pl, ReconSummary& s) {
  s.slabs = pl.slabs;
  s.view_batches = pl.batches;
  s.notes += detail::describe(pl);
}

/// What forward and back projection derive from the volume, the views and the plan.
struct Job {
  Job(const Volume& x, const ProjectionStack& y, const detail::ProjectorPlan& pl)
      : rv(detail::ray_views(y.geometry, x)), g(grid_of(x)), nu(static_cast<int>(y.nu())), nv(static_cast<int>(y.nv())),
        P(y.count()), plane(static_cast<size_t>(g.nx) * g.ny), view(static_cast<size_t>(nu) * nv),
        held(static_cast<size_t>(pl.buffer_planes())) {}
  std::vector<detail::RayView> rv;
  Grid g;
  int nu, nv;
  std::int64_t P;
  size_t plane, view, held;  ///< floats per volume plane and per view; planes held on the GPU
};

/// Forward projection under plan `pl`: for each batch of views, the slabs in turn (the
/// rays' raw sums stay on the GPU between them). `repeats` > 0 times each launch
/// (benchmarks); only unsplit, where a launch can be repeated without changing y.
void run_forward(const Volume& x, ProjectionStack& y, double frac, bool texture, const detail::ProjectorPlan& pl,
                 double* kernel_ms, int repeats) {
  const Job jb(x, y, pl);
  y.data.assign(jb.view * jb.P, 0.f);
  Stream st;
  DeviceBuffer<float> dvol;
  std::unique_ptr<TextureArray> tvol;
  if (texture) tvol = std::make_unique<TextureArray>(jb.g.nx, jb.g.ny, jb.held, false, "projector volume texture");
  else dvol = DeviceBuffer<float>(jb.held * jb.plane, "projector volume");
  DeviceBuffer<float> dproj(static_cast<size_t>(pl.batch) * jb.view, "projector views");
  const DeviceBuffer<float> rays = upload_rays(jb.rv, st.get());
  // The texture filters across one plane past the last one a slab holds: planes a thin
  // last slab leaves must read as zero, like the border of the whole volume. (Reads of
  // the linear buffer stop at Slab::planes.)
  std::vector<float> zero;
  if (texture && pl.slabs > 1) zero.assign(jb.plane, 0.f);
  auto load = [&](const Slab& sl) {
    const float* src = x.data.data() + static_cast<size_t>(sl.k0) * jb.plane;
    if (texture) {
      tvol->copy_in(src, 0, static_cast<size_t>(sl.planes), cudaMemcpyHostToDevice, st.get());
      for (size_t q = static_cast<size_t>(sl.planes); q < jb.held; ++q) tvol->copy_in(zero.data(), q, 1, cudaMemcpyHostToDevice, st.get());
    } else {
      check(cudaMemcpyAsync(dvol.get(), src, static_cast<size_t>(sl.planes) * jb.plane * 4, cudaMemcpyHostToDevice, st.get()),
            "upload volume");
    }
  };
  const int runs = pl.slabs == 1 && repeats > 0 ? repeats + 1 : 1;
  const Tuning& tu = tuning();
  const dim3 bl = texture ? dim3(tu.tex_block_x, tu.tex_block_y) : dim3(tu.exact_block_x, tu.exact_block_y);
  const float fs = static_cast<float>(frac);
  const bool fast = tu.exact_fast, u4 = (texture ? tu.tex_unroll : tu.exact_unroll) == 4;
  Event e0, e1;
  std::vector<double> times;
  for (std::int64_t first = 0; first < jb.P; first += pl.batch) {
    const int nb = static_cast<int>(std::min<std::int64_t>(pl.batch, jb.P - first));
    for (int k = 0; k < pl.slabs; ++k) {
      const Slab sl = slab_of(detail::slab_bounds(pl, k, jb.g.nz));
      // A whole volume goes up once; slabs go up again for each batch of views.
      if (pl.slabs > 1 || first == 0) load(sl);
      for (int c = 0; c < nb; c += kMaxViews) {
        const int nc = std::min(kMaxViews, nb - c);
        const float* rc = rays.get() + 12 * static_cast<size_t>(first + c);
        float* out = dproj.get() + static_cast<size_t>(c) * jb.view;
        const bool begin = k == 0, end = k + 1 == pl.slabs;
        const dim3 gr = launch_grid(bl, jb.nu, jb.nv, nc);
        for (int r = 0; r < runs; ++r) {
          e0.record(st.get());
          if (texture && u4)
            forward_kernel<true, 4><<<gr, bl, 0, st.get()>>>(rc, tvol->tex(), nullptr, out, jb.g, sl, jb.nu, jb.nv, fs, begin, end, false);
          else if (texture)
            forward_kernel<true, 1><<<gr, bl, 0, st.get()>>>(rc, tvol->tex(), nullptr, out, jb.g, sl, jb.nu, jb.nv, fs, begin, end, false);
          else if (tu.forward_tiled && pl.slabs == 1)
            launch_forward_tiled(tu.back_chunk, gr, bl, st.get(), rc, dvol.get(), out, jb.g, jb.nu, jb.nv, fs);
          else if (u4)
            forward_kernel<false, 4><<<gr, bl, 0, st.get()>>>(rc, 0, dvol.get(), out, jb.g, sl, jb.nu, jb.nv, fs, begin, end, fast);
          else
            forward_kernel<false, 1><<<gr, bl, 0, st.get()>>>(rc, 0, dvol.get(), out, jb.g, sl, jb.nu, jb.nv, fs, begin, end, fast);
          check_launch("forward projection");
          e1.record(st.get());
          if (repeats > 0 && r > 0) times.push_back(Event::ms(e0, e1));
        }
      }
    }
    check(cudaMemcpyAsync(y.data.data() + static_cast<size_t>(first) * jb.view, dproj.get(), static_cast<size_t>(nb) * jb.view * 4,
                          cudaMemcpyDeviceToHost, st.get()), "download views");
  }
  st.sync("forward projection");
  if (kernel_ms) *kernel_ms = median_ms(times);
}

/// Back projection under the plan: for each slab, every batch of views scatters into the
/// slab's planes and its halo plane. The halo (the next slab's first plane) then moves to
/// the buffer's plane 0 and the next slab adds to it, so each plane receives every
/// sample's share once. `repeats` > 0 times the kernels (benchmarks; unsplit only: the
/// volume is cleared before each run).
void run_back(const ProjectionStack& y, Volume& x, double frac, const detail::ProjectorPlan& pl, double* kernel_ms, int repeats) {
  const Job jb(x, y, pl);
  Stream st;
  // Three floats of slack past the last plane for the vector atomics (add_pair).
  DeviceBuffer<float> dvol(jb.held * jb.plane + 4, "back projection volume");
  DeviceBuffer<float> dproj(static_cast<size_t>(pl.batch) * jb.view, "back projection views");
  const DeviceBuffer<float> rays = upload_rays(jb.rv, st.get());
  const bool fast = tuning().back_fast;
  const int mode = tuning().back_mode;
  const dim3 bl(tuning().back_block_x, tuning().back_block_y);
  const int runs = pl.slabs == 1 && pl.batches == 1 && repeats > 0 ? repeats + 1 : 1;
  // The tiled kernels of a whole volume with every view on the card sum in 32-bit fixed
  // point (Sums32) at the geometry's bound: the same views give the same volume, bit for
  // bit, and the volume DeviceProjector::back gives.
  const bool det = mode == kBackTiled && pl.slabs == 1 && pl.batches == 1 && tuning().back_fixed;
  DeviceBuffer<unsigned> acc(det ? jb.plane * jb.g.nz : 0, "back projection sums");
  DeviceBuffer<unsigned> peak(det ? 1 : 0, "back projection peak");
  const float bound = det ? fixed_bound(rays.get(), jb.P, jb.g, jb.nu, jb.nv, static_cast<float>(frac), tuning().back_chunk, bl, st.get()) : 0.f;
  Event e0, e1;
  std::vector<double> times;
  for (int r = 0; r < runs; ++r) {
    check(cudaMemsetAsync(dvol.get(), 0, (jb.held * jb.plane + 4) * 4, st.get()), "memset");
    for (int k = 0; k < pl.slabs; ++k) {
      const Slab sl = slab_of(detail::slab_bounds(pl, k, jb.g.nz));
      for (std::int64_t first = 0; first < jb.P; first += pl.batch) {
        const int nb = static_cast<int>(std::min<std::int64_t>(pl.batch, jb.P - first));
        // Views that all fit go up once; batches go up again for each slab.
        if ((pl.batches > 1 || k == 0) && r == 0)
          check(cudaMemcpyAsync(dproj.get(), y.view(first), static_cast<size_t>(nb) * jb.view * 4, cudaMemcpyHostToDevice, st.get()),
                "upload views");
        e0.record(st.get());
        Sums32 s32{nullptr, nullptr, 0.f};
        if (det) s32 = start_sums(acc.get(), peak.get(), jb.plane * jb.g.nz, dproj.get(), static_cast<size_t>(nb) * jb.view, bound, st.get());
        for (int c = 0; c < nb; c += kMaxViews) {
          const int nc = std::min(kMaxViews, nb - c);
          const float* views = dproj.get() + static_cast<size_t>(c) * jb.view;
          const float* rc = rays.get() + 12 * static_cast<size_t>(first + c);
          if (mode == kBackTiled && pl.slabs == 1)
            launch_tiled(tuning().back_chunk, launch_grid(bl, jb.nu, jb.nv, nc), bl, st.get(), rc, views,
                         dvol.get(), jb.g, jb.nu, jb.nv, static_cast<float>(frac), s32);
          else
            back_kernel<<<launch_grid(bl, jb.nu, jb.nv, nc), bl, 0, st.get()>>>(rc, views, dvol.get(), jb.g, sl, jb.nu, jb.nv,
                                                                                 static_cast<float>(frac), fast,
                                                                                 mode == kBackTiled ? kBackMerge : mode);
          check_launch("back projection");
        }
        if (det) finish_sums(s32, dvol.get(), jb.plane * jb.g.nz, st.get());
        e1.record(st.get());
        if (r > 0) times.push_back(Event::ms(e0, e1));
      }
      if (r + 1 < runs) continue;
      const size_t owned = static_cast<size_t>(std::min<std::int64_t>(pl.planes, jb.g.nz - sl.k0));
      check(cudaMemcpyAsync(x.data.data() + static_cast<size_t>(sl.k0) * jb.plane, dvol.get(), owned * jb.plane * 4,
                            cudaMemcpyDeviceToHost, st.get()), "download volume");
      if (k + 1 < pl.slabs) {
        check(cudaMemcpyAsync(dvol.get(), dvol.get() + owned * jb.plane, jb.plane * 4, cudaMemcpyDeviceToDevice, st.get()),
              "carry halo plane");
        check(cudaMemsetAsync(dvol.get() + jb.plane, 0, (jb.held - 1) * jb.plane * 4, st.get()), "memset");
      }
    }
  }
  st.sync("back projection");
  if (kernel_ms) *kernel_ms = median_ms(times);
}

}  // namespace

Tuning& tuning() {
  // For benchmarks, read once: CT4D_BACK_MODE (0..3), CT4D_BACK_CHUNK (8, 16, 32; the
  // forward's too) and CT4D_BACK_BLOCK ("32x8") choose the back projection's mode, brick
  // depth and block, CT4D_BACK_FIXED (0, 1) whether mode 3 sums in fixed point
  // (where the caller allows); CT4D_FORWARD_TILED (0, 1) and CT4D_FORWARD_BLOCK ("16x16")
  // the exact forward's kernel and block.
  // A block "BXxBY" from the environment variable `name` (at most 1024 threads, whole warps).
  auto read_block = [](const char* name, int& x, int& y) {
    const char* e = std::getenv(name);
    int bx = 0, by = 0;
    if (e && std::sscanf(e, "%dx%d", &bx, &by) == 2 && bx > 0 && by > 0 && bx * by <= 1024 && bx * by % 32 == 0) x = bx, y = by;
  };
  static Tuning t = [&] {
    Tuning u;
    if (const char* e = std::getenv("CT4D_BACK_MODE")) {
      const int m = std::atoi(e);
      if (m >= 0 && m <= 3) u.back_mode = m;
    }
    if (const char* e = std::getenv("CT4D_FORWARD_TILED")) u.forward_tiled = std::atoi(e) != 0;
    if (const char* e = std::getenv("CT4D_BACK_CHUNK")) {
      const int c = std::atoi(e);
      if (c == 8 || c == 16 || c == 32) u.back_chunk = c;
    }
    if (const char* e = std::getenv("CT4D_BACK_FIXED")) u.back_fixed = std::atoi(e) != 0;
    read_block("CT4D_FORWARD_BLOCK", u.exact_block_x, u.exact_block_y);
    read_block("CT4D_BACK_BLOCK", u.back_block_x, u.back_block_y);
    return u;
  }();
  return t;
}

void forward(int device, const Volume& x, ProjectionStack& y, double frac, bool texture, std::uint64_t mem_limit,
             ReconSummary& s) {
  check(cudaSetDevice(device), "set device");
  const detail::ProjectorPlan pl = plan_for(x, y, mem_limit, "forward projection");
  record(pl, s);
  run_forward(x, y, frac, texture, pl, nullptr, 0);
}

void back(int device, const ProjectionStack& y, Volume& x, double frac, std::uint64_t mem_limit, ReconSummary& s) {
  check(cudaSetDevice(device), "set device");
  const detail::ProjectorPlan pl = plan_for(x, y, mem_limit, "back projection");
  record(pl, s);
  run_back(y, x, frac, pl, nullptr, 0);
}

double back_bench(const ProjectionStack& y, Volume& x, double frac, int repeats) {
  check(cudaSetDevice(0), "set device");
  const detail::ProjectorPlan pl = plan_for(x, y, 0, "back bench");
  double ms = 0;
  run_back(y, x, frac, pl, &ms, std::max(1, repeats));
  return ms;
}

DeviceTimings forward_bench(const Volume& x, ProjectionStack& y, double frac, bool texture, int repeats) {
  check(cudaSetDevice(0), "set device");
  DeviceTimings t;
  const detail::ProjectorPlan pl = plan_for(x, y, 0, "forward bench");
  run_forward(x, y, frac, texture, pl, &t.forward_ms, std::max(1, repeats));
  t.views_per_batch = static_cast<int>(pl.batch);
  return t;
}

}  // namespace ct4d::recon::cuda

// --- the device-resident projector pair -------------------------------------------------

#include "ct4d/recon_device.hpp"

namespace ct4d::recon {

struct DeviceProjector::Impl {
  int device = 0;
  cuda::Grid g{};
  int nu = 0, nv = 0;
  std::int64_t P = 0;
  float frac = 1;  ///< the rays' step: this fraction of a voxel along the axis each crosses fastest
  cuda::Tuning tuning;               ///< the launch shapes, fixed when the handle is made
  cuda::DeviceBuffer<float> rays;    ///< 12 floats per view
  cuda::DeviceBuffer<unsigned> sums;  ///< the tiled back projection's 32-bit sums (reproducible only)
  cuda::DeviceBuffer<unsigned> peak;  ///< their views' largest |value|
  float bound = 0;                    ///< their bound, max P^T 1 (cuda::fixed_bound)
};

DeviceProjector::DeviceProjector(const ScanGeometry& scan, const Volume& grid, double step_fraction, int device, bool reproducible)
    : impl_(std::make_unique<Impl>()) {
  if (!(step_fraction > 0) || !(step_fraction <= 4))
    throw InvalidArgument("DeviceProjector: the ray step must lie in (0, 4] voxels, got " + std::to_string(step_fraction));
  cuda::check(cudaSetDevice(device), "set device");
  Impl& m = *impl_;
  m.device = device;
  m.g = cuda::grid_of(grid);
  m.nu = static_cast<int>(scan.detector.nu);
  m.nv = static_cast<int>(scan.detector.nv);
  m.P = static_cast<std::int64_t>(scan.views.size());
  m.frac = static_cast<float>(step_fraction);
  m.tuning = cuda::tuning();
  cuda::Stream st;
  m.rays = cuda::upload_rays(detail::ray_views(scan, grid), st.get());
  // The fixed-point sums and their bound are taken now, so that a card too small says so
  // with the caller's other buffers (DeviceOutOfMemory), not at the first back().
  if (reproducible && m.tuning.back_fixed && m.tuning.back_mode == cuda::kBackTiled) {
    const dim3 bl(m.tuning.back_block_x, m.tuning.back_block_y);
    m.bound = cuda::fixed_bound(m.rays.get(), m.P, m.g, m.nu, m.nv, m.frac, m.tuning.back_chunk, bl, st.get());
    m.sums = cuda::DeviceBuffer<unsigned>(voxels(), "device back projection sums");
    m.peak = cuda::DeviceBuffer<unsigned>(1, "device back projection peak");
  }
}

DeviceProjector::~DeviceProjector() = default;

std::size_t DeviceProjector::voxels() const {
  return static_cast<std::size_t>(impl_->g.nx) * impl_->g.ny * impl_->g.nz;
}
std::size_t DeviceProjector::pixels() const { return static_cast<std::size_t>(impl_->nu) * impl_->nv * impl_->P; }
int DeviceProjector::device() const { return impl_->device; }

void DeviceProjector::forward(const float* x, float* y, void* stream) const { forward_residual(x, nullptr, nullptr, y, stream); }

void DeviceProjector::forward_residual(const float* x, const float* ym, const float* wm, float* y, void* stream) const {
  const Impl& m = *impl_;
  cuda::check(cudaSetDevice(m.device), "set device");
  const cudaStream_t st = static_cast<cudaStream_t>(stream);
  constexpr float inf = std::numeric_limits<float>::infinity();
  const cuda::Slab whole{-inf, inf, 0, m.g.nz};
  const dim3 bl(m.tuning.exact_block_x, m.tuning.exact_block_y);
  const size_t view = static_cast<size_t>(m.nu) * m.nv;
  for (std::int64_t c = 0; c < m.P; c += cuda::kMaxViews) {
    const int nc = static_cast<int>(std::min<std::int64_t>(cuda::kMaxViews, m.P - c));
    const float* rc = m.rays.get() + 12 * static_cast<size_t>(c);
    const size_t off = static_cast<size_t>(c) * view;
    float* out = y + off;
    const dim3 gr = cuda::launch_grid(bl, m.nu, m.nv, nc);
    if (m.tuning.forward_tiled)
      cuda::launch_forward_tiled(m.tuning.back_chunk, gr, bl, st, rc, x, out, m.g, m.nu, m.nv, m.frac,
                                 ym ? cuda::Residual{ym + off, wm + off} : cuda::Residual{});
    else if (m.tuning.exact_unroll == 4)
      cuda::forward_kernel<false, 4><<<gr, bl, 0, st>>>(rc, 0, x, out, m.g, whole, m.nu, m.nv, m.frac, true, true, m.tuning.exact_fast);
    else
      cuda::forward_kernel<false, 1><<<gr, bl, 0, st>>>(rc, 0, x, out, m.g, whole, m.nu, m.nv, m.frac, true, true, m.tuning.exact_fast);
    cuda::check_launch("device forward projection");
  }
  if (ym && !m.tuning.forward_tiled) {
    const unsigned blocks = static_cast<unsigned>(std::max<size_t>(1, std::min<size_t>((pixels() + 255) / 256, 1u << 20)));
    cuda::residual_pixels<<<blocks, 256, 0, st>>>(y, ym, wm, pixels());
    cuda::check_launch("device forward projection residual");
  }
}

void DeviceProjector::back(const float* y, float* x, void* stream) const {
  const Impl& m = *impl_;
  cuda::check(cudaSetDevice(m.device), "set device");
  const cudaStream_t st = static_cast<cudaStream_t>(stream);
  constexpr float inf = std::numeric_limits<float>::infinity();
  const cuda::Slab whole{-inf, inf, 0, m.g.nz};
  cuda::check(cudaMemsetAsync(x, 0, voxels() * sizeof(float), st), "device back projection memset");
  const dim3 bl(m.tuning.back_block_x, m.tuning.back_block_y);
  const size_t view = static_cast<size_t>(m.nu) * m.nv;
  // The merged-cell mode adds cell by cell (no vector atomics: the caller's buffer has no
  // slack past its last voxel).
  const int mode = m.tuning.back_mode == cuda::kBackVector ? cuda::kBackCorners : m.tuning.back_mode;
  // The tiled mode sums in 32-bit fixed point: the same views give the same volume, bit
  // for bit (the restore is then reproducible run to run).
  cuda::Sums32 s32{nullptr, nullptr, 0.f};
  const bool det = m.sums.get() != nullptr;  // taken by the constructor where back() sums so
  if (det) s32 = cuda::start_sums(m.sums.get(), m.peak.get(), voxels(), y, pixels(), m.bound, st);
  for (std::int64_t c = 0; c < m.P; c += cuda::kMaxViews) {
    const int nc = static_cast<int>(std::min<std::int64_t>(cuda::kMaxViews, m.P - c));
    if (mode == cuda::kBackTiled)
      cuda::launch_tiled(m.tuning.back_chunk, cuda::launch_grid(bl, m.nu, m.nv, nc), bl, st,
                         m.rays.get() + 12 * static_cast<size_t>(c), y + static_cast<size_t>(c) * view, x, m.g, m.nu, m.nv, m.frac, s32);
    else
      cuda::back_kernel<<<cuda::launch_grid(bl, m.nu, m.nv, nc), bl, 0, st>>>(m.rays.get() + 12 * static_cast<size_t>(c),
                                                                               y + static_cast<size_t>(c) * view, x, m.g, whole, m.nu,
                                                                               m.nv, m.frac, m.tuning.back_fast, mode);
    cuda::check_launch("device back projection");
  }
  if (det) cuda::finish_sums(s32, x, voxels(), st);
}

}  // namespace ct4d::recon
