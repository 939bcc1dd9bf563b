// Phase/amplitude binning, exclusion policy and per-bin angular coverage.

#include <algorithm>
#include <map>
#include <cmath>
#include <complex>
#include <cstdio>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/sorting.hpp"
#include "util.hpp"

namespace ct4d::sorting {

using detail::kNaN;
using detail::kTwoPi;

int phase_bin(double phase, int bins) {
  if (!std::isfinite(phase) || bins <= 0) return -1;
  return std::clamp(static_cast<int>(std::floor(detail::wrap01(phase) * bins)), 0, bins - 1);
}

int amplitude_bin(double amplitude, bool inhaling, int bins) {
  if (!std::isfinite(amplitude) || bins < 2) return -1;
  const int h = bins / 2;
  const int level = std::clamp(static_cast<int>(std::floor(std::clamp(amplitude, 0.0, 1.0) * h)), 0, h - 1);
  return inhaling ? h + level : h - 1 - level;
}

ScanArc scan_arc(const std::vector<double>& angles_rad) {
  ScanArc s;
  if (angles_rad.empty()) return s;
  std::vector<double> a;
  for (double x : angles_rad)
    if (std::isfinite(x)) a.push_back(x - kTwoPi * std::floor(x / kTwoPi));
  if (a.empty()) return s;
  std::sort(a.begin(), a.end());
  double gmax = a.front() + kTwoPi - a.back();
  std::size_t after = 0;
  std::vector<double> steps;
  for (std::size_t i = 1; i < a.size(); ++i) {
    const double g = a[i] - a[i - 1];
    steps.push_back(g);
    if (g > gmax) {
      gmax = g;
      after = i;
    }
  }
  s.start_rad = a[after];
  s.arc_rad = kTwoPi - gmax;
  // Full when the wrap gap is no larger than a few typical steps.
  const double step = steps.empty() ? kTwoPi : std::max(detail::percentile(steps, 0.9), 1e-6);
  s.full = gmax <= 4.0 * step + 1e-9 && a.size() > 8;
  return s;
}

void angular_coverage(std::vector<double> angles_rad, const ScanArc& scan, double* coverage_rad,
                      double* largest_gap_rad) {
  std::vector<double> x;
  for (double a : angles_rad)
    if (std::isfinite(a)) {
      double d = a - scan.start_rad;
      d -= kTwoPi * std::floor(d / kTwoPi);
      if (!scan.full && d > scan.arc_rad + 1e-9) d = (d - scan.arc_rad < kTwoPi - d) ? scan.arc_rad : 0.0;
      x.push_back(d);
    }
  if (x.empty()) {
    *coverage_rad = 0;
    *largest_gap_rad = scan.full ? kTwoPi : scan.arc_rad;
    return;
  }
  std::sort(x.begin(), x.end());
  double gmax = 0;
  for (std::size_t i = 1; i < x.size(); ++i) gmax = std::max(gmax, x[i] - x[i - 1]);
  if (scan.full) {
    const double wrap = x.front() + kTwoPi - x.back();
    double big = std::max(gmax, wrap);
    *largest_gap_rad = big;
    *coverage_rad = kTwoPi - big;
  } else {
    *largest_gap_rad = std::max({gmax, x.front(), scan.arc_rad - x.back()});
    *coverage_rad = x.back() - x.front();
  }
}

SortResult sort_views(const BreathingModel& m, const std::vector<double>& view_time_s,
                      const std::vector<double>& view_angle_rad, const std::vector<double>& view_signal,
                      const std::vector<std::uint32_t>& view_flags, const BinOptions& opt) {
  const std::size_t n = view_time_s.size();
  if (view_angle_rad.size() != n) throw InvalidArgument("sort_views: angles and times differ in length");
  if (!view_signal.empty() && view_signal.size() != n) throw InvalidArgument("sort_views: signal length differs");
  if (!view_flags.empty() && view_flags.size() != n) throw InvalidArgument("sort_views: flags length differs");
  if (opt.bins < 1 || opt.bins > 100) throw ConfigError("sorting.bins", std::to_string(opt.bins), "1..100 expected");
  if (opt.mode == BinMode::kAmplitude && (opt.bins < 2 || opt.bins % 2))
    throw ConfigError("sorting.bins", std::to_string(opt.bins),
                      "amplitude binning needs an even count (half exhale, half inhale)");
  SortResult r;
  r.table.bins = opt.bins;
  r.mode = opt.mode;
  r.table.signal_source = m.source;
  r.table.rows.resize(n);
  std::vector<double> tt, vv;
  for (std::size_t i = 0; i < m.time_s.size(); ++i)
    if (std::isfinite(m.detrended[i])) {
      tt.push_back(m.time_s[i]);
      vv.push_back(m.detrended[i]);
    }
  std::vector<std::map<std::string, std::int64_t>> would_be(static_cast<std::size_t>(opt.bins));
  for (std::size_t i = 0; i < n; ++i) {
    PhaseRow& row = r.table.rows[i];
    row.index = static_cast<std::int64_t>(i);
    row.time_s = view_time_s[i];
    row.angle_rad = view_angle_rad[i];
    row.signal = view_signal.empty() ? detail::interp(tt, vv, row.time_s) : view_signal[i];
    bool extra = false;
    row.phase = phase_at(m, row.time_s, opt.phase_method, &extra);
    const double dv = detail::interp(tt, vv, row.time_s);
    row.amplitude =
        std::isfinite(dv) ? std::clamp((dv - m.level_valley) / (m.level_peak - m.level_valley), 0.0, 1.0) : kNaN;
    const std::uint32_t device = view_flags.empty() ? 0u : view_flags[i];
    row.flags = device;
    const int c = cycle_at(m, row.time_s);
    if (c >= 0) row.flags |= m.cycles[c].flags;
    if (extra) row.flags |= kSignalExtrapolated;
    bool excluded = false, beyond = false;
    if (!std::isfinite(row.phase) || !std::isfinite(row.amplitude)) {
      row.flags |= kSignalGap;
      excluded = true;
    }
    // A deep breath keeps the views a normal breath also reaches.
    if (c >= 0 && m.cycles[c].kind == Cycle::kDeep && std::isfinite(dv) &&
        (dv - m.level_valley) / (m.level_peak - m.level_valley) > 1.0 + opt.deep_margin) {
      row.flags |= kSignalIrregular;
      beyond = true;
    }
    // The device's own irregular mark is noted; the cycle's figures decide.
    const bool cycle_out = c >= 0 && (m.cycles[c].flags & kSignalIrregular) &&
                           !(opt.phase_method == PhaseMethod::kDevice && m.cycles[c].timing_lost_only);
    if (opt.exclude_irregular && ((device & (kSignalTrackingLost | kSignalGap)) || cycle_out || beyond)) excluded = true;
    if (opt.exclude_extrapolated && extra) excluded = true;
    int bin = -1;
    if (std::isfinite(row.phase) && std::isfinite(row.amplitude)) {
      if (opt.mode == BinMode::kPhase) {
        bin = phase_bin(row.phase, opt.bins);
      } else {
        const double local = phase_at(m, row.time_s, PhaseMethod::kLocal);
        bin = amplitude_bin(row.amplitude, local >= m.exhale_fraction, opt.bins);
      }
    }
    if (excluded) {
      row.flags |= kSignalExcluded;
      row.bin = -1;
      ++r.excluded_views;
      if (bin < 0) {
        ++r.unphased_views;
      } else {
        const char* why = (device & (kSignalTrackingLost | kSignalGap)) ? "tracking lost"
                          : beyond                                        ? "deep breath beyond the normal range"
                          : cycle_out                                     ? "irregular cycle"
                                                                          : "extrapolated";
        would_be[static_cast<std::size_t>(bin)][why] += 1;
      }
      continue;
    }
    row.bin = bin;
  }
  r.scan_arc_rad = scan_arc(view_angle_rad).arc_rad;
  const ScanArc arc = scan_arc(view_angle_rad);
  for (int b = 0; b < opt.bins; ++b) {
    BinReport br;
    br.bin = b;
    std::vector<double> ang;
    std::complex<double> z(0, 0);
    double amp = 0;
    for (const auto& row : r.table.rows)
      if (row.bin == b) {
        ang.push_back(row.angle_rad);
        z += std::polar(1.0, kTwoPi * row.phase);
        amp += row.amplitude;
      }
    br.views = static_cast<std::int64_t>(ang.size());
    angular_coverage(ang, arc, &br.coverage_rad, &br.largest_gap_rad);
    br.mean_phase = ang.empty() ? kNaN : detail::wrap01(std::arg(z) / kTwoPi);
    br.mean_amplitude = ang.empty() ? kNaN : amp / ang.size();
    for (const auto& [why, count] : would_be[static_cast<std::size_t>(b)]) br.dropped.push_back({why, count});
    char buf[200];
    if (br.views < opt.min_views_per_bin) {
      br.usable = false;
      std::snprintf(buf, sizeof buf, "%lld views < %d", static_cast<long long>(br.views), opt.min_views_per_bin);
      br.problem = buf;
    } else if (br.largest_gap_rad > opt.max_gap_rad) {
      br.usable = false;
      std::snprintf(buf, sizeof buf, "largest angular gap %.1f deg > %.1f deg", br.largest_gap_rad * 360 / kTwoPi,
                    opt.max_gap_rad * 360 / kTwoPi);
      br.problem = buf;
    }
    if (!br.usable && opt.bin_policy != Policy::kIgnore) {
      const std::string msg = "bin " + std::to_string(b) + " cannot support a reconstruction: " + br.problem;
      if (opt.bin_policy == Policy::kError)
        throw InputError(m.source, "bin " + std::to_string(b), std::to_string(br.views) + " views", br.problem);
      r.warnings.push_back(msg);
    }
    r.bin_reports.push_back(br);
  }
  if (r.excluded_views > 0)
    r.warnings.push_back(std::to_string(r.excluded_views) + " of " + std::to_string(n) +
                         " views excluded (irregular cycles, gaps or device flags)");
  return r;
}

}  // namespace ct4d::sorting
