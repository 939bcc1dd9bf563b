// The restore driver: input checks, data weights and noise floor, intensity map, the
// coarse-to-fine levels over one engine per level, the final warp at full resolution.
#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <mutex>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"
#include "engine.hpp"
#include "solver.hpp"

namespace ct4d::restore {

namespace {

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

void require(bool ok, const char* key, double v, const char* what) {
  if (!ok) {
    std::ostringstream s;
    s << v;
    throw ConfigError(std::string("restore.") + key, s.str(), what);
  }
}

/// Trilinear read along one axis of n points at continuous index x: clamped to the
/// points, the lower point i0 (at most n - 2) and the weight f of the one above it.
struct AxisWeight {
  std::int64_t i0;
  double f;
};
AxisWeight axis_weight(std::int64_t n, double x) {
  x = std::clamp(x, 0.0, static_cast<double>(n - 1));
  const std::int64_t i0 = std::min<std::int64_t>(static_cast<std::int64_t>(std::floor(x)), std::max<std::int64_t>(n - 2, 0));
  return {i0, n < 2 ? 0.0 : x - static_cast<double>(i0)};
}

}  // namespace

Direction parse_direction(const std::string& s) {
  if (s == "fr") return Direction::FletcherReeves;
  if (s == "pr+") return Direction::PolakRibierePlus;
  throw ConfigError("restore.direction", s, "expected fr or pr+");
}
std::string to_string(Direction d) { return d == Direction::FletcherReeves ? "fr" : "pr+"; }

IntensityMap parse_intensity_map(const std::string& s) {
  if (s == "off") return IntensityMap::Off;
  if (s == "scale") return IntensityMap::Scale;
  if (s == "scale-offset") return IntensityMap::ScaleOffset;
  throw ConfigError("restore.intensity_map", s, "expected off, scale or scale-offset");
}
std::string to_string(IntensityMap m) {
  switch (m) {
    case IntensityMap::Off: return "off";
    case IntensityMap::Scale: return "scale";
    default: return "scale-offset";
  }
}

bool offset_panel(const ProjectionStack& views) {
  if (views.geometry.views.empty()) return false;
  const DetectorGrid& d = views.geometry.detector;
  for (const ViewGeometry& g : views.geometry.views) {
    const double centre = d.origin_u_mm + g.projection_offset_x_mm - g.source_offset_x_mm +
                          0.5 * static_cast<double>(d.nu - 1) * d.spacing_u_mm;
    if (!(std::abs(centre) > d.spacing_u_mm)) return false;
  }
  return true;
}

std::string to_string(Termination t) {
  switch (t) {
    case Termination::DataFloor: return "data floor";
    case Termination::GradientTolerance: return "gradient tolerance";
    case Termination::CostChange: return "cost change";
    case Termination::IterationLimit: return "iteration limit";
    default: return "line search failed";
  }
}

void RestoreOptions::validate() const {
  for (std::size_t l = 0; l < levels.size(); ++l) {
    const Level& v = levels[l];
    require(v.control_spacing_mm > 0 && std::isfinite(v.control_spacing_mm), "levels.control_spacing_mm", v.control_spacing_mm,
            "must be positive");
    require(v.image_downsample == 0 || v.image_downsample == 1 || v.image_downsample == 2 || v.image_downsample == 4,
            "levels.image_downsample", v.image_downsample, "must be 0 (auto), 1, 2 or 4");
    require(v.detector_binning >= 0 && v.detector_binning <= 8, "levels.detector_binning", v.detector_binning,
            "must be 0 (auto) or 1..8");
    if (l > 0) {
      const double r = levels[l - 1].control_spacing_mm / v.control_spacing_mm;
      require(std::abs(r - 1) < 1e-9 || std::abs(r - 2) < 1e-9, "levels.control_spacing_mm", v.control_spacing_mm,
              "each level's spacing must equal or halve the previous one's");
    }
  }
  require(mu >= 0 && std::isfinite(mu), "mu", mu, "must be >= 0");
  require(tv_eta > 0 && std::isfinite(tv_eta), "tv_eta", tv_eta, "must be > 0");
  require(lambda >= 0 && std::isfinite(lambda), "lambda", lambda, "must be >= 0");
  require(restart_every >= 0, "restart_every", restart_every, "must be >= 0");
  require(max_iterations >= 0, "max_iterations", max_iterations, "must be >= 0");
  require(gradient_tolerance >= 0, "gradient_tolerance", gradient_tolerance, "must be >= 0");
  require(cost_tolerance >= 0, "cost_tolerance", cost_tolerance, "must be >= 0");
  require(std::isfinite(data_floor_margin), "data_floor_margin", data_floor_margin, "must be finite");
  require(initial_step_mm > 0 && std::isfinite(initial_step_mm), "initial_step_mm", initial_step_mm, "must be positive");
  require(armijo_alpha > 0 && armijo_alpha < 0.5, "armijo_alpha", armijo_alpha, "must be in (0, 0.5)");
  require(armijo_beta > 0 && armijo_beta < 1, "armijo_beta", armijo_beta, "must be in (0, 1)");
  require(step_growth >= 1 && std::isfinite(step_growth), "step_growth", step_growth, "must be >= 1");
  require(max_trials >= 1, "max_trials", max_trials, "must be >= 1");
  require(step_fraction > 0 && step_fraction <= 4, "step_fraction", step_fraction, "must be in (0, 4]");
  require(device_index >= 0, "device_index", device_index, "must be >= 0");
  require(active_threshold >= 0 && active_threshold < 1, "active_threshold", active_threshold, "must be in [0, 1)");
  require(active_margin >= 0 && active_margin <= 8, "active_margin", active_margin, "must be 0..8");
  require(target_radius_mm >= 0 && std::isfinite(target_radius_mm), "target_radius_mm", target_radius_mm, "must be >= 0");
  require(refine_iterations >= 0, "refine_iterations", refine_iterations, "must be >= 0");
  require(refine_iterations_half_fan <= 100000, "refine_iterations_half_fan", refine_iterations_half_fan, "must be <= 100000");
  require(refine_mu >= 0 && std::isfinite(refine_mu), "refine_mu", refine_mu, "must be >= 0");
  require(std::isfinite(refine_mu_half_fan), "refine_mu_half_fan", refine_mu_half_fan, "must be finite");
  require(refine_prior_tv >= 0 && refine_prior_tv <= 1, "refine_prior_tv", refine_prior_tv, "must be in [0, 1]");
  require(refine_anchor >= 0 && std::isfinite(refine_anchor), "refine_anchor", refine_anchor, "must be >= 0");
  require(refine_min_arc_deg >= 0 && refine_min_arc_deg <= 360, "refine_min_arc_deg", refine_min_arc_deg, "must be in [0, 360]");
  for (int a = 0; a < 3; ++a) require(std::isfinite(target_mm[a]), "target_mm", target_mm[a], "must be finite");
}

Volume downsample(const Volume& v, int f) {
  if (f == 1) return v;
  Volume o;
  for (int a = 0; a < 3; ++a) {
    o.size[a] = std::max<std::int64_t>(1, v.size[a] / f);
    o.spacing_mm[a] = v.spacing_mm[a] * f;
  }
  o.direction = v.direction;
  const double c = 0.5 * (f - 1);
  o.origin_mm = v.world(c, c, c);
  o.data.resize(o.voxel_count());
  const double inv = 1.0 / (f * f * f);
  parallel_for(o.size[2], [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t k = b; k < e; ++k)
      for (std::int64_t j = 0; j < o.size[1]; ++j)
        for (std::int64_t i = 0; i < o.size[0]; ++i) {
          double s = 0;
          for (int dk = 0; dk < f; ++dk)
            for (int dj = 0; dj < f; ++dj)
              for (int di = 0; di < f; ++di) {
                const std::int64_t ii = std::min(v.size[0] - 1, i * f + di), jj = std::min(v.size[1] - 1, j * f + dj),
                                   kk = std::min(v.size[2] - 1, k * f + dk);
                s += v.at(ii, jj, kk);
              }
          o.at(i, j, k) = static_cast<float>(s * inv);
        }
  });
  return o;
}

ProjectionStack bin_views(const ProjectionStack& p, int b) {
  if (b == 1) return p;
  ProjectionStack o;
  o.geometry = p.geometry;
  o.time_s = p.time_s;
  DetectorGrid& d = o.geometry.detector;
  const DetectorGrid& s = p.geometry.detector;
  d.nu = std::max<std::int64_t>(1, s.nu / b);
  d.nv = std::max<std::int64_t>(1, s.nv / b);
  d.spacing_u_mm = s.spacing_u_mm * b;
  d.spacing_v_mm = s.spacing_v_mm * b;
  d.origin_u_mm = s.origin_u_mm + 0.5 * (b - 1) * s.spacing_u_mm;
  d.origin_v_mm = s.origin_v_mm + 0.5 * (b - 1) * s.spacing_v_mm;
  o.data.resize(static_cast<std::size_t>(d.nu * d.nv * p.count()));
  parallel_for(p.count() * d.nv, [&](std::int64_t lo, std::int64_t hi) {
    for (std::int64_t t = lo; t < hi; ++t) {
      const std::int64_t v = t / d.nv, j = t % d.nv;
      const float* in = p.view(v);
      for (std::int64_t i = 0; i < d.nu; ++i) {
        double sum = 0;
        int n = 0;
        for (int dj = 0; dj < b; ++dj)
          for (int di = 0; di < b; ++di) {
            const std::int64_t ii = std::min(s.nu - 1, i * b + di), jj = std::min(s.nv - 1, j * b + dj);
            const float x = in[ii + s.nu * jj];
            if (std::isfinite(x)) sum += x, ++n;
          }
        o.data[static_cast<std::size_t>(i + d.nu * t)] = n ? static_cast<float>(sum / n) : std::numeric_limits<float>::quiet_NaN();
      }
    }
  });
  return o;
}

std::vector<float> invert_field(const Volume& grid, const std::vector<float>& D, int iterations) {
  const std::int64_t nx = grid.size[0], ny = grid.size[1], nz = grid.size[2];
  if (D.size() != static_cast<std::size_t>(3 * nx * ny * nz))
    throw InvalidArgument("invert_field: " + std::to_string(D.size()) + " values for " + std::to_string(nx * ny * nz) + " voxels");
  // D along the index axes in voxel units, so the iteration runs in index space.
  const Mat3& M = grid.direction;
  const std::size_t n = static_cast<std::size_t>(nx * ny * nz);
  const std::vector<float> di = field_in_voxels(grid, D);
  std::vector<float> U(3 * n);
  parallel_for(nz, [&](std::int64_t k0, std::int64_t k1) {
    for (std::int64_t k = k0; k < k1; ++k)
      for (std::int64_t j = 0; j < ny; ++j)
        for (std::int64_t i = 0; i < nx; ++i) {
          const std::size_t q = static_cast<std::size_t>(i + nx * (j + ny * k));
          double u[3] = {-di[3 * q], -di[3 * q + 1], -di[3 * q + 2]};  // y0 = x - D(x)
          for (int it = 1; it < iterations; ++it) {
            const Vec3 d = field_at(grid, di, {i + u[0], j + u[1], k + u[2]});
            u[0] = -d[0], u[1] = -d[1], u[2] = -d[2];
          }
          // Back to patient mm: U = M (u * spacing).
          for (int r = 0; r < 3; ++r)
            U[3 * q + r] = static_cast<float>(M[3 * r] * u[0] * grid.spacing_mm[0] + M[3 * r + 1] * u[1] * grid.spacing_mm[1] +
                                              M[3 * r + 2] * u[2] * grid.spacing_mm[2]);
        }
  });
  return U;
}

std::vector<float> evaluate_field(const Volume& grid, const std::array<int, 3>& n, double h_mm, const std::vector<float>& coef) {
  const detail::ControlGrid g = detail::make_control_grid(grid, h_mm, {0, 0, 0}, n);
  if (coef.size() != g.coefficients()) throw InvalidArgument("evaluate_field: coefficient count does not match the control grid");
  std::vector<float> planar[3];
  for (auto& p : planar) p.resize(grid.voxel_count());
  float* out[3] = {planar[0].data(), planar[1].data(), planar[2].data()};
  detail::bspline_eval_cpu(g, coef.data(), out);
  std::vector<float> f(3 * grid.voxel_count());
  for (std::size_t q = 0; q < grid.voxel_count(); ++q)
    for (int c = 0; c < 3; ++c) f[3 * q + c] = planar[c][q];
  return f;
}

Volume field_grid(const Volume& grid, double spacing_mm) {
  Volume g = grid.grid();
  for (int a = 0; a < 3; ++a) {
    const std::int64_t n = grid.size[a];
    const double extent = static_cast<double>(n - 1) * grid.spacing_mm[a];
    if (n < 2 || !(spacing_mm > grid.spacing_mm[a] * (1 + 1e-9))) continue;  // this axis keeps its points
    const std::int64_t m = static_cast<std::int64_t>(std::ceil(extent / spacing_mm - 1e-9)) + 1;
    g.size[a] = std::max<std::int64_t>(2, m);
    g.spacing_mm[a] = extent / static_cast<double>(g.size[a] - 1);
  }
  return g;
}

Vec3 field_at(const Volume& field, const std::vector<float>& D, const Vec3& c) {
  std::int64_t i0[3];
  double f[3];
  for (int a = 0; a < 3; ++a) {
    const AxisWeight w = axis_weight(field.size[a], c[a]);
    i0[a] = w.i0;
    f[a] = w.f;
  }
  Vec3 v{0, 0, 0};
  for (int k = 0; k < 2; ++k)
    for (int j = 0; j < 2; ++j)
      for (int i = 0; i < 2; ++i) {
        const double w = (i ? f[0] : 1 - f[0]) * (j ? f[1] : 1 - f[1]) * (k ? f[2] : 1 - f[2]);
        if (w == 0) continue;
        const std::size_t q = field.index(std::min(i0[0] + i, field.size[0] - 1), std::min(i0[1] + j, field.size[1] - 1),
                                          std::min(i0[2] + k, field.size[2] - 1));
        for (int a = 0; a < 3; ++a) v[a] += w * D[3 * q + a];
      }
  return v;
}

StoredField stored_field(const Volume& grid, const RestoreResult& r, double spacing_mm, double tolerance_mm) {
  StoredField out;
  out.spacing_asked_mm = spacing_mm;
  const std::size_t nv = grid.voxel_count();
  const bool planar = r.displacement.empty();
  if ((planar ? r.field_index_axes.size() : r.displacement.size()) != 3 * nv)
    throw InvalidArgument("stored_field: the displacement does not match the grid");
  const Mat3& M = grid.direction;
  // D at voxel q in patient axes, from whichever form the result holds.
  auto full_at = [&](std::size_t q) {
    if (!planar) return Vec3{r.displacement[3 * q], r.displacement[3 * q + 1], r.displacement[3 * q + 2]};
    const double d0 = r.field_index_axes[q], d1 = r.field_index_axes[nv + q], d2 = r.field_index_axes[2 * nv + q];
    Vec3 v;
    for (int row = 0; row < 3; ++row) v[row] = M[3 * row] * d0 + M[3 * row + 1] * d1 + M[3 * row + 2] * d2;
    return v;
  };
  const detail::ControlGrid cg = detail::make_control_grid(grid, r.control_spacing_mm, {0, 0, 0}, r.control_points);
  const bool model = r.control_spacing_mm > 0 && r.coefficients.size() == cg.coefficients();
  double s = spacing_mm;
  const double finest = std::min({grid.spacing_mm[0], grid.spacing_mm[1], grid.spacing_mm[2]});
  while (model && s > finest * (1 + 1e-9)) {
    Volume g = field_grid(grid, s);
    if (g.size == grid.size) break;
    // The model at each point: its continuous index on the volume's grid (same origin and
    // direction), D along the index axes there, turned to patient axes.
    std::vector<float> xyz(3 * g.voxel_count());
    Vec3 ratio;
    for (int a = 0; a < 3; ++a) ratio[a] = g.spacing_mm[a] / grid.spacing_mm[a];
    parallel_for(g.size[2], [&](std::int64_t lo, std::int64_t hi) {
      for (std::int64_t k = lo; k < hi; ++k)
        for (std::int64_t j = 0; j < g.size[1]; ++j)
          for (std::int64_t i = 0; i < g.size[0]; ++i) {
            const Vec3 c{static_cast<double>(i) * ratio[0], static_cast<double>(j) * ratio[1], static_cast<double>(k) * ratio[2]};
            const Vec3 d = detail::bspline_eval_at(cg, r.coefficients.data(), c);
            const std::size_t q = g.index(i, j, k);
            for (int row = 0; row < 3; ++row) xyz[3 * q + row] = static_cast<float>(M[3 * row] * d[0] + M[3 * row + 1] * d[1] + M[3 * row + 2] * d[2]);
          }
    });
    // The read-back against the full-resolution field at every voxel: field_at()'s
    // trilinear read, one axis at a time (each voxel row of the volume from one row of
    // points blended along y and z, then along x).
    std::array<std::vector<AxisWeight>, 3> ax;
    for (int a = 0; a < 3; ++a)
      for (std::int64_t i = 0; i < grid.size[a]; ++i)
        ax[static_cast<std::size_t>(a)].push_back(axis_weight(g.size[a], static_cast<double>(i) / ratio[a]));
    const std::int64_t gx = g.size[0];
    std::mutex mu;
    double worst = 0;
    parallel_for(grid.size[2], [&](std::int64_t lo, std::int64_t hi) {
      double w = 0;
      std::vector<double> row(static_cast<std::size_t>(3 * gx));
      for (std::int64_t k = lo; k < hi; ++k)
        for (std::int64_t j = 0; j < grid.size[1]; ++j) {
          std::fill(row.begin(), row.end(), 0.0);
          const std::int64_t y0 = ax[1][static_cast<std::size_t>(j)].i0, z0 = ax[2][static_cast<std::size_t>(k)].i0;
          const double fy = ax[1][static_cast<std::size_t>(j)].f, fz = ax[2][static_cast<std::size_t>(k)].f;
          for (int kz = 0; kz < 2; ++kz)
            for (int jy = 0; jy < 2; ++jy) {
              const double wyz = (jy ? fy : 1 - fy) * (kz ? fz : 1 - fz);
              if (wyz == 0) continue;
              const float* src = &xyz[3 * g.index(0, std::min(y0 + jy, g.size[1] - 1), std::min(z0 + kz, g.size[2] - 1))];
              for (std::int64_t q = 0; q < 3 * gx; ++q) row[static_cast<std::size_t>(q)] += wyz * src[q];
            }
          for (std::int64_t i = 0; i < grid.size[0]; ++i) {
            const std::int64_t x0 = ax[0][static_cast<std::size_t>(i)].i0, x1 = std::min(x0 + 1, gx - 1);
            const double fx = ax[0][static_cast<std::size_t>(i)].f;
            const Vec3 d = full_at(grid.index(i, j, k));
            double e2 = 0;
            for (int a = 0; a < 3; ++a) {
              const double v = (1 - fx) * row[static_cast<std::size_t>(3 * x0 + a)] + fx * row[static_cast<std::size_t>(3 * x1 + a)];
              e2 += (v - d[a]) * (v - d[a]);
            }
            w = std::max(w, e2);
          }
        }
      const std::lock_guard<std::mutex> lk(mu);
      worst = std::max(worst, w);
    });
    if (out.coarsest_tried_mm == 0) {
      out.coarsest_tried_mm = std::max({g.spacing_mm[0], g.spacing_mm[1], g.spacing_mm[2]});
      out.coarsest_tried_error_mm = std::sqrt(worst);
    }
    if (std::sqrt(worst) <= tolerance_mm) {
      out.grid = std::move(g);
      out.xyz = std::move(xyz);
      out.max_error_mm = std::sqrt(worst);
      return out;
    }
    s /= 2;
  }
  out.grid = grid.grid();
  if (!planar) {
    out.xyz = r.displacement;
  } else {
    out.xyz.resize(3 * nv);
    parallel_for(static_cast<std::int64_t>(nv), [&](std::int64_t lo, std::int64_t hi) {
      for (std::int64_t q = lo; q < hi; ++q) {
        const Vec3 v = full_at(static_cast<std::size_t>(q));
        for (int a = 0; a < 3; ++a) out.xyz[3 * q + a] = static_cast<float>(v[a]);
      }
    }, 1 << 16);
  }
  out.full_grid = true;
  return out;
}

namespace detail {

std::vector<float> data_weights(const ProjectionStack& views, const Volume& grid, std::int64_t* used) {
  // The index axis that runs along the rotation axis (patient z for every orientation).
  int axial = 2;
  double best = -1;
  for (int a = 0; a < 3; ++a) {
    const double c = std::abs(grid.direction[6 + a]);  // z row of column a
    if (c > best) best = c, axial = a;
  }
  const auto vv = views.geometry.vectors();
  const std::int64_t nu = views.nu(), nv = views.nv(), P = views.count();
  std::vector<float> w(static_cast<std::size_t>(nu * nv * P), 0.f);
  std::vector<std::int64_t> count(static_cast<std::size_t>(P), 0);
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p) {
      const ViewVectors& v = vv[static_cast<std::size_t>(p)];
      const Vec3 s = grid.continuous_index(v.source_mm);
      std::int64_t c = 0;
      for (std::int64_t j = 0; j < nv; ++j)
        for (std::int64_t i = 0; i < nu; ++i) {
          Vec3 q_mm;
          for (int a = 0; a < 3; ++a) q_mm[a] = v.det_origin_mm[a] + i * v.det_u_mm[a] + j * v.det_v_mm[a];
          const Vec3 q = grid.continuous_index(q_mm);
          double t0 = 0, t1 = 1;
          int f0 = -1, f1 = -1;
          bool hit = true;
          for (int a = 0; a < 3 && hit; ++a) {
            const double d = q[a] - s[a], lo = -0.5, hi = static_cast<double>(grid.size[a]) - 0.5;
            if (std::abs(d) < 1e-12) {
              if (s[a] < lo || s[a] > hi) hit = false;
              continue;
            }
            double ta = (lo - s[a]) / d, tb = (hi - s[a]) / d;
            if (ta > tb) std::swap(ta, tb);
            if (ta > t0) t0 = ta, f0 = a;
            if (tb < t1) t1 = tb, f1 = a;
          }
          const std::size_t idx = static_cast<std::size_t>(i + nu * (j + nv * p));
          const float y = views.data[idx];
          if (hit && t1 > t0 && f0 != axial && f1 != axial && std::isfinite(y)) {
            w[idx] = 1.f;
            ++c;
          }
        }
      count[static_cast<std::size_t>(p)] = c;
    }
  });
  if (used) {
    *used = 0;
    for (auto c : count) *used += c;
  }
  return w;
}

double noise_sigma(const ProjectionStack& views, const std::vector<float>& w) {
  const std::int64_t nu = views.nu(), rows = views.nv() * views.count();
  std::vector<float> e2;
  const std::int64_t stride = std::max<std::int64_t>(1, rows * nu / 2000000);
  for (std::int64_t r = 0; r < rows; r += 1) {
    const float* y = views.data.data() + r * nu;
    const float* wr = w.data() + r * nu;
    for (std::int64_t i = 2 + (r % stride); i + 2 < nu; i += stride) {
      if (wr[i - 2] == 0.f || wr[i - 1] == 0.f || wr[i] == 0.f || wr[i + 1] == 0.f || wr[i + 2] == 0.f) continue;
      const float e = y[i - 2] - 4 * y[i - 1] + 6 * y[i] - 4 * y[i + 1] + y[i + 2];
      e2.push_back(e * e);
    }
  }
  if (e2.empty()) return 0;
  std::nth_element(e2.begin(), e2.begin() + e2.size() / 2, e2.end());
  // The fourth difference cancels a smooth signal up to its cubic term; for Gaussian
  // noise e ~ N(0, 70 sigma^2), and the median of chi-square(1) is 0.454936.
  return std::sqrt(e2[e2.size() / 2] / (70.0 * 0.454936));
}

}  // namespace detail

namespace {

struct LevelData {
  detail::LevelProblem problem;
  double floor = -1;  ///< data floor (raw) or -1
  std::int64_t used = 0;
  double sigma = 0;
};

/// The data weights W of `views` on `grid` (detail::data_weights) with the pixels left
/// out zeroed in `views`, so that no NaN reaches an engine; `used`: the rays kept.
std::vector<float> weigh_views(ProjectionStack& views, const Volume& grid, std::int64_t* used) {
  std::vector<float> w = detail::data_weights(views, grid, used);
  for (std::size_t i = 0; i < w.size(); ++i)
    if (w[i] == 0.f) views.data[i] = 0.f;
  return w;
}

/// The data floor (raw) of `used` rays of noise sigma: (1 + margin) sigma^2 used, or -1
/// where the options never stop on it.
double data_floor(const RestoreOptions& o, double sigma, std::int64_t used) {
  return o.data_floor_margin >= 0 ? (1 + o.data_floor_margin) * sigma * sigma * static_cast<double>(used) : -1.0;
}

/// Adds an engine's seconds per part to the summary's.
void add_part_times(RestoreSummary& s, const detail::PartTimes& pt) {
  s.seconds_warp += pt.warp, s.seconds_forward += pt.forward, s.seconds_adjoint += pt.adjoint, s.seconds_bspline += pt.bspline,
      s.seconds_tv += pt.tv;
}

LevelData build_level(const Volume& prior, const ProjectionStack& views, const Volume& full, const Level& lv, double h_mm,
                      const RestoreOptions& o) {
  LevelData d;
  d.problem.prior = downsample(prior, lv.image_downsample);
  d.problem.views = bin_views(views, lv.detector_binning);
  d.problem.weights = weigh_views(d.problem.views, d.problem.prior, &d.used);
  const int f = lv.image_downsample;
  const double o_vox = -(f - 1) / (2.0 * f);
  std::array<int, 3> n{};
  for (int a = 0; a < 3; ++a) n[a] = detail::control_count(full.size[a], full.spacing_mm[a], h_mm);
  d.problem.control = detail::make_control_grid(d.problem.prior, h_mm, {o_vox, o_vox, o_vox}, n);
  d.problem.step_fraction = o.step_fraction;
  d.problem.tv_eta = o.tv_eta;
  d.problem.mass_preserving = o.mass_preserving;
  d.problem.reproducible = o.reproducible;
  d.sigma = detail::noise_sigma(d.problem.views, d.problem.weights);
  d.floor = data_floor(o, d.sigma, d.used);
  return d;
}

/// Resolves a level's automatic image downsampling and detector binning (see Level).
Level resolve_level(Level l, const Volume& prior, const ProjectionStack& views) {
  const double smax = std::max({prior.spacing_mm[0], prior.spacing_mm[1], prior.spacing_mm[2]});
  if (l.image_downsample == 0) {
    l.image_downsample = 1;
    for (int f : {2, 4})
      if (smax * f <= l.control_spacing_mm / 7.5 + 1e-9 && prior.size[0] >= 8 * f && prior.size[1] >= 8 * f && prior.size[2] >= 8 * f)
        l.image_downsample = f;
  }
  if (l.detector_binning == 0) {
    // Pixel size at the isocentre (magnification of the first view).
    const ViewGeometry& g = views.geometry.views.front();
    const double mag = g.sdd_mm / g.sid_mm;
    const double pix = std::max(views.geometry.detector.spacing_u_mm, views.geometry.detector.spacing_v_mm) / mag;
    const double vox = smax * l.image_downsample;
    l.detector_binning = 1;
    for (int b = 2; b <= 8; ++b)
      if (pix * b <= vox + 1e-9 && views.nu() >= 16 * b && views.nv() >= 16 * b) l.detector_binning = b;
  }
  return l;
}

/// The active control points of a level from the gradient g (component-major) at its
/// start; see RestoreOptions::active_threshold. Returns the 0/1 mask per coefficient
/// (empty when every point stays active) and the active coefficient count.
std::vector<float> active_mask(const std::vector<float>& g, const std::array<int, 3>& n, double threshold, int margin,
                               int* active) {
  const std::size_t np = static_cast<std::size_t>(n[0]) * n[1] * n[2];
  std::vector<float> m2(np);
  for (std::size_t q = 0; q < np; ++q)
    m2[q] = g[q] * g[q] + g[np + q] * g[np + q] + g[2 * np + q] * g[2 * np + q];
  std::vector<float> sorted = m2;
  const std::size_t k = std::min(np - 1, static_cast<std::size_t>(0.99 * static_cast<double>(np)));
  std::nth_element(sorted.begin(), sorted.begin() + static_cast<std::ptrdiff_t>(k), sorted.end());
  const double ref = std::sqrt(static_cast<double>(sorted[k]));
  *active = static_cast<int>(3 * np);
  if (!(ref > 0) || !std::isfinite(ref)) return {};
  const float t2 = static_cast<float>(threshold * threshold * ref * ref);
  std::vector<char> seed(np, 0), on(np, 0);
  for (std::size_t q = 0; q < np; ++q) seed[q] = m2[q] >= t2;
  for (int z = 0; z < n[2]; ++z)
    for (int y = 0; y < n[1]; ++y)
      for (int x = 0; x < n[0]; ++x) {
        if (!seed[static_cast<std::size_t>(x + n[0] * (y + n[1] * z))]) continue;
        for (int c = std::max(0, z - margin); c <= std::min(n[2] - 1, z + margin); ++c)
          for (int b = std::max(0, y - margin); b <= std::min(n[1] - 1, y + margin); ++b)
            for (int a = std::max(0, x - margin); a <= std::min(n[0] - 1, x + margin); ++a)
              on[static_cast<std::size_t>(a + n[0] * (b + n[1] * c))] = 1;
      }
  std::size_t count = 0;
  for (char c : on) count += c;
  // A mask that frees almost everything saves nothing: leave the level whole.
  if (count >= np * 9 / 10) return {};
  std::vector<float> mask(3 * np, 0.f);
  for (std::size_t q = 0; q < np; ++q)
    if (on[q]) mask[q] = mask[np + q] = mask[2 * np + q] = 1.f;
  *active = static_cast<int>(3 * count);
  return mask;
}

/// Where the phase holds the prior's point `target` (patient mm) under the field phi of
/// the level grid `grid`: the phase point y with y + D(y) = target, by the fixed point
/// y <- target - D(y) (along the index axes, mm), returned in patient mm.
Vec3 phase_point(const Volume& grid, const detail::ControlGrid& g, const std::vector<float>& phi, const Vec3& target) {
  const Vec3 t = grid.continuous_index(target);
  Vec3 y = t;
  for (int it = 0; it < 20; ++it) {
    const Vec3 d = detail::bspline_eval_at(g, phi.data(), y);
    for (int a = 0; a < 3; ++a) y[a] = t[a] - d[a] / grid.spacing_mm[a];
  }
  return grid.world(y[0], y[1], y[2]);
}

/// The control points of `g` whose support (two spacings either side) reaches the ball
/// of radius r_mm about `centre` (patient mm, on the level grid `grid`): the 0/1 mask per
/// coefficient and the count of active coefficients.
std::vector<float> window_mask(const Volume& grid, const detail::ControlGrid& g, const Vec3& centre, double r_mm, int* active) {
  const Vec3 c = grid.continuous_index(centre);
  const std::size_t np = g.points();
  std::vector<float> mask(3 * np, 0.f);
  std::size_t count = 0;
  for (int k = 0; k < g.n[2]; ++k)
    for (int j = 0; j < g.n[1]; ++j)
      for (int i = 0; i < g.n[0]; ++i) {
        const int q3[3] = {i, j, k};
        double d2 = 0;
        for (int a = 0; a < 3; ++a) {
          const double p = g.origin[a] + (q3[a] - 1) * g.h[a];
          const double gap = std::max(0.0, std::abs(c[a] - p) - 2 * g.h[a]) * grid.spacing_mm[a];
          d2 += gap * gap;
        }
        if (d2 >= r_mm * r_mm) continue;
        const std::size_t q = static_cast<std::size_t>(i) + static_cast<std::size_t>(g.n[0]) * (j + static_cast<std::size_t>(g.n[1]) * k);
        mask[q] = mask[np + q] = mask[2 * np + q] = 1.f;
        ++count;
      }
  *active = static_cast<int>(3 * count);
  return mask;
}

/// Sets the non-finite values of v to 0 (in parallel); returns how many there were.
std::int64_t zero_nonfinite(FloatBuffer& v) {
  std::atomic<std::int64_t> bad{0};
  float* d = v.data();
  parallel_for(static_cast<std::int64_t>(v.size()), [&](std::int64_t lo, std::int64_t hi) {
    std::int64_t n = 0;
    for (std::int64_t q = lo; q < hi; ++q)
      if (!std::isfinite(d[q])) d[q] = 0.f, ++n;
    bad += n;
  }, 1 << 16);
  return bad;
}

std::unique_ptr<detail::Engine> make_engine(Device dev, const detail::LevelProblem& p, const RestoreOptions& o) {
  return dev == Device::Cuda ? detail::make_cuda_engine(p, o.device_index) : detail::make_cpu_engine(p);
}

/// The arc (degrees) that views at these gantry angles cover: 360 less the largest gap
/// between neighbours around the circle (0 for one view).
double covered_arc_deg(const ScanGeometry& g) {
  std::vector<double> a;
  for (const auto& v : g.views) {
    double d = std::fmod(v.gantry_angle_rad * 180.0 / kPi, 360.0);
    a.push_back(d < 0 ? d + 360.0 : d);
  }
  if (a.size() < 2) return 0;
  std::sort(a.begin(), a.end());
  double gap = a.front() + 360.0 - a.back();
  for (std::size_t i = 1; i < a.size(); ++i) gap = std::max(gap, a[i] - a[i - 1]);
  return 360.0 - gap;
}

/// The image step's iteration limit and TV weight for these views into the summary:
/// refine_iterations and refine_mu, or on an offset panel refine_iterations_half_fan and
/// refine_mu_half_fan where those are not negative (refine_iterations 0 is off on both).
void pick_refine_settings(const RestoreOptions& opt, const ProjectionStack& views, RestoreSummary& s) {
  const bool half_fan = offset_panel(views);
  s.refine_iteration_limit = opt.refine_iterations <= 0 ? 0
                             : half_fan && opt.refine_iterations_half_fan >= 0 ? opt.refine_iterations_half_fan
                                                                               : opt.refine_iterations;
  s.refine_mu = half_fan && opt.refine_mu_half_fan >= 0 ? opt.refine_mu_half_fan : opt.refine_mu;
}

/// The image refinement (RestoreOptions::refine_iterations) of the warped prior `f` on
/// the full-resolution views, in place; its figures into the summary (its kernels'
/// seconds into the parts); returns those kernels' seconds.
double refine_image(Volume& f, const ProjectionStack& views_in, const RestoreOptions& opt, RestoreSummary& s, double t_run) {
  const double t0 = now();
  s.refine_arc_deg = covered_arc_deg(views_in.geometry);
  if (s.refine_arc_deg < opt.refine_min_arc_deg) {
    s.refine_skipped_arc = true;
    s.notes += "no image refinement: the views cover " + std::to_string(static_cast<int>(std::lround(s.refine_arc_deg))) +
               " degrees, less than restore.refine_min_arc_deg; ";
    return 0;
  }
  detail::ImageProblem p;
  p.views = views_in;
  std::int64_t used = 0;
  p.weights = weigh_views(p.views, f, &used);
  // restore.refine_holdout: every 8th view (from the fifth) is held out of the solve; the
  // refined image must predict those views better than the warped prior did, or it is
  // not kept.
  const std::int64_t nviews = views_in.count(), pix = views_in.nu() * views_in.nv();
  const bool check = opt.refine_holdout && nviews >= 5;
  if (check) {
    p.check_weights.assign(p.weights.size(), 0.f);
    std::int64_t held = 0;
    for (std::int64_t v = 4; v < nviews; v += 8)
      for (std::int64_t q = v * pix; q < (v + 1) * pix; ++q) {
        p.check_weights[static_cast<std::size_t>(q)] = p.weights[static_cast<std::size_t>(q)];
        held += p.weights[static_cast<std::size_t>(q)] != 0.f;
        p.weights[static_cast<std::size_t>(q)] = 0.f;
      }
    used -= held;
  }
  const double sigma = detail::noise_sigma(p.views, p.weights);
  const double floor = data_floor(opt, sigma, used);
  s.refine_data_floor = floor;
  p.step_fraction = opt.step_fraction;
  p.tv_eta = opt.tv_eta;
  p.reproducible = opt.reproducible;
  p.prior_tv = opt.refine_prior_tv;
  p.start = std::move(f);
  auto e = s.device == Device::Cuda ? detail::make_cuda_image_engine(p, opt.device_index) : detail::make_cpu_image_engine(p);
  f = std::move(p.start);  // the engine holds its own copy; slot kX starts at it
  s.timeline.emplace_back("image refinement: problem and engine", now() - t_run);
  if (check) s.refine_check_start = e->check_data(detail::kX);
  const detail::Terms z = e->cost(detail::kX, s.refine_mu > 0, false);
  ++s.cost_evaluations;
  s.refine_initial_data = s.refine_final_data = z.data;
  const double norm2 = e->dot(detail::kX, detail::kX), peak = e->max_abs(detail::kX);
  detail::Weights w;
  w.data = 1.0 / std::max(z.data, 1e-30);
  // The TV term is scaled by the warped prior's own TV (the cost's at the start, where
  // part of the term is the change's TV, 0 there).
  const double tv_start = s.refine_mu > 0 && opt.refine_prior_tv > 0 ? detail::tv_sum(f.data.data(), detail::dims_of(f), static_cast<float>(opt.tv_eta)) : z.tv;
  w.tv = tv_start > 0 ? s.refine_mu / tv_start : 0.0;
  w.bending = norm2 > 0 ? opt.refine_anchor / norm2 : 0.0;
  // The solver's options for voxels: its first trial changes the largest voxel by a
  // twentieth of the image's peak (its step is in 1/mm, not mm).
  RestoreOptions o = opt;
  o.max_iterations = s.refine_iteration_limit;  // restore() found it (pick_refine_settings)
  o.initial_step_mm = peak > 0 ? 0.05 * peak : 1e-3;
  const detail::LevelOutcome oc =
      detail::solve_level(*e, o, w, floor, static_cast<int>(opt.levels.size()), s);
  s.refine_iterations = oc.iterations;
  s.refine_termination = oc.termination;
  s.timeline.emplace_back("image refinement: solved", now() - t_run);
  if (oc.iterations > 0) {
    // The engine's image is the last cost evaluation's: the accepted point kX, except
    // after a failed line search (its last trial).
    double final_data = oc.final_data;
    if (oc.termination == Termination::LineSearchFailed) {
      final_data = e->cost(detail::kX, false, false).data;
      ++s.cost_evaluations;
    }
    if (check) s.refine_check_end = e->check_data(detail::kX);  // the image is kX's again
    if (!(final_data <= z.data)) {
      s.notes += "the refined image fit the views worse: the warped prior is kept; ";
    } else if (check && !(s.refine_check_end < s.refine_check_start)) {
      s.notes += "the refined image predicted the held-out views no better than the warped prior (" +
                 std::to_string(s.refine_check_end) + " against " + std::to_string(s.refine_check_start) +
                 "): the warped prior is kept; ";
    } else {
      s.refine_final_data = final_data;
      s.refine_kept = true;
      Volume r = e->warped();
      f.data = std::move(r.data);
    }
  }
  add_part_times(s, e->times());
  s.seconds_refine = now() - t0;
  return e->times().total();
}

}  // namespace

RestoreResult restore(const Volume& prior_in, const ProjectionStack& views_in, const RestoreOptions& opt_in) {
  const double t_start = now();
  RestoreOptions opt = opt_in;
  RestoreResult res;
  RestoreSummary& s = res.summary;
  auto mark = [&](const std::string& what) { s.timeline.emplace_back(what, now() - t_start); };
  if (opt.levels.empty()) opt.levels = {Level{30, 1, 1}};
  opt.validate();
  prior_in.validate("restore prior");
  views_in.validate("restore views");
  if (views_in.count() < 1) throw InvalidArgument("restore: the phase has no views");
  for (int a = 0; a < 3; ++a)
    if (prior_in.size[a] < 2) throw InvalidArgument("restore: the prior needs at least 2 voxels along every axis");
  s.device = resolve_device(opt.device);

  // Non-finite prior voxels would spread through the warp: count them, set them to 0.
  Volume prior = prior_in.grid();  // the voxels copied on every thread
  prior.data.resize(prior_in.data.size());
  parallel_for(static_cast<std::int64_t>(prior_in.data.size()), [&](std::int64_t lo, std::int64_t hi) {
    std::copy(prior_in.data.begin() + lo, prior_in.data.begin() + hi, prior.data.begin() + lo);
  }, 1 << 20);
  const std::int64_t bad = zero_nonfinite(prior.data);
  if (bad) s.notes += std::to_string(bad) + " non-finite prior voxels set to 0; ";
  mark("prior checked");

  // The finest level's problem: the intensity map, the data at phi = 0 and its floor,
  // and the final check; its engine serves the last level.
  for (auto& lv : opt.levels) lv = resolve_level(lv, prior, views_in);
  s.levels = opt.levels;
  const std::size_t last = opt.levels.size() - 1;
  const Level& fine = opt.levels[last];
  const double h_fine = fine.control_spacing_mm;
  LevelData finest = build_level(prior, views_in, prior, fine, h_fine, opt);
  mark("finest level's problem");
  s.rays_used = finest.used;
  s.rays_excluded = static_cast<std::int64_t>(finest.problem.weights.size()) - finest.used;
  s.noise_sigma = finest.sigma;
  s.data_floor = finest.floor;
  if (finest.used == 0) throw InvalidArgument("restore: no ray of the phase's views runs inside the volume through its side faces");
  auto engine_fine = make_engine(s.device, finest.problem, opt);
  mark("finest level's engine");
  if (opt.intensity != IntensityMap::Off) {
    const auto ab = engine_fine->fit_intensity(opt.intensity == IntensityMap::ScaleOffset);
    s.intensity_scale = ab[0];
    s.intensity_offset = ab[1];
    engine_fine->map_intensity(ab[0], ab[1]);
    const float a = static_cast<float>(ab[0]), b = static_cast<float>(ab[1]);
    float* pd = prior.data.data();
    parallel_for(static_cast<std::int64_t>(prior.data.size()), [&](std::int64_t lo, std::int64_t hi) {
      for (std::int64_t q = lo; q < hi; ++q) pd[q] = a * pd[q] + b;
    }, 1 << 16);
  }
  engine_fine->zero(detail::kX);
  const detail::Terms t0 = engine_fine->cost(detail::kX, false, false);
  ++s.cost_evaluations;
  s.initial_data = t0.data;
  // The host parts exclude the kernels they run (counted in the kernels' parts), so that
  // the parts and the rest add up to the total.
  const double setup_wall = now() - t_start;
  s.seconds_setup = setup_wall - engine_fine->times().total();
  mark("intensity map and the initial cost");

  std::vector<float> coef;
  std::array<int, 3> n_prev{};
  bool done = finest.floor >= 0 && t0.data <= finest.floor;
  if (done) {
    s.termination = Termination::DataFloor;
    s.notes += "the prior already meets the data floor; ";
  }
  auto add_times = [&](const detail::Engine& e) { add_part_times(s, e.times()); };
  for (std::size_t l = 0; l <= last && !done; ++l) {
    const Level& lv = opt.levels[l];
    LevelData ld;
    std::unique_ptr<detail::Engine> own;
    detail::Engine* e = engine_fine.get();
    double floor = finest.floor;
    if (l != last) {
      const double t_level = now();
      ld = build_level(prior, views_in, prior, lv, lv.control_spacing_mm, opt);
      own = make_engine(s.device, ld.problem, opt);
      s.seconds_levels += now() - t_level;
      mark("level " + std::to_string(l) + ": problem and engine");
      e = own.get();
      floor = ld.floor;
    }
    const std::array<int, 3> n = l == last ? finest.problem.control.n : ld.problem.control.n;
    if (coef.empty()) coef.assign(3 * static_cast<std::size_t>(n[0]) * n[1] * n[2], 0.f);
    else if (n != n_prev) coef = detail::refine(n_prev, coef, n);
    n_prev = n;
    // Normalisation at phi = 0 on this level's data.
    e->zero(detail::kTrial);
    const detail::Terms z = e->cost(detail::kTrial, opt.mu > 0, false);
    ++s.cost_evaluations;
    detail::Weights w;
    w.data = 1.0 / std::max(z.data, 1e-30);
    w.tv = z.tv > 0 ? opt.mu / z.tv : 0.0;
    w.bending = opt.lambda;
    e->upload(detail::kX, coef);
    int active = static_cast<int>(coef.size());
    // The target window on this level: centred where the field so far puts the target.
    const detail::LevelProblem& lp = l == last ? finest.problem : ld.problem;
    const bool windowed = opt.target_radius_mm > 0 && (l > 0 || last == 0);
    const Vec3 centre = windowed ? phase_point(lp.prior, lp.control, coef, opt.target_mm) : opt.target_mm;
    s.level_target_mm.push_back(centre);
    std::vector<float> window;
    if (windowed) window = window_mask(lp.prior, lp.control, centre, opt.target_radius_mm, &active);
    detail::ActiveSelection select;
    if (opt.active_threshold > 0 || windowed)
      select = [&](detail::Engine& eng) {
        // The window and the points the gradient pulls, both where both apply.
        std::vector<float> mask = window;
        if (opt.active_threshold > 0) {
          int unused = 0;
          const std::vector<float> m = active_mask(eng.download(detail::kGrad), n, opt.active_threshold, opt.active_margin, &unused);
          if (mask.empty()) mask = m;
          else if (!m.empty())
            for (std::size_t q = 0; q < mask.size(); ++q) mask[q] *= m[q];
        }
        if (mask.empty()) return false;
        active = static_cast<int>(std::count_if(mask.begin(), mask.end(), [](float v) { return v != 0.f; }));
        eng.upload(detail::kMask, mask);
        return true;
      };
    const detail::LevelOutcome oc = detail::solve_level(*e, opt, w, floor, static_cast<int>(l), s, select);
    coef = e->download(detail::kX);
    s.level_terminations.push_back(oc.termination);
    s.level_iterations.push_back(oc.iterations);
    s.level_coefficients.push_back(static_cast<int>(coef.size()));
    s.level_active.push_back(active);
    s.termination = oc.termination;
    if (own) add_times(*own);
    mark("level " + std::to_string(l) + ": solved");
  }

  // The check on the finest level's data: never worse than the prior itself.
  const double t_result = now(), result_kernels0 = engine_fine->times().total();
  if (coef.empty()) coef.assign(finest.problem.control.coefficients(), 0.f);
  engine_fine->upload(detail::kX, coef);
  detail::Terms fin = engine_fine->cost(detail::kX, false, false);
  ++s.cost_evaluations;
  if (!(fin.data <= s.initial_data)) {
    s.notes += "the deformed prior fit the views worse (" + std::to_string(fin.data) + " against " + std::to_string(s.initial_data) +
               "): the prior is returned undeformed; ";
    std::fill(coef.begin(), coef.end(), 0.f);
    engine_fine->upload(detail::kX, coef);
    fin = engine_fine->cost(detail::kX, false, false);
    ++s.cost_evaluations;
  }
  s.final_data = fin.data;
  // The result at full resolution: the field of the finest level on the prior's own grid.
  detail::Engine* out = engine_fine.get();
  std::unique_ptr<detail::Engine> engine_full;
  if (fine.image_downsample != 1 || fine.detector_binning != 1) {
    detail::LevelProblem fp;
    fp.prior = std::move(prior);  // not needed past here
    fp.views = bin_views(views_in, 8);  // a warp only: no projection, the smallest stack that is valid
    fp.weights.assign(fp.views.data.size(), 0.f);
    for (auto& v : fp.views.data) v = 0.f;
    fp.control = detail::make_control_grid(fp.prior, h_fine, {0, 0, 0}, finest.problem.control.n);
    fp.step_fraction = opt.step_fraction;
    fp.tv_eta = opt.tv_eta;
    fp.mass_preserving = opt.mass_preserving;
    fp.reproducible = opt.reproducible;
    engine_full = make_engine(s.device, fp, opt);
    mark("full-resolution engine");
    engine_full->upload(detail::kX, coef);
    engine_full->warp(detail::kX);
    out = engine_full.get();
  }
  res.volume = out->warped();
  mark("warped prior downloaded");
  const std::int64_t nonfinite = zero_nonfinite(res.volume.data);
  if (nonfinite) s.notes += std::to_string(nonfinite) + " non-finite restored voxels set to 0; ";
  double refine_kernels = 0;
  pick_refine_settings(opt, views_in, s);
  if (s.refine_iteration_limit > 0) {
    refine_kernels = refine_image(res.volume, views_in, opt, s, t_start);
    mark("image refined");
  }
  // The field along the index axes -> patient LPS (or kept as it is, patient_field off).
  FloatBuffer fi = out->field();  // component-major
  mark("field downloaded");
  const std::size_t nv = fi.size() / 3;
  if (opt.patient_field) res.displacement.resize(fi.size());
  const Mat3& M = prior_in.direction;
  std::mutex max_mutex;
  double maxd = 0;
  parallel_for(static_cast<std::int64_t>(nv), [&](std::int64_t lo, std::int64_t hi) {
    double m = 0;
    for (std::int64_t q = lo; q < hi; ++q) {
      const double d0 = fi[q], d1 = fi[nv + q], d2i = fi[2 * nv + q];
      if (!opt.patient_field) {  // |M d| = |d|: the direction is orthonormal
        m = std::max(m, d0 * d0 + d1 * d1 + d2i * d2i);
        continue;
      }
      double d2 = 0;
      for (int r = 0; r < 3; ++r) {
        const double v = M[3 * r] * d0 + M[3 * r + 1] * d1 + M[3 * r + 2] * d2i;
        res.displacement[3 * q + r] = static_cast<float>(v);
        d2 += v * v;
      }
      m = std::max(m, d2);
    }
    std::lock_guard<std::mutex> lk(max_mutex);
    maxd = std::max(maxd, m);
  }, 1 << 16);
  s.max_displacement_mm = std::sqrt(maxd);
  if (!opt.patient_field) res.field_index_axes = std::move(fi);
  res.coefficients = coef;
  res.control_points = finest.problem.control.n;
  res.control_spacing_mm = h_fine;
  add_times(*engine_fine);
  if (engine_full) add_times(*engine_full);
  mark("field in patient axes");
  s.seconds_total = now() - t_start;
  const double result_kernels = engine_fine->times().total() - result_kernels0 + (engine_full ? engine_full->times().total() : 0.0);
  s.seconds_result = s.seconds_total - (t_result - t_start) - result_kernels - refine_kernels;
  s.seconds_solver = s.seconds_total - setup_wall;
  return res;
}

}  // namespace ct4d::restore
