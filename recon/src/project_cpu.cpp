#include <algorithm>
#include <cmath>

#include "ct4d/core/errors.hpp"
#include "recon_internal.hpp"

namespace ct4d::recon::detail {

namespace {

/// One ray in voxel-index space: x(t) = o + t * d, t in mm from the source.
struct Ray {
  double o[3], d[3];
  std::int64_t m0 = 0, m1 = -1;  ///< sample indices: t_m = (m + 1/2) * step, m0 <= m <= m1
};

Ray make_ray(const RayView& rv, std::int64_t i, std::int64_t j, const std::int64_t n[3], const double sp[3],
             double step) {
  Ray r;
  double v[3], len2 = 0;
  for (int a = 0; a < 3; ++a) {
    v[a] = rv.det0[a] + static_cast<double>(i) * rv.du[a] + static_cast<double>(j) * rv.dv[a] - rv.src[a];
    len2 += sp[a] * sp[a] * v[a] * v[a];
  }
  const double len = std::sqrt(len2);
  double t0 = 0, t1 = len;
  for (int a = 0; a < 3; ++a) {
    r.o[a] = rv.src[a];
    r.d[a] = v[a] / len;
    const double lo = -1.0, hi = static_cast<double>(n[a]);
    if (std::abs(r.d[a]) < 1e-12) {
      if (r.o[a] <= lo || r.o[a] >= hi) return r;
      continue;
    }
    double ta = (lo - r.o[a]) / r.d[a], tb = (hi - r.o[a]) / r.d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  if (t1 <= t0) return r;
  r.m0 = static_cast<std::int64_t>(std::ceil(t0 / step - 0.5));
  r.m1 = static_cast<std::int64_t>(std::floor(t1 / step - 0.5));
  return r;
}

/// Visits the 8 trilinear corners of x inside the grid: f(linear index, weight).
template <typename F>
inline void corners(const double x[3], const std::int64_t n[3], F&& f) {
  const double fx = std::floor(x[0]), fy = std::floor(x[1]), fz = std::floor(x[2]);
  const std::int64_t i = static_cast<std::int64_t>(fx), j = static_cast<std::int64_t>(fy), k = static_cast<std::int64_t>(fz);
  const float a = static_cast<float>(x[0] - fx), b = static_cast<float>(x[1] - fy), c = static_cast<float>(x[2] - fz);
  for (int dk = 0; dk < 2; ++dk) {
    const std::int64_t kk = k + dk;
    if (kk < 0 || kk >= n[2]) continue;
    const float wk = dk ? c : 1 - c;
    for (int dj = 0; dj < 2; ++dj) {
      const std::int64_t jj = j + dj;
      if (jj < 0 || jj >= n[1]) continue;
      const float wj = wk * (dj ? b : 1 - b);
      for (int di = 0; di < 2; ++di) {
        const std::int64_t ii = i + di;
        if (ii < 0 || ii >= n[0]) continue;
        f(ii + n[0] * (jj + n[1] * kk), wj * (di ? a : 1 - a));
      }
    }
  }
}

inline void atomic_add(float* p, float v) {
  float old;
  __atomic_load(p, &old, __ATOMIC_RELAXED);
  float desired;
  do {
    desired = old + v;
  } while (!__atomic_compare_exchange(p, &old, &desired, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED));
}

}  // namespace

void forward_cpu(const Volume& x, ProjectionStack& y, double step) {
  const auto rvs = ray_views(y.geometry, x);
  const std::int64_t n[3] = {x.size[0], x.size[1], x.size[2]};
  const double sp[3] = {x.spacing_mm[0], x.spacing_mm[1], x.spacing_mm[2]};
  const std::int64_t nu = y.nu(), nv = y.nv(), P = y.count();
  y.data.assign(static_cast<std::size_t>(nu * nv * P), 0.f);
  parallel_for(P * nv, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t t = b; t < e; ++t) {
      const std::int64_t p = t / nv, j = t % nv;
      float* out = y.data.data() + t * nu;
      for (std::int64_t i = 0; i < nu; ++i) {
        const Ray r = make_ray(rvs[p], i, j, n, sp, step);
        double sum = 0;
        for (std::int64_t m = r.m0; m <= r.m1; ++m) {
          const double tt = (static_cast<double>(m) + 0.5) * step;
          const double pos[3] = {r.o[0] + tt * r.d[0], r.o[1] + tt * r.d[1], r.o[2] + tt * r.d[2]};
          float s = 0;
          corners(pos, n, [&](std::int64_t idx, float w) { s += w * x.data[idx]; });
          sum += s;
        }
        out[i] = static_cast<float>(sum * step);
      }
    }
  });
}

void back_cpu(const ProjectionStack& y, Volume& x, double step) {
  const auto rvs = ray_views(y.geometry, x);
  const std::int64_t n[3] = {x.size[0], x.size[1], x.size[2]};
  const double sp[3] = {x.spacing_mm[0], x.spacing_mm[1], x.spacing_mm[2]};
  const std::int64_t nu = y.nu(), nv = y.nv(), P = y.count();
  x.data.assign(x.voxel_count(), 0.f);
  float* vol = x.data.data();
  parallel_for(P * nv, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t t = b; t < e; ++t) {
      const std::int64_t p = t / nv, j = t % nv;
      const float* in = y.data.data() + t * nu;
      for (std::int64_t i = 0; i < nu; ++i) {
        const float val = static_cast<float>(in[i] * step);
        if (val == 0.f) continue;
        const Ray r = make_ray(rvs[p], i, j, n, sp, step);
        for (std::int64_t m = r.m0; m <= r.m1; ++m) {
          const double tt = (static_cast<double>(m) + 0.5) * step;
          const double pos[3] = {r.o[0] + tt * r.d[0], r.o[1] + tt * r.d[1], r.o[2] + tt * r.d[2]};
          corners(pos, n, [&](std::int64_t idx, float w) { atomic_add(vol + idx, w * val); });
        }
      }
    }
  });
}

}  // namespace ct4d::recon::detail
