#pragma once
/// @file project_split.hpp
/// How the CUDA projector splits its work when the volume does not fit the GPU: the
/// memory plan (slabs of planes along the third index axis, batches of views) and which
/// ray samples each slab owns. Plain C++ (the sample rule also compiles as device code)
/// so that the CPU tests check the bookkeeping on machines without a GPU.

#include <cstdint>
#include <string>

#if defined(__CUDACC__)
#define CT4D_HD __host__ __device__
#else
#define CT4D_HD
#include <cmath>
#endif

namespace ct4d::recon::detail {

/// Bytes kept free beside the projector's buffers (CUDA context, cudaArray padding).
constexpr std::uint64_t kProjectorReserveBytes = 64ull << 20;
/// Views per kernel launch (their ray geometry sits in constant memory).
constexpr int kProjectorViewsPerLaunch = 512;
/// Planes per slab worth keeping every view resident for: below that, views come in batches.
constexpr std::int64_t kProjectorSlabPlanes = 16;

/// The projector's use of GPU memory.
struct ProjectorPlan {
  std::uint64_t limit = 0;   ///< usable bytes the plan was made for
  std::int64_t planes = 0;   ///< planes of the volume each slab owns (the last may own fewer)
  std::int64_t batch = 0;    ///< views resident on the GPU at a time
  int slabs = 1, batches = 1;
  /// Planes held on the GPU per slab: one more than owned (the halo plane k1, read by
  /// the samples just below it) when split, the whole volume when not.
  std::int64_t buffer_planes() const { return slabs > 1 ? planes + 1 : planes; }
};

/// Plans forward or back projection of an nx x ny x nz volume and `views` views of
/// `pixels_per_view` floats within `limit` bytes (already the minimum of the caller's cap
/// and what the card has free). When the volume plus one view fits with the reserve, the
/// volume stays whole and views come in batches of up to kProjectorViewsPerLaunch (what
/// fits). Otherwise the volume is split: the largest batch (all views, halved until it
/// fits) that leaves kProjectorSlabPlanes planes plus the halo, then as many planes as
/// fit beside it. Throws DeviceOutOfMemory (naming `what`) when not even two planes and
/// one view fit.
ProjectorPlan plan_projector(std::uint64_t limit, std::int64_t nx, std::int64_t ny, std::int64_t nz,
                             std::int64_t pixels_per_view, std::int64_t views, const char* what);

/// Plain words for ReconSummary::notes; empty when nothing was split.
std::string describe(const ProjectorPlan& p);

/// The ray samples a slab owns: those whose third index position z satisfies
/// lo <= z < hi. Slab [k0, k1) of nz planes has lo = k0 and hi = k1, except that the
/// first slab reaches down to -infinity (samples in [-1, 0) read only plane 0, and float
/// rounding below -1 reads nothing) and the last up to +infinity. Every z then belongs
/// to exactly one slab, and that slab holds the two planes floor(z), floor(z) + 1 that
/// exist (plane k1 as its halo).
struct SlabBounds {
  float lo, hi;
  int k0;              ///< first plane held; the buffer's plane q is the volume's plane k0 + q
  int planes_held;     ///< planes in the buffer
};
SlabBounds slab_bounds(const ProjectorPlan& p, int slab, std::int64_t nz);

/// Of the samples z(m) = fmaf(m, dz, bz), m in [0, ns) (the projector's exact float
/// positions), the range [*ma, *mb) with lo <= z(m) < hi. z(m) is monotone in m (one
/// rounding of a linear function), so the range is contiguous and a bisection on the
/// very expression the kernels evaluate finds it exactly.
CT4D_HD inline int first_sample_where(float bz, float dz, int ns, float v, bool at_least) {
  // First m in [0, ns] with (at_least ? z(m) >= v : z(m) < v); the predicate is false
  // then true along m (at_least with dz >= 0, its negation with dz < 0).
  auto holds = [&](int m) {
    const float z = fmaf(static_cast<float>(m), dz, bz);
    return at_least ? z >= v : z < v;
  };
  // Most rays (and every ray of an unsplit volume) lie on one side of v: two samples.
  if (ns <= 0 || holds(0)) return 0;
  if (!holds(ns - 1)) return ns;
  int a = 1, b = ns - 1;  // the answer lies in [a, b]
  // The real crossing e narrows [a, b] to about three samples, each end confirmed by the
  // predicate itself, so the answer is the bisection's whatever e's rounding.
  const float e = (v - bz) / dz;
  if (e > 0.f && e < static_cast<float>(ns)) {  // false for NaN
    const int m = static_cast<int>(ceilf(e));
    const int hi = m + 1 < b ? m + 1 : b, lo = m - 1 > a ? m - 1 : a;
    if (hi >= a && holds(hi)) b = hi;
    if (lo <= b && !holds(lo - 1)) a = lo;
  }
  while (a < b) {
    const int m = a + (b - a) / 2;
    if (holds(m)) b = m;
    else a = m + 1;
  }
  return a;
}

CT4D_HD inline void owned_samples(float bz, float dz, int ns, float lo, float hi, int* ma, int* mb) {
  if (dz >= 0.f) {
    *ma = first_sample_where(bz, dz, ns, lo, true);
    *mb = first_sample_where(bz, dz, ns, hi, true);
  } else {
    *ma = first_sample_where(bz, dz, ns, hi, false);
    *mb = first_sample_where(bz, dz, ns, lo, false);
  }
  if (*mb < *ma) *mb = *ma;
}

}  // namespace ct4d::recon::detail
