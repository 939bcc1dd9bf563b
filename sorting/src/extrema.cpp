// End-inhale / end-exhale detection, cycles, phase and amplitude evaluation.

#include <algorithm>
#include <cmath>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/sorting.hpp"
#include "util.hpp"

namespace ct4d::sorting {
namespace {

using detail::kNaN;

struct Uniform {
  double t0 = 0, dt = 0;
  std::vector<double> x;
  double time(double i) const { return t0 + dt * i; }
};

Uniform resample(const std::vector<double>& t, const std::vector<double>& x, std::size_t a, std::size_t b, double dt) {
  Uniform u;
  u.t0 = t[a];
  u.dt = dt;
  const double len = t[b - 1] - t[a];
  const std::size_t n = static_cast<std::size_t>(std::floor(len / dt)) + 1;
  u.x.resize(n);
  std::size_t j = a;
  for (std::size_t i = 0; i < n; ++i) {
    const double q = u.t0 + dt * static_cast<double>(i);
    while (j + 1 < b && t[j + 1] < q) ++j;
    if (j + 1 >= b) {
      u.x[i] = x[b - 1];
      continue;
    }
    const double w = t[j + 1] > t[j] ? (q - t[j]) / (t[j + 1] - t[j]) : 0.0;
    u.x[i] = x[j] + std::clamp(w, 0.0, 1.0) * (x[j + 1] - x[j]);
  }
  return u;
}

// Dominant period from the autocorrelation summed over segments (biased estimate,
// so the first period wins over its multiples).
double autocorr_period(const std::vector<Uniform>& segs, double dt, const ExtremaOptions& opt) {
  const int lag_min = std::max(2, static_cast<int>(std::floor(opt.min_period_s / dt)));
  const int lag_max = static_cast<int>(std::ceil(opt.max_period_s / dt));
  std::vector<double> acf(lag_max + 2, 0.0);
  double total = 0;
  for (const auto& s : segs) {
    std::vector<double> x = s.x;
    const int w = static_cast<int>(std::lround(opt.max_period_s / dt)) | 1;
    const auto m = detail::moving_mean(x, w);
    for (std::size_t i = 0; i < x.size(); ++i) x[i] -= m[i];
    const int n = static_cast<int>(x.size());
    for (int i = 0; i < n; ++i) total += x[i] * x[i];
    for (int lag = 0; lag <= lag_max + 1 && lag < n; ++lag)
      for (int i = 0; i + lag < n; ++i) acf[lag] += x[i] * x[i + lag];
  }
  if (total <= 0) return kNaN;
  int best = -1;
  double best_v = -1e300;
  for (int lag = lag_min; lag <= lag_max; ++lag)
    if (acf[lag] > best_v) {
      best_v = acf[lag];
      best = lag;
    }
  // Prefer the first local maximum that is nearly as high as the best.
  for (int lag = lag_min; lag <= lag_max; ++lag)
    if (acf[lag] >= acf[lag - 1] && acf[lag] >= acf[lag + 1] && acf[lag] >= 0.8 * best_v && acf[lag] > 0) {
      best = lag;
      break;
    }
  if (best < 0 || best_v <= 0) return kNaN;
  double frac = 0;
  const double ym = acf[best - 1], y0 = acf[best], yp = acf[best + 1];
  const double den = ym - 2 * y0 + yp;
  if (den < 0) frac = 0.5 * (ym - yp) / den;
  return (best + frac) * dt;
}

struct Found {
  std::size_t i;
  bool peak;
};

// Hysteresis (zig-zag) search; extrema at the segment's edges are dropped, an
// unconfirmed final extremum is kept when the signal left it by half the hysteresis.
std::vector<Found> zigzag(const std::vector<double>& x, double h) {
  std::vector<Found> out;
  const std::size_t n = x.size();
  if (n < 3) return out;
  int mode = 0;
  double hi = x[0], lo = x[0];
  std::size_t hi_i = 0, lo_i = 0;
  for (std::size_t i = 1; i < n; ++i) {
    const double v = x[i];
    if (v > hi) {
      hi = v;
      hi_i = i;
    }
    if (v < lo) {
      lo = v;
      lo_i = i;
    }
    if (mode >= 0 && v < hi - h) {
      if (hi_i > 0) out.push_back({hi_i, true});
      mode = -1;
      lo = v;
      lo_i = i;
    } else if (mode <= 0 && v > lo + h) {
      if (lo_i > 0) out.push_back({lo_i, false});
      mode = 1;
      hi = v;
      hi_i = i;
    }
  }
  if (mode == 1 && hi_i + 1 < n && hi - x[n - 1] > 0.5 * h) out.push_back({hi_i, true});
  if (mode == -1 && lo_i + 1 < n && x[n - 1] - lo > 0.5 * h) out.push_back({lo_i, false});
  return out;
}

}  // namespace

BreathingModel find_extrema(const BreathingSignal& s, const ExtremaOptions& opt, const CycleOptions& copt) {
  s.validate("find_extrema");
  if (s.size() < 8)
    throw InvalidArgument("find_extrema: signal '" + s.source + "' has " + std::to_string(s.size()) +
                          " samples, at least 8 needed");
  if (!(opt.min_period_s > 0) || !(opt.max_period_s > opt.min_period_s) || !(opt.hysteresis_fraction > 0))
    throw InvalidArgument("find_extrema: bad options (periods or hysteresis)");
  // Working copy: non-finite samples replaced by their neighbours' interpolation.
  std::vector<double> t, x;
  std::vector<char> brk;  // a sample flagged kSignalGap starts a new segment
  t.reserve(s.size());
  x.reserve(s.size());
  bool pending_break = false;
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (!s.flags.empty() && (s.flags[i] & kSignalGap)) pending_break = true;
    if (std::isfinite(s.value[i]) && std::isfinite(s.time_s[i])) {
      if (!t.empty() && s.time_s[i] <= t.back()) continue;  // repeated time stamp
      t.push_back(s.time_s[i]);
      x.push_back(s.value[i]);
      brk.push_back(pending_break ? 1 : 0);
      pending_break = false;
    }
  }
  if (t.size() < 8) throw InvalidArgument("find_extrema: signal '" + s.source + "' has fewer than 8 finite samples");
  std::vector<double> dts;
  for (std::size_t i = 1; i < t.size(); ++i) dts.push_back(t[i] - t[i - 1]);
  const double dt_med = detail::median(dts);
  const double dt = std::min(dt_med, opt.min_period_s / 20.0);

  auto split = [&](double gap) {
    std::vector<std::pair<std::size_t, std::size_t>> segs;
    std::size_t a = 0;
    for (std::size_t i = 1; i < t.size(); ++i)
      if (t[i] - t[i - 1] > gap || brk[i]) {
        segs.push_back({a, i});
        a = i;
      }
    segs.push_back({a, t.size()});
    return segs;
  };
  auto segs = split(std::max(5 * dt_med, 0.5 * opt.min_period_s));
  std::vector<Uniform> us;
  for (auto [a, b] : segs)
    if (b - a >= 2) us.push_back(resample(t, x, a, b, dt));
  double period = autocorr_period(us, dt, opt);
  if (!std::isfinite(period)) throw InvalidArgument("find_extrema: no breathing period found in '" + s.source + "'");
  segs = split(std::max(5 * dt_med, opt.gap_periods * period));

  BreathingModel m;
  m.source = s.source;
  m.time_s = s.time_s;
  if (s.device_phase.size() == s.time_s.size()) m.device_phase = s.device_phase;
  m.detrended.assign(s.size(), kNaN);

  // Detrend and smooth each segment on a uniform grid.
  struct Work {
    Uniform u;
    std::vector<double> det, det_light, det_smooth;
  };
  std::vector<Work> work;
  std::vector<double> all_smooth;
  for (auto [a, b] : segs) {
    Work w;
    if (b - a < 2) {
      w.u.t0 = t[a];
      w.u.dt = dt;
      w.u.x = {x[a]};
      w.det = {0.0};
    } else {
      w.u = resample(t, x, a, b, dt);
      const double len = t[b - 1] - t[a];
      std::vector<double> trend;
      if (len >= 2.0 * period) {
        const int win = static_cast<int>(std::lround(period / dt)) | 1;
        trend = detail::moving_mean(detail::moving_mean(w.u.x, win), win);
      } else {
        double mean = 0;
        for (double v : w.u.x) mean += v;
        trend.assign(w.u.x.size(), mean / w.u.x.size());
      }
      w.det.resize(w.u.x.size());
      for (std::size_t i = 0; i < w.det.size(); ++i) w.det[i] = w.u.x[i] - trend[i];
    }
    w.det_smooth = detail::gaussian_smooth(w.det, period / 16.0 / dt);
    w.det_light = detail::gaussian_smooth(w.det, period / 40.0 / dt);
    all_smooth.insert(all_smooth.end(), w.det_smooth.begin(), w.det_smooth.end());
    work.push_back(std::move(w));
    m.segment_start_s.push_back(t[a]);
    m.segment_end_s.push_back(t[b - 1]);
  }
  const double range = detail::percentile(all_smooth, 0.95) - detail::percentile(all_smooth, 0.05);
  const double h = opt.hysteresis_fraction * range;

  // Detrended value per original sample.
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (!std::isfinite(s.time_s[i])) continue;
    for (std::size_t g = 0; g < segs.size(); ++g) {
      if (s.time_s[i] < m.segment_start_s[g] - 1e-9 || s.time_s[i] > m.segment_end_s[g] + 1e-9) continue;
      const Work& w = work[g];
      const double q = (s.time_s[i] - w.u.t0) / w.u.dt;
      const std::size_t j = static_cast<std::size_t>(std::clamp(std::floor(q), 0.0, double(w.det.size() - 1)));
      const std::size_t k = std::min(j + 1, w.det.size() - 1);
      const double f = std::clamp(q - double(j), 0.0, 1.0);
      const double trend_at = (w.u.x[j] - w.det[j]) + f * ((w.u.x[k] - w.det[k]) - (w.u.x[j] - w.det[j]));
      m.detrended[i] = std::isfinite(s.value[i]) ? s.value[i] - trend_at : w.det_light[j];
      break;
    }
  }

  // Extrema per segment, refined on the lightly smoothed signal.
  double r_num = 0, r_cnt = 0;
  for (std::size_t g = 0; g < work.size(); ++g) {
    const Work& w = work[g];
    const double rr = detail::pearson(w.det, w.det_smooth);
    if (std::isfinite(rr) && w.det.size() > 4) {
      r_num += rr * w.det.size();
      r_cnt += w.det.size();
    }
    const auto found = zigzag(w.det_smooth, h);
    const int n = static_cast<int>(w.det.size());
    for (const auto& f : found) {
      // Least-squares parabola over a window about the extremum (twice, recentred),
      // on the unsmoothed detrended signal: robust to noise, unbiased for a
      // symmetric extremum.
      const int half = std::max(2, static_cast<int>(std::lround((f.peak ? 0.17 : 0.2) * period / dt)));
      double centre = static_cast<double>(f.i);
      bool fitted = false;
      for (int pass = 0; pass < 2; ++pass) {
        const int c = static_cast<int>(std::lround(centre));
        const int a0 = std::max(0, c - half), a1 = std::min(n - 1, c + half);
        if (a1 - a0 < 4) break;
        double S[5] = {0, 0, 0, 0, 0}, Sy[3] = {0, 0, 0};
        for (int j = a0; j <= a1; ++j) {
          const double x = j - c, y = w.det[j];
          double xp = 1;
          for (int k = 0; k < 5; ++k) {
            S[k] += xp;
            if (k < 3) Sy[k] += xp * y;
            xp *= x;
          }
        }
        // Normal equations [S0 S1 S2; S1 S2 S3; S2 S3 S4] [c0 c1 c2] = Sy.
        const double M[9] = {S[0], S[1], S[2], S[1], S[2], S[3], S[2], S[3], S[4]};
        const double det = M[0] * (M[4] * M[8] - M[5] * M[7]) - M[1] * (M[3] * M[8] - M[5] * M[6]) +
                           M[2] * (M[3] * M[7] - M[4] * M[6]);
        if (std::abs(det) < 1e-300) break;
        auto solve = [&](int col) {
          double A[9];
          std::copy(M, M + 9, A);
          for (int r = 0; r < 3; ++r) A[r * 3 + col] = Sy[r];
          return (A[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (A[3] * A[8] - A[5] * A[6]) +
                  A[2] * (A[3] * A[7] - A[4] * A[6])) /
                 det;
        };
        const double c1 = solve(1), c2 = solve(2);
        if ((f.peak && !(c2 < 0)) || (!f.peak && !(c2 > 0))) break;
        const double v = -c1 / (2 * c2);
        if (std::abs(v) > half) break;
        centre = c + v;
        fitted = true;
      }
      int best = static_cast<int>(std::lround(centre));
      double frac = centre - best;
      if (!fitted) {
        best = static_cast<int>(f.i);
        frac = 0;
      }
      best = std::clamp(best, 0, n - 1);
      Extremum e;
      e.time_s = w.u.time(best + frac);
      e.value = w.det_smooth[best];
      e.peak = f.peak;
      e.segment = static_cast<int>(g);
      if (!m.extrema.empty() && m.extrema.back().segment == e.segment && m.extrema.back().peak == e.peak) {
        // Refinement may not break alternation; keep the stronger.
        Extremum& prev = m.extrema.back();
        if ((e.peak && e.value > prev.value) || (!e.peak && e.value < prev.value)) prev = e;
        continue;
      }
      if (!m.extrema.empty() && m.extrema.back().segment == e.segment && e.time_s <= m.extrema.back().time_s) continue;
      m.extrema.push_back(e);
    }
  }

  // Cycles: consecutive end inhales in one segment.
  for (std::size_t i = 0; i < m.extrema.size(); ++i) {
    if (!m.extrema[i].peak) continue;
    std::size_t j = i + 1;
    while (j < m.extrema.size() && !m.extrema[j].peak && m.extrema[j].segment == m.extrema[i].segment) ++j;
    if (j >= m.extrema.size() || m.extrema[j].segment != m.extrema[i].segment) continue;
    Cycle c;
    c.start_s = m.extrema[i].time_s;
    c.end_s = m.extrema[j].time_s;
    c.segment = m.extrema[i].segment;
    c.valley_s = kNaN;
    double vmin = kNaN;
    for (std::size_t k = i + 1; k < j; ++k)
      if (!std::isfinite(vmin) || m.extrema[k].value < vmin) {
        vmin = m.extrema[k].value;
        c.valley_s = m.extrema[k].time_s;
      }
    c.amplitude = std::isfinite(vmin) ? 0.5 * (m.extrema[i].value + m.extrema[j].value) - vmin : 0.0;
    c.peak_difference = std::abs(m.extrema[i].value - m.extrema[j].value);
    m.cycles.push_back(c);
  }
  std::vector<double> periods, amps, exf, pv, vv;
  for (const auto& c : m.cycles) {
    periods.push_back(c.period_s());
    amps.push_back(c.amplitude);
  }
  m.median_period_s = periods.size() >= 2 ? detail::median(periods) : period;
  m.median_amplitude = amps.empty() ? range : detail::median(amps);
  std::vector<bool> long_only(m.cycles.size(), false);
  for (std::size_t ci = 0; ci < m.cycles.size(); ++ci) {
    Cycle& c = m.cycles[ci];
    const double dev = std::abs(c.period_s() - m.median_period_s) / m.median_period_s;
    auto add = [&c](const std::string& r) { c.reason += (c.reason.empty() ? "" : "; ") + r; };
    bool other = false, deep = false;
    const bool too_long = dev > copt.max_period_deviation && c.period_s() > m.median_period_s;
    if (dev > copt.max_period_deviation) {
      other |= !too_long;
      add("period " + std::to_string(c.period_s()) + " s vs median " + std::to_string(m.median_period_s));
    }
    if (!std::isfinite(c.valley_s)) {
      other = true;
      add("no end exhale");
    } else if (m.median_amplitude > 0) {
      const double ar = c.amplitude / m.median_amplitude;
      const double ar_hi = (c.amplitude + 0.5 * c.peak_difference) / m.median_amplitude;
      if (ar < copt.min_amplitude_ratio) {
        other = true;
        add("amplitude ratio " + std::to_string(ar));
      } else if (ar_hi > copt.max_amplitude_ratio) {
        deep = true;
        add("deep breath: amplitude ratio " + std::to_string(ar_hi));
      }
    }
    if (!s.flags.empty()) {
      std::size_t n = 0, lost = 0, device_irregular = 0;
      for (std::size_t i = 0; i < s.size(); ++i)
        if (s.time_s[i] >= c.start_s && s.time_s[i] < c.end_s) {
          ++n;
          if (s.flags[i] & (kSignalTrackingLost | kSignalGap)) ++lost;
          if (s.flags[i] & kSignalIrregular) ++device_irregular;
        }
      // An extremum inside the loss: the cycle's timing went with it.
      auto lost_at = [&](double t) {
        const auto it = std::lower_bound(s.time_s.begin(), s.time_s.end(), t);
        const std::size_t k = static_cast<std::size_t>(std::min<std::ptrdiff_t>(it - s.time_s.begin(), s.size() - 1));
        for (std::size_t q = k > 2 ? k - 2 : 0; q < std::min(s.size(), k + 3); ++q)
          if (s.flags[q] & (kSignalTrackingLost | kSignalGap)) return true;
        return false;
      };
      const bool timing_lost = lost_at(c.start_s) || lost_at(c.end_s) || (std::isfinite(c.valley_s) && lost_at(c.valley_s));
      if (n > 0 && lost > 0 && (timing_lost || static_cast<double>(lost) / n > 0.5)) {
        c.timing_lost_only = !other && !deep && !too_long && static_cast<double>(lost) / n <= 0.5;
        other = true;
        if (static_cast<double>(lost) / n > copt.max_invalid_fraction) c.flags |= kSignalTrackingLost;
        add("tracking lost on " + std::to_string(lost) + "/" + std::to_string(n) + " samples" +
            (timing_lost ? ", an end inhale or exhale among them" : ""));
      } else if (lost > 0) {
        add("tracking lost on " + std::to_string(lost) + "/" + std::to_string(n) + " samples (only those views dropped)");
      }
      if (device_irregular > 0) add("device marks " + std::to_string(device_irregular) + "/" + std::to_string(n) + " samples irregular");
    }
    if (other) {
      c.kind = Cycle::kIrregular;
      c.flags |= kSignalIrregular;
    } else if (deep) {
      c.kind = Cycle::kDeep;
    } else if (too_long) {
      long_only[ci] = true;  // a pause, if the signal holds at end exhale (decided below)
    }
  }
  // Weak cycles: a swing that noise of the cycle's own samples (signal minus its
  // smoothed copy) could fake cannot time its end inhales.
  if (copt.min_snr > 0)
    for (auto& c : m.cycles) {
      const Work& w = work[static_cast<std::size_t>(c.segment)];
      double ss = 0;
      std::size_t n = 0;
      for (std::size_t i = 0; i < w.det.size(); ++i) {
        const double t = w.u.time(static_cast<double>(i));
        if (t < c.start_s || t >= c.end_s) continue;
        const double d = w.det[i] - w.det_smooth[i];
        ss += d * d;
        ++n;
      }
      const double noise = n > 1 ? std::sqrt(ss / n) : 0.0;
      if (noise > 0 && c.amplitude / noise < copt.min_snr) {
        c.flags |= kSignalIrregular;
        c.reason += (c.reason.empty() ? "" : "; ") + std::string("swing/noise ") + std::to_string(c.amplitude / noise);
      }
    }
  std::size_t regular = 0;
  for (const auto& c : m.cycles)
    if (!c.flags) {
      ++regular;
      if (std::isfinite(c.valley_s)) exf.push_back((c.valley_s - c.start_s) / c.period_s());
    }
  if (!exf.empty()) m.exhale_fraction = std::clamp(detail::median(exf), 0.05, 0.95);
  for (const auto& e : m.extrema) (e.peak ? pv : vv).push_back(e.value);
  m.level_peak = pv.empty() ? detail::percentile(all_smooth, 0.95) : detail::median(pv);
  m.level_valley = vv.empty() ? detail::percentile(all_smooth, 0.05) : detail::median(vv);
  if (!(m.level_peak > m.level_valley)) m.level_peak = m.level_valley + 1e-12;
  // Long cycles: an end-exhale pause when the time beyond the median is spent near end
  // exhale; else irregular.
  for (std::size_t ci = 0; ci < m.cycles.size(); ++ci) {
    if (!long_only[ci]) continue;
    Cycle& c = m.cycles[ci];
    const double hs = c.start_s + m.exhale_fraction * m.median_period_s;
    const double he = c.end_s - (1.0 - m.exhale_fraction) * m.median_period_s;
    double sum = 0;
    std::size_t n = 0;
    for (std::size_t i = 0; i < m.time_s.size(); ++i)
      if (m.time_s[i] >= hs && m.time_s[i] <= he && std::isfinite(m.detrended[i])) {
        sum += (m.detrended[i] - m.level_valley) / (m.level_peak - m.level_valley);
        ++n;
      }
    const double level = n > 0 ? sum / n : 1.0;
    if (he > hs && level < copt.pause_level) {
      c.kind = Cycle::kPause;
      c.hold_start_s = hs;
      c.hold_end_s = he;
      c.reason += "; end-exhale pause of " + std::to_string(he - hs) + " s (held at end exhale, kept)";
    } else {
      c.kind = Cycle::kIrregular;
      c.flags |= kSignalIrregular;
      c.reason += "; not held at end exhale (mean level " + std::to_string(level) + ")";
    }
  }
  const double r = r_cnt > 0 ? r_num / r_cnt : 0.0;
  // Without a single full cycle (short cine segments) regularity is unknown: count it half.
  const double reg = m.cycles.empty() ? 0.5 : static_cast<double>(regular) / m.cycles.size();
  m.quality = std::clamp(r * r * reg, 0.0, 1.0);
  return m;
}

namespace {

struct Anchor {
  double t, phase;
};

// Phase anchors of one segment: end inhales at integer phase, end exhales at
// k + exhale_fraction (local method, or outside the first/last end inhale).
std::vector<Anchor> anchors(const BreathingModel& m, int segment, PhaseMethod method, double* first_peak,
                            double* last_peak) {
  std::vector<Anchor> a;
  std::vector<const Extremum*> ex;
  for (const auto& e : m.extrema)
    if (e.segment == segment) ex.push_back(&e);
  *first_peak = kNaN;
  *last_peak = kNaN;
  double k = 0;
  bool seen_peak = false;
  for (std::size_t i = 0; i < ex.size(); ++i) {
    if (ex[i]->peak) {
      if (seen_peak) k += 1;
      seen_peak = true;
      a.push_back({ex[i]->time_s, k});
      if (!std::isfinite(*first_peak)) *first_peak = ex[i]->time_s;
      *last_peak = ex[i]->time_s;
    }
  }
  // Valleys.
  k = -1;
  seen_peak = false;
  std::vector<Anchor> v;
  for (std::size_t i = 0; i < ex.size(); ++i) {
    if (ex[i]->peak) {
      k += 1;
      seen_peak = true;
      continue;
    }
    const double ph = k + m.exhale_fraction;
    const bool outside = !seen_peak || ex[i]->time_s > *last_peak;
    if (method == PhaseMethod::kLocal || outside || !std::isfinite(*first_peak)) v.push_back({ex[i]->time_s, ph});
  }
  a.insert(a.end(), v.begin(), v.end());
  std::sort(a.begin(), a.end(), [](const Anchor& x, const Anchor& y) { return x.t < y.t; });
  // Drop anchors that would make phase run backward (cannot happen with alternation).
  std::vector<Anchor> out;
  for (const auto& q : a)
    if (out.empty() || (q.t > out.back().t && q.phase > out.back().phase)) out.push_back(q);
  return out;
}

int segment_of(const BreathingModel& m, double t) {
  for (std::size_t g = 0; g < m.segment_start_s.size(); ++g)
    if (t >= m.segment_start_s[g] - 1e-9 && t <= m.segment_end_s[g] + 1e-9) return static_cast<int>(g);
  return -1;
}

}  // namespace

PhaseMethod resolve_phase_method(const std::string& name, bool has_device_phase, const std::string& key) {
  if (name == "linear") return PhaseMethod::kLinear;
  if (name == "local") return PhaseMethod::kLocal;
  if (name == "auto") return has_device_phase ? PhaseMethod::kDevice : PhaseMethod::kLinear;
  if (name == "device") {
    if (!has_device_phase) throw ConfigError(key, name, "the signal that sorts has no device phase column (only RPM traces do)");
    return PhaseMethod::kDevice;
  }
  throw ConfigError(key, name, "expected auto, device, linear or local");
}

namespace {
/// The device phase at t (fraction of a cycle), interpolated on the circle between the
/// two samples around t; NaN outside the samples or where one of them is not finite.
double device_phase_at(const BreathingModel& m, double t) {
  const auto& ts = m.time_s;
  if (ts.empty() || t < ts.front() || t > ts.back()) return kNaN;
  const auto it = std::upper_bound(ts.begin(), ts.end(), t);
  const std::size_t hi = std::min<std::size_t>(static_cast<std::size_t>(it - ts.begin()), ts.size() - 1);
  const std::size_t lo = hi > 0 ? hi - 1 : 0;
  const double a = m.device_phase[lo] / detail::kTwoPi, b = m.device_phase[hi] / detail::kTwoPi;
  if (!std::isfinite(a) || !std::isfinite(b)) return kNaN;
  double d = b - a;
  d -= std::round(d);  // the shorter way round
  const double w = ts[hi] > ts[lo] ? (t - ts[lo]) / (ts[hi] - ts[lo]) : 0.0;
  return detail::wrap01(a + w * d);
}
}  // namespace

double phase_at(const BreathingModel& m, double t, PhaseMethod method, bool* extrapolated) {
  if (extrapolated) *extrapolated = false;
  const int g = segment_of(m, t);
  if (g < 0 || !std::isfinite(t)) return kNaN;
  if (method == PhaseMethod::kDevice && m.device_phase.size() != m.time_s.size())
    throw InvalidArgument("phase_at: device phase requested but the signal " + m.source + " has none");
  for (const auto& c : m.cycles) {
    if (c.kind != Cycle::kPause || t < c.start_s || t >= c.end_s) continue;
    // The hold is end exhale; the breaths around it run at the median pace.
    if (t >= c.hold_start_s && t <= c.hold_end_s) return detail::wrap01(m.exhale_fraction);
    if (method == PhaseMethod::kDevice) break;
    if (t < c.hold_start_s) return detail::wrap01((t - c.start_s) / m.median_period_s);
    return detail::wrap01(1.0 - (c.end_s - t) / m.median_period_s);
  }
  if (method == PhaseMethod::kDevice) return device_phase_at(m, t);
  double fp, lp;
  const auto a = anchors(m, g, method, &fp, &lp);
  if (a.empty() || !(m.median_period_s > 0)) return kNaN;
  if (extrapolated) *extrapolated = !std::isfinite(fp) || t < fp || t > lp;
  double ph;
  if (t <= a.front().t) {
    ph = a.front().phase - (a.front().t - t) / m.median_period_s;
  } else if (t >= a.back().t) {
    ph = a.back().phase + (t - a.back().t) / m.median_period_s;
  } else {
    auto it = std::upper_bound(a.begin(), a.end(), t, [](double q, const Anchor& x) { return q < x.t; });
    const Anchor& hi = *it;
    const Anchor& lo = *(it - 1);
    ph = lo.phase + (hi.phase - lo.phase) * (t - lo.t) / (hi.t - lo.t);
  }
  return detail::wrap01(ph);
}

double amplitude_at(const BreathingModel& m, double t) {
  std::vector<double> tt, vv;
  tt.reserve(m.time_s.size());
  vv.reserve(m.time_s.size());
  for (std::size_t i = 0; i < m.time_s.size(); ++i)
    if (std::isfinite(m.detrended[i])) {
      tt.push_back(m.time_s[i]);
      vv.push_back(m.detrended[i]);
    }
  const double d = detail::interp(tt, vv, t);
  if (!std::isfinite(d)) return kNaN;
  return std::clamp((d - m.level_valley) / (m.level_peak - m.level_valley), 0.0, 1.0);
}

int cycle_at(const BreathingModel& m, double t) {
  for (std::size_t i = 0; i < m.cycles.size(); ++i)
    if (t >= m.cycles[i].start_s && t < m.cycles[i].end_s) return static_cast<int>(i);
  return -1;
}

}  // namespace ct4d::sorting
