#include <algorithm>
#include <atomic>
#include <cmath>
#include <vector>

#include "ct4d/core/errors.hpp"
#include "recon_internal.hpp"

namespace ct4d::recon::detail {

namespace {

/// One ray in voxel-index space: x(t) = o + t * d, t in mm from the source.
struct Ray {
  double o[3], d[3];
  double step = 0;               ///< mm between samples: `frac` of a voxel along the axis the ray crosses fastest
  std::int64_t m0 = 0, m1 = -1;  ///< sample indices: t_m = (m + 1/2) * step, m0 <= m <= m1
};

Ray make_ray(const RayView& rv, std::int64_t i, std::int64_t j, const std::int64_t n[3], const double sp[3],
             double frac) {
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
  const double dmax = std::max({std::abs(r.d[0]), std::abs(r.d[1]), std::abs(r.d[2])});
  const double step = frac / dmax;
  r.step = step;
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

/// For a sample whose eight corners are all inside: the linear index of its lowest
/// corner and the corners' weights (the same products as corners(), in its order: i
/// fastest, then j, then k). Returns false where a corner is outside (the caller takes
/// corners()).
inline bool interior_sample(const double x[3], const std::int64_t n[3], std::int64_t* o, float w[8]) {
  // Truncation is floor for x >= 0 (and cheaper: std::floor may be a library call).
  if (!(x[0] >= 0 && x[1] >= 0 && x[2] >= 0)) return false;
  const std::int64_t i = static_cast<std::int64_t>(x[0]), j = static_cast<std::int64_t>(x[1]), k = static_cast<std::int64_t>(x[2]);
  if (i + 1 >= n[0] || j + 1 >= n[1] || k + 1 >= n[2]) return false;
  const float a = static_cast<float>(x[0] - static_cast<double>(i)), b = static_cast<float>(x[1] - static_cast<double>(j)),
              c = static_cast<float>(x[2] - static_cast<double>(k));
  *o = i + n[0] * (j + n[1] * k);
  const float w00 = (1 - c) * (1 - b), w01 = (1 - c) * b, w10 = c * (1 - b), w11 = c * b;
  w[0] = w00 * (1 - a);
  w[1] = w00 * a;
  w[2] = w01 * (1 - a);
  w[3] = w01 * a;
  w[4] = w10 * (1 - a);
  w[5] = w10 * a;
  w[6] = w11 * (1 - a);
  w[7] = w11 * a;
  return true;
}

std::atomic<std::uint64_t> g_back_copy_budget{std::uint64_t(2) << 30};

inline void atomic_add(float* p, float v) {
  float old;
  __atomic_load(p, &old, __ATOMIC_RELAXED);
  float desired;
  do {
    desired = old + v;
  } while (!__atomic_compare_exchange(p, &old, &desired, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED));
}

}  // namespace

void forward_cpu(const Volume& x, ProjectionStack& y, double frac) {
  const auto rvs = ray_views(y.geometry, x);
  const std::int64_t n[3] = {x.size[0], x.size[1], x.size[2]};
  const double sp[3] = {x.spacing_mm[0], x.spacing_mm[1], x.spacing_mm[2]};
  const std::int64_t nu = y.nu(), nv = y.nv(), P = y.count();
  y.data.assign(static_cast<std::size_t>(nu * nv * P), 0.f);
  const float* vol = x.data.data();
  const std::int64_t sy = n[0], sz = n[0] * n[1];
  parallel_for(P * nv, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t t = b; t < e; ++t) {
      const std::int64_t p = t / nv, j = t % nv;
      float* out = y.data.data() + t * nu;
      for (std::int64_t i = 0; i < nu; ++i) {
        const Ray r = make_ray(rvs[p], i, j, n, sp, frac);
        double sum = 0;
        for (std::int64_t m = r.m0; m <= r.m1; ++m) {
          const double tt = (static_cast<double>(m) + 0.5) * r.step;
          const double pos[3] = {r.o[0] + tt * r.d[0], r.o[1] + tt * r.d[1], r.o[2] + tt * r.d[2]};
          std::int64_t o;
          float w[8];
          if (interior_sample(pos, n, &o, w)) {
            // Summed as a tree: eight dependent adds would set the pace.
            const float* q = vol + o;
            const float* r1 = q + sy;
            const float* r2 = q + sz;
            const float* r3 = r2 + sy;
            sum += ((w[0] * q[0] + w[1] * q[1]) + (w[2] * r1[0] + w[3] * r1[1])) +
                   ((w[4] * r2[0] + w[5] * r2[1]) + (w[6] * r3[0] + w[7] * r3[1]));
          } else {
            float s = 0;
            corners(pos, n, [&](std::int64_t idx, float wt) { s += wt * vol[idx]; });
            sum += s;
          }
        }
        out[i] = static_cast<float>(sum * r.step);
      }
    }
  });
}

std::uint64_t set_back_copy_budget(std::uint64_t bytes) { return g_back_copy_budget.exchange(bytes); }

void back_cpu(const ProjectionStack& y, Volume& x, double frac) {
  const auto rvs = ray_views(y.geometry, x);
  const std::int64_t n[3] = {x.size[0], x.size[1], x.size[2]};
  const double sp[3] = {x.spacing_mm[0], x.spacing_mm[1], x.spacing_mm[2]};
  const std::int64_t nu = y.nu(), nv = y.nv(), P = y.count();
  const std::size_t nvox = x.voxel_count();
  const std::int64_t sy = n[0], sz = n[0] * n[1];
  x.data.assign(nvox, 0.f);
  // Each thread scatters into a volume of its own (plain adds, and a sum that does not
  // depend on timing) when those copies fit the budget; else all share one with atomic adds.
  const std::int64_t rows = P * nv;
  const int threads = static_cast<int>(std::max<std::int64_t>(1, std::min<std::int64_t>(cpu_threads(), rows)));
  const bool private_copies =
      static_cast<double>(threads - 1) * static_cast<double>(nvox) * 4 <= static_cast<double>(g_back_copy_budget.load());
  std::vector<std::vector<float>> extra(private_copies ? static_cast<std::size_t>(threads - 1) : 0);
  auto scatter_rows = [&](std::int64_t b, std::int64_t e, float* vol, bool atomic) {
    for (std::int64_t t = b; t < e; ++t) {
      const std::int64_t p = t / nv, j = t % nv;
      const float* in = y.data.data() + t * nu;
      for (std::int64_t i = 0; i < nu; ++i) {
        if (in[i] == 0.f) continue;
        const Ray r = make_ray(rvs[p], i, j, n, sp, frac);
        const float val = static_cast<float>(in[i] * r.step);
        if (val == 0.f) continue;
        for (std::int64_t m = r.m0; m <= r.m1; ++m) {
          const double tt = (static_cast<double>(m) + 0.5) * r.step;
          const double pos[3] = {r.o[0] + tt * r.d[0], r.o[1] + tt * r.d[1], r.o[2] + tt * r.d[2]};
          if (atomic) {
            corners(pos, n, [&](std::int64_t idx, float w) { atomic_add(vol + idx, w * val); });
          } else {
            std::int64_t o;
            float w[8];
            if (interior_sample(pos, n, &o, w)) {
              float* q = vol + o;
              float* r1 = q + sy;
              float* r2 = q + sz;
              float* r3 = r2 + sy;
              q[0] += w[0] * val;
              q[1] += w[1] * val;
              r1[0] += w[2] * val;
              r1[1] += w[3] * val;
              r2[0] += w[4] * val;
              r2[1] += w[5] * val;
              r3[0] += w[6] * val;
              r3[1] += w[7] * val;
            } else {
              corners(pos, n, [&](std::int64_t idx, float wt) { vol[idx] += wt * val; });
            }
          }
        }
      }
    }
  };
  if (!private_copies) {
    parallel_for(rows, [&](std::int64_t b, std::int64_t e) { scatter_rows(b, e, x.data.data(), true); });
    return;
  }
  parallel_for(threads, [&](std::int64_t t0, std::int64_t t1) {
    for (std::int64_t t = t0; t < t1; ++t) {
      float* vol = x.data.data();
      if (t > 0) {
        extra[static_cast<std::size_t>(t - 1)].assign(nvox, 0.f);
        vol = extra[static_cast<std::size_t>(t - 1)].data();
      }
      scatter_rows(rows * t / threads, rows * (t + 1) / threads, vol, false);
    }
  });
  if (extra.empty()) return;
  parallel_for(static_cast<std::int64_t>(nvox), [&](std::int64_t b, std::int64_t e) {
    for (const auto& v : extra)
      for (std::int64_t q = b; q < e; ++q) x.data[static_cast<std::size_t>(q)] += v[static_cast<std::size_t>(q)];
  }, 1 << 16);
}

}  // namespace ct4d::recon::detail
