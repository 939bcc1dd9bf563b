#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <complex>
#include <numeric>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "fft.hpp"
#include "recon_internal.hpp"

namespace ct4d::recon {

namespace {
std::string num(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}
}  // namespace

RampWindow parse_ramp_window(const std::string& s) {
  if (s == "ram-lak" || s == "ramlak") return RampWindow::RamLak;
  if (s == "shepp-logan") return RampWindow::SheppLogan;
  if (s == "cosine") return RampWindow::Cosine;
  if (s == "hann") return RampWindow::Hann;
  throw ConfigError("fdk.window", s, "expected ram-lak, shepp-logan, cosine or hann");
}

std::string to_string(BackprojectKernel k) {
  switch (k) {
    case BackprojectKernel::None: return "none";
    case BackprojectKernel::Cpu: return "cpu";
    case BackprojectKernel::Plain: return "plain";
    case BackprojectKernel::Pairs: return "pairs";
    case BackprojectKernel::Quads: return "quads";
  }
  return "?";
}

std::string to_string(RampWindow w) {
  switch (w) {
    case RampWindow::RamLak: return "ram-lak";
    case RampWindow::SheppLogan: return "shepp-logan";
    case RampWindow::Cosine: return "cosine";
    case RampWindow::Hann: return "hann";
  }
  return "?";
}

void FdkOptions::validate() const {
  if (!(cutoff > 0.0 && cutoff <= 1.0)) throw ConfigError("fdk.cutoff", num(cutoff), "must be in (0, 1] (fraction of Nyquist)");
  if (pad_factor < 1 || pad_factor > 4) throw ConfigError("fdk.pad_factor", num(pad_factor), "must be 1..4");
  if (views_per_batch < 0) throw ConfigError("fdk.views_per_batch", num(views_per_batch), "must be >= 0");
  if (device_index < 0) throw ConfigError("fdk.device_index", num(device_index), "must be >= 0");
}

void ProjectorOptions::validate() const {
  if (!(step_fraction > 0.0 && step_fraction <= 4.0))
    throw ConfigError("projector.step_fraction", num(step_fraction), "must be in (0, 4]");
  if (device_index < 0) throw ConfigError("projector.device_index", num(device_index), "must be >= 0");
}

namespace detail {

double now_s() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

void require_orthonormal(const Volume& v, const char* what) {
  const Mat3& d = v.direction;
  for (int a = 0; a < 3; ++a)
    for (int b = 0; b < 3; ++b) {
      const double dot = d[a] * d[b] + d[3 + a] * d[3 + b] + d[6 + a] * d[6 + b];
      if (std::abs(dot - (a == b ? 1.0 : 0.0)) > 1e-6)
        throw InvalidArgument(std::string(what) + ": volume direction matrix is not orthonormal");
    }
}

std::vector<std::array<double, 12>> index_matrices(const ScanGeometry& g, const Volume& grid) {
  const auto vv = g.vectors();
  std::vector<std::array<double, 12>> out(vv.size());
  Mat3 a;  // index -> world linear part: direction * diag(spacing)
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) a[3 * r + c] = grid.direction[3 * r + c] * grid.spacing_mm[c];
  for (std::size_t p = 0; p < vv.size(); ++p) {
    const auto m = vv[p].projection_matrix();
    auto& o = out[p];
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) o[4 * r + c] = m[4 * r] * a[c] + m[4 * r + 1] * a[3 + c] + m[4 * r + 2] * a[6 + c];
      o[4 * r + 3] = m[4 * r] * grid.origin_mm[0] + m[4 * r + 1] * grid.origin_mm[1] + m[4 * r + 2] * grid.origin_mm[2] +
                     m[4 * r + 3];
    }
  }
  return out;
}

std::vector<RayView> ray_views(const ScanGeometry& g, const Volume& grid) {
  require_orthonormal(grid, "projector");
  const auto vv = g.vectors();
  const Mat3& d = grid.direction;
  // index = diag(1/spacing) * D^T * (p - origin)
  auto to_index = [&](const Vec3& p, bool point) {
    Vec3 q = p;
    if (point)
      for (int i = 0; i < 3; ++i) q[i] -= grid.origin_mm[i];
    std::array<double, 3> r{};
    for (int c = 0; c < 3; ++c) r[c] = (d[c] * q[0] + d[3 + c] * q[1] + d[6 + c] * q[2]) / grid.spacing_mm[c];
    return r;
  };
  std::vector<RayView> out(vv.size());
  for (std::size_t p = 0; p < vv.size(); ++p) {
    out[p].src = to_index(vv[p].source_mm, true);
    out[p].det0 = to_index(vv[p].det_origin_mm, true);
    out[p].du = to_index(vv[p].det_u_mm, false);
    out[p].dv = to_index(vv[p].det_v_mm, false);
  }
  return out;
}

FdkPrep prepare_fdk(const ProjectionStack& p, const FdkOptions& opt) {
  opt.validate();
  p.validate("fdk projections");
  FdkPrep f;
  const auto& det = p.geometry.detector;
  f.nu = det.nu;
  f.nv = det.nv;
  f.views = p.count();
  if (f.views < 2) throw InvalidArgument("fdk: needs at least 2 views, got " + std::to_string(f.views));
  if (f.nu < 2 || f.nv < 1) throw InvalidArgument("fdk: detector " + std::to_string(f.nu) + " x " + std::to_string(f.nv) + " too small");
  if (!(det.spacing_u_mm > 0 && det.spacing_v_mm > 0)) throw InvalidArgument("fdk: detector spacing must be positive");
  f.su = static_cast<float>(det.spacing_u_mm);
  f.sv = static_cast<float>(det.spacing_v_mm);
  const double su = det.spacing_u_mm;

  // Per-view detector coordinates relative to the principal point.
  const auto& views = p.geometry.views;
  const std::int64_t P = f.views;
  f.cos_u0.resize(P);
  f.cos_v0.resize(P);
  f.cos_sdd.resize(P);
  double fan = 0;
  for (std::int64_t k = 0; k < P; ++k) {
    const auto& g = views[k];
    const double u0 = det.origin_u_mm + g.projection_offset_x_mm - g.source_offset_x_mm;
    const double v0 = det.origin_v_mm + g.projection_offset_y_mm - g.source_offset_y_mm;
    f.cos_u0[k] = static_cast<float>(u0);
    f.cos_v0[k] = static_cast<float>(v0);
    f.cos_sdd[k] = static_cast<float>(g.sdd_mm);
    const double ua = u0 - 0.5 * su, ub = u0 + (static_cast<double>(f.nu) - 0.5) * su;
    fan = std::max({fan, std::abs(std::atan(ua / g.sdd_mm)), std::abs(std::atan(ub / g.sdd_mm))});
  }
  f.summary.fan_half_angle_rad = fan;

  // Angles: sort on the circle, find the largest gap.
  std::vector<double> th(P);
  for (std::int64_t k = 0; k < P; ++k) {
    double a = std::fmod(views[k].gantry_angle_rad, 2 * kPi);
    if (a < 0) a += 2 * kPi;
    th[k] = a;
  }
  std::vector<std::int64_t> ord(P);
  std::iota(ord.begin(), ord.end(), 0);
  std::stable_sort(ord.begin(), ord.end(), [&](std::int64_t a, std::int64_t b) { return th[a] < th[b]; });
  std::vector<double> gap(P);  // gap after sorted position s
  for (std::int64_t s = 0; s < P; ++s)
    gap[s] = s + 1 < P ? th[ord[s + 1]] - th[ord[s]] : th[ord[0]] + 2 * kPi - th[ord[s]];
  std::int64_t smax = 0;
  for (std::int64_t s = 1; s < P; ++s)
    if (gap[s] > gap[smax]) smax = s;
  std::vector<double> sorted_gaps = gap;
  std::nth_element(sorted_gaps.begin(), sorted_gaps.begin() + P / 2, sorted_gaps.end());
  const double median_gap = sorted_gaps[P / 2];
  const double big = gap[smax];
  // A full turn: every gap small against the rest, or no gap wider than 45 degrees.
  // The views of one breathing-phase bin of a full scan come in clusters with gaps of
  // 20-40 degrees between them; they are a sparse full scan, weighted by their angular
  // spacing (dbeta), not a short scan: Parker weights there discard data (measured on
  // the small phantom, phase 0: NCC 0.57 with them, 0.66 without).
  const bool full = big <= std::max(4.0 * median_gap, 5.0 * kPi / 180.0) || big <= kPi / 4;
  const bool short_scan = opt.short_scan == Toggle::On || (opt.short_scan == Toggle::Auto && !full);
  std::ostringstream notes;

  std::vector<double> dbeta(P), beta(P, 0.0);
  double arc = 2 * kPi;
  if (!short_scan) {
    for (std::int64_t s = 0; s < P; ++s) dbeta[ord[s]] = 0.5 * (gap[s] + gap[(s + P - 1) % P]);
  } else {
    arc = 2 * kPi - big;
    const std::int64_t s0 = (smax + 1) % P;
    std::vector<std::int64_t> arc_ord(P);
    for (std::int64_t q = 0; q < P; ++q) arc_ord[q] = ord[(s0 + q) % P];
    for (std::int64_t q = 0; q < P; ++q) {
      double b = th[arc_ord[q]] - th[arc_ord[0]];
      if (b < 0) b += 2 * kPi;
      beta[arc_ord[q]] = b;
    }
    for (std::int64_t q = 0; q < P; ++q) {
      const double prev = q > 0 ? beta[arc_ord[q - 1]] : beta[arc_ord[0]];
      const double next = q + 1 < P ? beta[arc_ord[q + 1]] : beta[arc_ord[P - 1]];
      dbeta[arc_ord[q]] = 0.5 * (next - prev);
    }
  }
  f.summary.arc_rad = arc;
  f.summary.short_scan = short_scan;

  // Displaced detector (half fan): decided per scan from the first view's offsets.
  bool displaced = false;
  {
    const double u0 = f.cos_u0[0], u1 = u0 + static_cast<double>(f.nu - 1) * su;
    const double centre = 0.5 * (u0 + u1);
    displaced = opt.displaced_detector == Toggle::On || (opt.displaced_detector == Toggle::Auto && std::abs(centre) > su);
  }
  if (displaced && short_scan)
    throw InvalidArgument("fdk: a short scan (arc " + num(arc * 180 / kPi) +
                          " deg) with a displaced detector is not supported: the half-fan weights need a full turn");
  f.summary.displaced_detector = displaced;

  // Symmetric extension of a displaced detector.
  f.pad_lo = 0;
  std::int64_t pad_hi = 0;
  if (displaced) {
    for (std::int64_t k = 0; k < P; ++k) {
      const double u0 = f.cos_u0[k], u1 = u0 + static_cast<double>(f.nu - 1) * su;
      const double ext = (u0 + u1) / su;  // pixels missing on the short side
      if (ext > 0) f.pad_lo = std::max<std::int64_t>(f.pad_lo, static_cast<std::int64_t>(std::ceil(ext - 1e-6)));
      else pad_hi = std::max<std::int64_t>(pad_hi, static_cast<std::int64_t>(std::ceil(-ext - 1e-6)));
    }
  }
  f.nu_out = f.nu + f.pad_lo + pad_hi;
  f.out_grid = det;
  f.out_grid.nu = f.nu_out;
  f.out_grid.origin_u_mm = det.origin_u_mm - static_cast<double>(f.pad_lo) * su;

  // Ramp filter: band-limited spatial kernel (Kak & Slaney, eq. 3.61) sampled on the
  // padded length, transformed, windowed. Includes du (the convolution integral) and 1/N.
  const std::size_t n = std::max<std::size_t>(2, detail::next_pow2(static_cast<std::size_t>(opt.pad_factor * f.nu_out)));
  f.n_fft = static_cast<std::int64_t>(n);
  {
    std::vector<std::complex<double>> g(n);
    for (std::size_t i = 0; i < n; ++i) {
      const long m = i <= n / 2 ? static_cast<long>(i) : static_cast<long>(i) - static_cast<long>(n);
      double v = 0;
      if (m == 0) v = 1.0 / (4.0 * su * su);
      else if (m % 2 != 0) v = -1.0 / (static_cast<double>(m) * static_cast<double>(m) * kPi * kPi * su * su);
      g[i] = v * su;
    }
    detail::Fft<double>(n).forward(g.data());
    f.ramp.resize(n);
    for (std::size_t k = 0; k < n; ++k) {
      const double fr = static_cast<double>(k <= n / 2 ? k : n - k) / static_cast<double>(n);  // cycles/sample
      const double x = fr / (0.5 * opt.cutoff);
      double w = 0;
      if (x <= 1.0) {
        switch (opt.window) {
          case RampWindow::RamLak: w = 1; break;
          case RampWindow::SheppLogan: w = x > 0 ? std::sin(0.5 * kPi * x) / (0.5 * kPi * x) : 1.0; break;
          case RampWindow::Cosine: w = std::cos(0.5 * kPi * x); break;
          case RampWindow::Hann: w = 0.5 * (1 + std::cos(kPi * x)); break;
        }
      }
      f.ramp[k] = static_cast<float>(g[k].real() * w / static_cast<double>(n));
    }
  }


  f.col_weight.assign(static_cast<std::size_t>(P * f.nu), 0.f);
  double overlap = 0;
  const double dparker = 0.5 * (arc - kPi);
  for (std::int64_t k = 0; k < P; ++k) {
    const auto& g = views[k];
    const double scale = 0.5 * dbeta[k] * g.sid_mm / g.sdd_mm;
    const double u0 = f.cos_u0[k], u1 = u0 + static_cast<double>(f.nu - 1) * su;
    const double centre = 0.5 * (u0 + u1);
    const double sgn = centre >= 0 ? 1.0 : -1.0;
    const double half_overlap = std::min(-u0, u1);
    overlap = std::max(overlap, half_overlap);
    for (std::int64_t i = 0; i < f.nu; ++i) {
      const double u = u0 + static_cast<double>(i) * su;
      double w = 1.0;
      if (displaced) {
        const double t = sgn * u;
        if (half_overlap <= 0) w = 2.0;
        else if (t <= -half_overlap) w = 0.0;
        else if (t >= half_overlap) w = 2.0;
        else w = 1.0 + std::sin(0.5 * kPi * t / half_overlap);
      }
      if (short_scan) {
        if (dparker > 0) {
          // Conjugate of (beta, gamma) is (beta + pi - 2 gamma, -gamma) with gamma positive
          // toward +u (the source moves toward +u as the gantry angle grows); Parker's
          // formula is written for the opposite sign.
          const double gp = std::clamp(-std::atan(u / g.sdd_mm), -dparker, dparker);
          const double b = beta[k];
          double pw;
          if (b < 2 * (dparker - gp)) pw = std::pow(std::sin(0.25 * kPi * b / (dparker - gp)), 2);
          else if (b <= kPi - 2 * gp) pw = 1.0;
          else if (b < kPi + 2 * dparker) pw = std::pow(std::sin(0.25 * kPi * (kPi + 2 * dparker - b) / (dparker + gp)), 2);
          else pw = 0.0;
          w *= 2.0 * pw;
        } else {
          // Limited arc (tomosynthesis): no line is measured twice; 2 pi / arc keeps the
          // mean level of a half turn.
          w *= 2.0 * kPi / arc;
        }
      }
      f.col_weight[static_cast<std::size_t>(k * f.nu + i)] = static_cast<float>(w * scale);
    }
  }
  f.summary.overlap_half_width_mm = displaced ? overlap : 0.0;
  if (short_scan) {
    notes << "short scan over " << arc * 180 / kPi << " deg (fan half angle " << fan * 180 / kPi << " deg): ";
    notes << (dparker > 0 ? (dparker >= fan ? "Parker weights" : "Parker weights, arc shorter than 180 deg + fan: edge rays incomplete")
                          : "limited arc (< 180 deg): uniform weight 2pi/arc, not exact");
    notes << "; ";
  }
  if (displaced) notes << "displaced detector, overlap half width " << overlap << " mm; ";
  f.summary.notes = notes.str();
  return f;
}

std::int64_t weight_filter_cpu(const FdkPrep& f, const FloatBuffer& data, FloatBuffer& out) {
  std::atomic<std::int64_t> bad{0};
  const std::int64_t nu = f.nu, nv = f.nv, P = f.views, n = f.n_fft;
  const std::int64_t pairs = (nv + 1) / 2, no = f.nu_out, lo = f.pad_lo;
  out.assign(static_cast<std::size_t>(P * nv * no), 0.f);
  const detail::Fft<float> fft(static_cast<std::size_t>(n));
  parallel_for(
      P * pairs,
      [&](std::int64_t b, std::int64_t e) {
        std::vector<std::complex<float>> z(static_cast<std::size_t>(n));
        for (std::int64_t t = b; t < e; ++t) {
          const std::int64_t p = t / pairs, j0 = 2 * (t % pairs);
          const bool two = j0 + 1 < nv;
          const float sdd = f.cos_sdd[p], sdd2 = sdd * sdd;
          const float* colw = f.col_weight.data() + p * nu;
          const float* r0 = data.data() + (p * nv + j0) * nu;
          const float* r1 = two ? r0 + nu : nullptr;
          float* o0 = out.data() + (p * nv + j0) * no;
          float* o1 = two ? o0 + no : nullptr;
          auto cosw = [&](std::int64_t i, std::int64_t j) {
            const float u = f.cos_u0[p] + static_cast<float>(i) * f.su;
            const float v = f.cos_v0[p] + static_cast<float>(j) * f.sv;
            return sdd / std::sqrt(sdd2 + u * u + v * v);
          };
          std::int64_t nbad = 0;
          std::fill(z.begin(), z.end(), std::complex<float>(0, 0));
          for (std::int64_t i = 0; i < nu; ++i) {
            float x0 = r0[i], x1 = two ? r1[i] : 0.f;
            if (!std::isfinite(x0)) x0 = 0.f, ++nbad;
            if (!std::isfinite(x1)) x1 = 0.f, ++nbad;
            z[lo + i] = {x0 * cosw(i, j0) * colw[i], x1 * cosw(i, j0 + 1) * colw[i]};
          }
          if (nbad) bad += nbad;
          fft.forward(z.data());
          for (std::int64_t k = 0; k < n; ++k) z[k] *= f.ramp[k];
          fft.inverse(z.data());
          for (std::int64_t i = 0; i < no; ++i) o0[i] = z[i].real();
          if (two)
            for (std::int64_t i = 0; i < no; ++i) o1[i] = z[i].imag();
        }
      },
      4);
  return bad.load();
}

}  // namespace detail
}  // namespace ct4d::recon
