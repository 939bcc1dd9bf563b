#include "ct4d/phantom/model.hpp"

#include <algorithm>
#include <atomic>
#include <functional>
#include <mutex>
#include <cmath>
#include <limits>
#include <random>

#include "ct4d/core/errors.hpp"

namespace ct4d::phantom {

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
double norm(const Vec3& a) { return std::sqrt(dot(a, a)); }

/// Local-frame matrix Minv = diag(1/semi) * R^T, so q = Minv (p - c).
std::array<double, 9> local_matrix(const Shape& s) {
  std::array<double, 9> m{};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) m[3 * r + c] = s.rotation[3 * c + r] / s.semi_axes_mm[r];
  return m;
}

Vec3 mat_apply(const std::array<double, 9>& m, const Vec3& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}

/// Intersects [lo, hi] with the roots interval of A t^2 + 2 B t + C <= 0 (A >= 0).
/// Returns false when empty. A == 0: the inequality is C <= 0 for every t.
bool quadric_interval(double A, double B, double C, double& lo, double& hi) {
  if (A <= 1e-300) {
    return C <= 0.0;
  }
  const double disc = B * B - A * C;
  if (disc <= 0.0) return false;
  const double sq = std::sqrt(disc);
  // Numerically stable roots.
  const double qv = (B >= 0) ? -(B + sq) : -(B - sq);
  double t0 = qv / A, t1 = (qv != 0.0) ? C / qv : -t0;
  if (t0 > t1) std::swap(t0, t1);
  lo = std::max(lo, t0);
  hi = std::min(hi, t1);
  return lo < hi;
}

/// |qa_k + t d_k| <= 1 intersected into [lo, hi].
bool slab_interval(double qa, double d, double& lo, double& hi) {
  if (std::abs(d) <= 1e-300) return std::abs(qa) <= 1.0;
  double t0 = (-1.0 - qa) / d, t1 = (1.0 - qa) / d;
  if (t0 > t1) std::swap(t0, t1);
  lo = std::max(lo, t0);
  hi = std::min(hi, t1);
  return lo < hi;
}

/// Parameter interval (fraction of the segment, within [0,1]) of qa + t d inside the unit solid.
double unit_chord_fraction(ShapeKind kind, const Vec3& qa, const Vec3& d) {
  double lo = 0.0, hi = 1.0;
  switch (kind) {
    case ShapeKind::Ellipsoid:
      if (!quadric_interval(dot(d, d), dot(qa, d), dot(qa, qa) - 1.0, lo, hi)) return 0.0;
      break;
    case ShapeKind::Cylinder:
      if (!quadric_interval(d[0] * d[0] + d[1] * d[1], qa[0] * d[0] + qa[1] * d[1],
                            qa[0] * qa[0] + qa[1] * qa[1] - 1.0, lo, hi))
        return 0.0;
      if (!slab_interval(qa[2], d[2], lo, hi)) return 0.0;
      break;
    case ShapeKind::Box:
      for (int k = 0; k < 3; ++k)
        if (!slab_interval(qa[k], d[k], lo, hi)) return 0.0;
      break;
  }
  return hi > lo ? hi - lo : 0.0;
}

bool unit_contains(ShapeKind kind, const Vec3& q) {
  switch (kind) {
    case ShapeKind::Ellipsoid: return dot(q, q) <= 1.0;
    case ShapeKind::Cylinder: return q[0] * q[0] + q[1] * q[1] <= 1.0 && std::abs(q[2]) <= 1.0;
    case ShapeKind::Box: return std::abs(q[0]) <= 1.0 && std::abs(q[1]) <= 1.0 && std::abs(q[2]) <= 1.0;
  }
  return false;
}

/// A shape prepared for many rays from one source point.
struct Prepared {
  ShapeKind kind;
  std::array<double, 9> minv;
  Vec3 centre;
  Vec3 qa;  ///< source in local coordinates
  double mu;
  double radius;
};

std::vector<Prepared> prepare(const AnalyticPhantom& p, const Vec3& a) {
  std::vector<Prepared> out;
  out.reserve(p.shapes().size());
  for (const Shape& s : p.shapes()) {
    if (s.mu_per_mm == 0.0) continue;
    Prepared q;
    q.kind = s.kind;
    q.minv = local_matrix(s);
    q.centre = s.centre_mm;
    q.qa = mat_apply(q.minv, sub(a, s.centre_mm));
    q.mu = s.mu_per_mm;
    q.radius = s.bounding_radius_mm();
    out.push_back(q);
  }
  return out;
}

double prepared_integral(const std::vector<Prepared>& ps, const Vec3& a, const Vec3& b) {
  const Vec3 ab = sub(b, a);
  const double len = norm(ab);
  if (len <= 0.0) return 0.0;
  double sum = 0.0;
  for (const Prepared& q : ps) {
    // Bounding-sphere reject: distance from the centre to the line.
    const Vec3 ac = sub(q.centre, a);
    const double t = dot(ac, ab) / (len * len);
    const double tc = std::clamp(t, 0.0, 1.0);
    const Vec3 closest{a[0] + tc * ab[0] - q.centre[0], a[1] + tc * ab[1] - q.centre[1], a[2] + tc * ab[2] - q.centre[2]};
    if (dot(closest, closest) > q.radius * q.radius) continue;
    const Vec3 qb = mat_apply(q.minv, sub(b, q.centre));
    const Vec3 d = sub(qb, q.qa);
    sum += q.mu * unit_chord_fraction(q.kind, q.qa, d) * len;
  }
  return sum;
}

void check_shape(const Shape& s) {
  for (int k = 0; k < 3; ++k)
    if (!(s.semi_axes_mm[k] > 0.0) || !std::isfinite(s.semi_axes_mm[k]))
      throw InvalidArgument("phantom shape '" + s.name + "': semi axis " + std::to_string(k) + " = " +
                            std::to_string(s.semi_axes_mm[k]) + " must be > 0");
}

/// Deterministic uniform [0,1) from a 64-bit engine (same on every platform).
double uniform01(std::mt19937_64& g) { return static_cast<double>(g() >> 11) * (1.0 / 9007199254740992.0); }

}  // namespace

// --------------------------------------------------------------------------------------
// Shape

Vec3 Shape::to_local(const Vec3& p) const { return mat_apply(local_matrix(*this), sub(p, centre_mm)); }

Vec3 Shape::to_patient(const Vec3& q) const {
  const Vec3 s{q[0] * semi_axes_mm[0], q[1] * semi_axes_mm[1], q[2] * semi_axes_mm[2]};
  const Mat3& r = rotation;
  return {centre_mm[0] + r[0] * s[0] + r[1] * s[1] + r[2] * s[2],
          centre_mm[1] + r[3] * s[0] + r[4] * s[1] + r[5] * s[2],
          centre_mm[2] + r[6] * s[0] + r[7] * s[1] + r[8] * s[2]};
}

double Shape::chord_mm(const Vec3& a, const Vec3& b) const {
  check_shape(*this);
  const auto m = local_matrix(*this);
  const Vec3 qa = mat_apply(m, sub(a, centre_mm));
  const Vec3 qb = mat_apply(m, sub(b, centre_mm));
  return unit_chord_fraction(kind, qa, sub(qb, qa)) * norm(sub(b, a));
}

bool Shape::contains(const Vec3& p) const { return unit_contains(kind, to_local(p)); }

void Shape::bounds(Vec3& lo, Vec3& hi) const {
  // Half extent along patient axis r: sum_c |R_rc| * semi_c (exact for a box, an upper
  // bound for the others; exact for the ellipsoid uses the 2-norm).
  for (int r = 0; r < 3; ++r) {
    double e = 0.0;
    if (kind == ShapeKind::Ellipsoid) {
      for (int c = 0; c < 3; ++c) e += std::pow(rotation[3 * r + c] * semi_axes_mm[c], 2);
      e = std::sqrt(e);
    } else {
      for (int c = 0; c < 3; ++c) e += std::abs(rotation[3 * r + c]) * semi_axes_mm[c];
    }
    lo[r] = centre_mm[r] - e;
    hi[r] = centre_mm[r] + e;
  }
}

double Shape::bounding_radius_mm() const {
  const double a = semi_axes_mm[0], b = semi_axes_mm[1], c = semi_axes_mm[2];
  switch (kind) {
    case ShapeKind::Ellipsoid: return std::max({a, b, c});
    case ShapeKind::Cylinder: return std::sqrt(std::max(a, b) * std::max(a, b) + c * c);
    case ShapeKind::Box: return std::sqrt(a * a + b * b + c * c);
  }
  return a + b + c;
}

// --------------------------------------------------------------------------------------
// AnalyticPhantom

double AnalyticPhantom::line_integral(const Vec3& a, const Vec3& b) const {
  for (const Shape& s : shapes_) check_shape(s);
  return prepared_integral(prepare(*this, a), a, b);
}

double AnalyticPhantom::mu_at(const Vec3& p) const {
  double mu = 0.0;
  for (const Shape& s : shapes_)
    if (s.mu_per_mm != 0.0 && s.contains(p)) mu += s.mu_per_mm;
  return mu;
}

namespace {

void project_views(const std::function<AnalyticPhantom(std::int64_t)>& phantom_of, ProjectionStack& stack,
                   const ProjectOptions& opt) {
  const ScanGeometry& g = stack.geometry;
  const DetectorGrid& det = g.detector;
  if (det.nu <= 0 || det.nv <= 0) throw InvalidArgument("phantom project: empty detector grid");
  if (opt.supersample < 1 || opt.supersample > 16)
    throw InvalidArgument("phantom project: supersample = " + std::to_string(opt.supersample) + ", expected 1..16");
  const std::size_t need = stack.pixels_per_view() * g.views.size();
  if (stack.data.size() != need) stack.data.assign(need, 0.f);
  if (!stack.time_s.empty() && stack.time_s.size() != g.views.size())
    throw InvalidArgument("phantom project: time_s has " + std::to_string(stack.time_s.size()) + " entries for " +
                          std::to_string(g.views.size()) + " views");
  const int ss = opt.supersample;
  const std::int64_t nviews = static_cast<std::int64_t>(g.views.size());
  std::atomic<std::int64_t> done{0};
  std::mutex progress_mutex;
  parallel_for(nviews, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p) {
      const AnalyticPhantom ph = phantom_of(p);
      for (const Shape& s : ph.shapes()) check_shape(s);
      const ViewVectors vv = view_vectors(g.views[static_cast<std::size_t>(p)], det, g.orientation);
      const auto prepared = prepare(ph, vv.source_mm);
      float* out = stack.view(p);
      for (std::int64_t j = 0; j < det.nv; ++j) {
        for (std::int64_t i = 0; i < det.nu; ++i) {
          double acc = 0.0;
          for (int sj = 0; sj < ss; ++sj) {
            const double fj = static_cast<double>(j) + (sj + 0.5) / ss - 0.5;
            for (int si = 0; si < ss; ++si) {
              const double fi = static_cast<double>(i) + (si + 0.5) / ss - 0.5;
              const Vec3 pt{vv.det_origin_mm[0] + fi * vv.det_u_mm[0] + fj * vv.det_v_mm[0],
                            vv.det_origin_mm[1] + fi * vv.det_u_mm[1] + fj * vv.det_v_mm[1],
                            vv.det_origin_mm[2] + fi * vv.det_u_mm[2] + fj * vv.det_v_mm[2]};
              acc += prepared_integral(prepared, vv.source_mm, pt);
            }
          }
          out[i + det.nu * j] = static_cast<float>(acc / (ss * ss));
        }
      }
      const std::int64_t n = ++done;
      if (opt.progress && (n % 16 == 0 || n == nviews)) {
        std::lock_guard<std::mutex> lk(progress_mutex);
        opt.progress(static_cast<double>(n) / static_cast<double>(nviews), "projecting phantom");
      }
    }
  });
}

}  // namespace

void project(const AnalyticPhantom& p, ProjectionStack& stack, const ProjectOptions& opt) {
  project_views([&](std::int64_t) { return p; }, stack, opt);
}

void project_4d(const Thorax& t, const std::vector<BreathingState>& states, ProjectionStack& stack,
                const ProjectOptions& opt) {
  if (states.size() != stack.geometry.views.size())
    throw InvalidArgument("phantom project_4d: " + std::to_string(states.size()) + " states for " +
                          std::to_string(stack.geometry.views.size()) + " views");
  project_views([&](std::int64_t v) { return t.at(states[static_cast<std::size_t>(v)]); }, stack, opt);
}

void voxelise(const AnalyticPhantom& p, Volume& vol, int ss, double mu_scale) {
  if (ss < 1 || ss > 16) throw InvalidArgument("phantom voxelise: supersample = " + std::to_string(ss) + ", expected 1..16");
  for (int k = 0; k < 3; ++k)
    if (vol.size[k] <= 0 || !(vol.spacing_mm[k] > 0))
      throw InvalidArgument("phantom voxelise: bad grid on axis " + std::to_string(k));
  for (const Shape& s : p.shapes()) check_shape(s);
  vol.data.assign(vol.voxel_count(), 0.f);
  // Index-space bounding boxes of every shape.
  struct Box {
    std::int64_t lo[3], hi[3];
  };
  std::vector<Box> boxes;
  for (const Shape& s : p.shapes()) {
    Vec3 lo, hi;
    s.bounds(lo, hi);
    Box b{};
    for (int k = 0; k < 3; ++k) {
      b.lo[k] = std::numeric_limits<std::int64_t>::max();
      b.hi[k] = std::numeric_limits<std::int64_t>::min();
    }
    for (int c = 0; c < 8; ++c) {
      const Vec3 corner{(c & 1) ? hi[0] : lo[0], (c & 2) ? hi[1] : lo[1], (c & 4) ? hi[2] : lo[2]};
      const Vec3 ci = vol.continuous_index(corner);
      for (int k = 0; k < 3; ++k) {
        b.lo[k] = std::min<std::int64_t>(b.lo[k], static_cast<std::int64_t>(std::floor(ci[k])) - 1);
        b.hi[k] = std::max<std::int64_t>(b.hi[k], static_cast<std::int64_t>(std::ceil(ci[k])) + 1);
      }
    }
    for (int k = 0; k < 3; ++k) {
      b.lo[k] = std::max<std::int64_t>(0, b.lo[k]);
      b.hi[k] = std::min<std::int64_t>(vol.size[k] - 1, b.hi[k]);
    }
    boxes.push_back(b);
  }
  const double w = 1.0 / (ss * ss * ss);
  parallel_for(vol.size[2], [&](std::int64_t k0, std::int64_t k1) {
    std::vector<double> acc;
    for (std::size_t si = 0; si < p.shapes().size(); ++si) {
      const Shape& s = p.shapes()[si];
      if (s.mu_per_mm == 0.0) continue;
      const Box& b = boxes[si];
      const auto m = local_matrix(s);
      for (std::int64_t k = std::max(k0, b.lo[2]); k <= std::min(k1 - 1, b.hi[2]); ++k)
        for (std::int64_t j = b.lo[1]; j <= b.hi[1]; ++j)
          for (std::int64_t i = b.lo[0]; i <= b.hi[0]; ++i) {
            int inside = 0;
            for (int c = 0; c < ss; ++c)
              for (int bb = 0; bb < ss; ++bb)
                for (int a = 0; a < ss; ++a) {
                  const Vec3 pt = vol.world(i + (a + 0.5) / ss - 0.5, j + (bb + 0.5) / ss - 0.5, k + (c + 0.5) / ss - 0.5);
                  if (unit_contains(s.kind, mat_apply(m, sub(pt, s.centre_mm)))) ++inside;
                }
            if (inside) vol.at(i, j, k) += static_cast<float>(mu_scale * s.mu_per_mm * inside * w);
          }
    }
  });
}

// --------------------------------------------------------------------------------------
// Breathing

BreathingModel::BreathingModel(const BreathingParams& p, double duration_s) : params_(p) {
  if (!(p.period_min_s > 0) || p.period_max_s < p.period_min_s)
    throw ConfigError("breathing.period", std::to_string(p.period_min_s) + ".." + std::to_string(p.period_max_s),
                      "expected 0 < min <= max (s)");
  if (p.n < 1 || p.n > 10) throw ConfigError("breathing.n", std::to_string(p.n), "expected 1..10");
  if (p.amplitude_variation < 0 || p.amplitude_variation >= 1)
    throw ConfigError("breathing.amplitude_variation", std::to_string(p.amplitude_variation), "expected [0, 1)");
  if (!(duration_s >= 0) || duration_s > 1e6) throw InvalidArgument("breathing duration " + std::to_string(duration_s));
  std::mt19937_64 rng(p.seed);
  auto draw_period = [&] { return p.period_min_s + uniform01(rng) * (p.period_max_s - p.period_min_s); };
  auto draw_amp = [&] { return 1.0 + p.amplitude_variation * (2.0 * uniform01(rng) - 1.0); };
  BreathingCycle c;
  c.period_s = draw_period();
  c.amplitude = draw_amp();
  c.t_start_s = -p.start_phase * c.period_s - c.period_s;  // one spare cycle before t = 0
  const double t_end = duration_s + 2.0 * p.period_max_s + p.pause_s;
  while (c.t_start_s < t_end) {
    cycles_.push_back(c);
    BreathingCycle n;
    n.t_start_s = c.t_start_s + c.duration_s();
    n.period_s = draw_period();
    n.amplitude = draw_amp();
    c = n;
  }
  cycles_.push_back(c);  // closing peak
  auto find = [&](double t) -> std::size_t {
    for (std::size_t k = 0; k + 1 < cycles_.size(); ++k)
      if (t >= cycles_[k].t_start_s && t < cycles_[k + 1].t_start_s) return k;
    return cycles_.size();
  };
  for (double t : p.pause_at_s) {
    const std::size_t k = find(t);
    if (k >= cycles_.size()) continue;
    cycles_[k].pause_s = p.pause_s;
    for (std::size_t m = k + 1; m < cycles_.size(); ++m) cycles_[m].t_start_s += p.pause_s;
  }
  for (double t : p.deep_breath_at_s) {
    const std::size_t k = find(t);
    if (k + 1 >= cycles_.size()) continue;
    cycles_[k].deep = true;
    cycles_[k + 1].amplitude *= p.deep_breath_factor;
  }
}

BreathingState BreathingModel::at(double t) const {
  BreathingState st;
  if (cycles_.size() < 2) return st;
  // Binary search for the cycle containing t.
  std::size_t lo = 0, hi = cycles_.size() - 1;
  if (t < cycles_.front().t_start_s || t >= cycles_.back().t_start_s)
    throw InvalidArgument("breathing model: time " + std::to_string(t) + " s outside the generated trace");
  while (hi - lo > 1) {
    const std::size_t mid = (lo + hi) / 2;
    if (cycles_[mid].t_start_s <= t) lo = mid; else hi = mid;
  }
  const BreathingCycle& c = cycles_[lo];
  const BreathingCycle& next = cycles_[lo + 1];
  const double tau = t - c.t_start_s;
  const double half = 0.5 * c.period_s;
  double u;  // position on the cos^{2n} curve, 0..1
  double amp;
  if (tau < half) {
    u = tau / c.period_s;
    amp = c.amplitude;
  } else if (tau < half + c.pause_s) {
    u = 0.5;
    amp = 0.0;
  } else {
    u = (tau - c.pause_s) / c.period_s;
    amp = next.amplitude;
  }
  const double cs = std::cos(kPi * u);
  st.s = amp * std::pow(cs * cs, params_.n) + params_.drift_per_s * t;
  st.h = (tau >= half && tau < half + c.pause_s) ? 0.0 : std::sin(2.0 * kPi * u);
  st.phase = std::clamp(tau / c.duration_s(), 0.0, std::nextafter(1.0, 0.0));
  st.cycle = static_cast<int>(lo) - 1;  // the spare cycle before t = 0 is -1
  st.irregular = c.deep || c.pause_s > 0 || (lo > 0 && cycles_[lo - 1].deep);
  return st;
}

// --------------------------------------------------------------------------------------
// Thorax

Thorax::Thorax(const ThoraxParams& p) : params_(p) {
  const double mw = p.mu_water_per_mm;
  const double ls = p.lateral_scale;
  if (!(mw > 0)) throw ConfigError("phantom.mu_water", std::to_string(mw), "expected > 0 (1/mm)");
  if (!(ls > 0)) throw ConfigError("phantom.lateral_scale", std::to_string(ls), "expected > 0");
  const MotionParams& mo = p.motion;
  const double mu_body = mu_from_hu(p.body_hu, mw);
  const double mu_lung = mu_from_hu(p.lung_hu, mw);
  auto add = [&](ShapeKind k, const char* name, Vec3 c, Vec3 semi, double mu, int prio) -> Moving& {
    Moving m;
    m.base.kind = k;
    m.base.name = name;
    m.base.centre_mm = c;
    m.base.semi_axes_mm = semi;
    m.base.mu_per_mm = mu;
    m.priority = prio;
    parts_.push_back(m);
    return parts_.back();
  };
  // Body: posterior surface (on the couch) fixed, anterior surface moves anterior (-y).
  const double bsy = p.body_semi_ap_mm;
  {
    Moving& b = add(ShapeKind::Cylinder, "body", {0, p.body_centre_y_mm, 0},
                    {p.body_semi_lr_mm * ls, bsy, p.body_half_length_mm}, mu_body, 1);
    b.dsemi_ds = {0, 0.5 * mo.chest_wall_ap_mm, 0};
    b.dcentre_ds = {0, -0.5 * mo.chest_wall_ap_mm, 0};
  }
  // Lungs: apex fixed, base follows the diaphragm inferior; anterior wall follows the chest.
  for (int side = -1; side <= 1; side += 2) {
    Moving& l = add(ShapeKind::Ellipsoid, side < 0 ? "lung_right" : "lung_left", {side * 70.0 * ls, -3.0, 30.0},
                    {34.0 * ls, 55.0, 95.0}, mu_lung - mu_body, 3);
    l.dsemi_ds = {0, 0.5 * mo.chest_wall_ap_mm, 0.5 * mo.diaphragm_si_mm};
    l.dcentre_ds = {0, -0.5 * mo.chest_wall_ap_mm, -0.5 * mo.diaphragm_si_mm};
    // The diaphragm dome under the lung (liver on the right), top touching the lung base.
    Moving& d = add(ShapeKind::Ellipsoid, side < 0 ? "dome_right" : "dome_left", {side * 70.0 * ls, -3.0, -65.0 - 60.0},
                    {50.0 * ls, 70.0, 60.0}, mu_from_hu(side < 0 ? p.liver_hu : 0.5 * (p.liver_hu + p.body_hu), mw) - mu_body, 3);
    d.dcentre_ds = {0, 0, -mo.diaphragm_si_mm};
  }
  {
    Moving& h = add(ShapeKind::Ellipsoid, "heart", {5.0 * ls, -30.0, -20.0}, {28.0 * ls, 35.0, 45.0},
                    mu_from_hu(p.heart_hu, mw) - mu_body, 3);
    h.dcentre_ds = {0, 0, -mo.heart_si_mm};
  }
  add(ShapeKind::Cylinder, "spine", {0, 60.0, 0}, {16.0, 16.0, p.body_half_length_mm}, mu_from_hu(p.bone_hu, mw) - mu_body, 5)
      .fixed = true;
  if (p.ribs) {
    // Rib rings: an outer bone cylinder minus an inner one, 6 mm thick, 8 mm wide, following the
    // body's own affine motion (so the body's displacement is theirs).
    const double zs[] = {-40.0, -10.0, 20.0, 50.0, 80.0};
    const double mu_bone = mu_from_hu(p.bone_hu, mw) - mu_body;
    for (int r = 0; r < 5; ++r) {
      const double outer_y = bsy - 4.0, inner_y = bsy - 10.0;
      const std::string no = std::to_string(r);
      for (int layer = 0; layer < 2; ++layer) {
        const double sy = layer == 0 ? outer_y : inner_y;
        const double sx = (layer == 0 ? p.body_semi_lr_mm - 4.0 : p.body_semi_lr_mm - 10.0) * ls;
        Moving& m = add(ShapeKind::Cylinder, layer == 0 ? "rib_outer" : "rib_inner", {0, p.body_centre_y_mm, zs[r]},
                        {sx, sy, 4.0}, layer == 0 ? mu_bone : -mu_bone, -1);
        m.base.name += no;
        // Body map: y' = cy(s) + (y - cy0) * sy(s)/sy0 with sy(s) = bsy + c/2 s, cy(s) = cy0 - c/2 s.
        m.dsemi_ds = {0, sy * 0.5 * mo.chest_wall_ap_mm / bsy, 0};
        m.dcentre_ds = {0, -0.5 * mo.chest_wall_ap_mm, 0};
      }
    }
  }
  if (p.orientation_markers) {
    const double mu_bone = mu_from_hu(p.bone_hu, mw) - mu_body;
    add(ShapeKind::Ellipsoid, "marker_las", {45.0 * ls, -65.0, 65.0}, {10, 10, 10}, mu_bone, 5).fixed = true;
    add(ShapeKind::Ellipsoid, "marker_rpi", {-30.0 * ls, 35.0, -50.0}, {8, 8, 8}, mu_bone, 5).fixed = true;
  }
  int t_no = 0;
  for (const TumourParams& t : p.tumours) {
    Moving& m = add(ShapeKind::Ellipsoid, "tumour", {t.centre_mm[0] * ls, t.centre_mm[1], t.centre_mm[2]},
                    t.semi_axes_mm, mu_from_hu(t.hu, mw) - mu_lung, 4);
    m.base.name += std::to_string(t_no++);
    const double side = t.centre_mm[0] < 0 ? -1.0 : 1.0;  // moves toward the body's side
    m.dcentre_ds = {side * mo.tumour_lr_mm, -mo.tumour_ap_mm, -mo.tumour_si_mm};
    m.dcentre_dh = {0, -mo.tumour_hysteresis_mm, 0};
  }
  for (const Moving& m : parts_) check_shape(m.base);
}

Shape Thorax::pose(const Moving& m, const BreathingState& st) const {
  Shape s = m.base;
  for (int k = 0; k < 3; ++k) {
    s.centre_mm[k] += st.s * m.dcentre_ds[k] + st.h * m.dcentre_dh[k];
    s.semi_axes_mm[k] += st.s * m.dsemi_ds[k];
  }
  return s;
}

AnalyticPhantom Thorax::at(const BreathingState& st) const {
  std::vector<Shape> v;
  v.reserve(parts_.size());
  for (const Moving& m : parts_) v.push_back(pose(m, st));
  return AnalyticPhantom(std::move(v));
}

Shape Thorax::shape_at(const std::string& name, const BreathingState& st) const {
  for (const Moving& m : parts_)
    if (m.base.name == name) return pose(m, st);
  throw InvalidArgument("thorax: no structure named '" + name + "'");
}

std::vector<std::string> Thorax::names() const {
  std::vector<std::string> n;
  for (const Moving& m : parts_) n.push_back(m.base.name);
  return n;
}

Vec3 Thorax::displacement(const Vec3& x, const BreathingState& to, const BreathingState& from) const {
  const Moving* best = nullptr;
  Shape best_to;
  for (const Moving& m : parts_) {
    if (m.priority <= 0 || (best && m.priority <= best->priority)) continue;
    Shape s = pose(m, to);
    if (s.contains(x)) {
      best = &m;
      best_to = s;
    }
  }
  if (!best || best->fixed) return {0, 0, 0};  // outside, or static bone
  const Vec3 q = best_to.to_local(x);
  const Vec3 y = pose(*best, from).to_patient(q);
  return sub(y, x);
}

}  // namespace ct4d::phantom
