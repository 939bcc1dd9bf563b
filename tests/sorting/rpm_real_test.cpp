// The real Varian RPM trace: our end inhales and phases against the RPM's own Z marks
// and phase column.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "ct4d/ingest.hpp"
#include "ct4d/sorting.hpp"
#include "synthetic.hpp"
#include "real_data.hpp"

namespace ct4d::sorting {
namespace {


struct Agreement {
  int sign = 0;
  std::size_t marks = 0, matched = 0;
  double median_dt = NAN, max_dt = NAN;            // our end inhale vs Z mark (s)
  double phase_median = NAN, phase_p95 = NAN;      // |our phase - RPM phase| (cycles), valid samples
  double regular_median = NAN, regular_p95 = NAN;  // the same in cycles both call regular
  std::size_t regular_samples = 0;
};

Agreement compare(const std::string& file, double match_window_s) {
  const auto trace = ingest::read_rpm(file);
  Agreement a;
  a.sign = rpm_inhale_sign(trace.signal);
  const auto sig = rpm_signal(trace.signal);
  const auto m = find_extrema(sig);
  std::vector<double> dts;
  for (const auto& mk : trace.marks) {
    if (mk.kind != 'Z') continue;
    // A mark on the trace's first or last second cannot be an extremum of the record.
    if (mk.time_s < trace.signal.time_s.front() + 1 || mk.time_s > trace.signal.time_s.back() - 1) continue;
    ++a.marks;
    double best = 1e9;
    for (const auto& e : m.extrema)
      if (e.peak) best = std::min(best, std::abs(e.time_s - mk.time_s));
    if (best <= match_window_s) {
      ++a.matched;
      dts.push_back(best);
    }
  }
  a.median_dt = testing::quantile(dts, 0.5);
  a.max_dt = dts.empty() ? NAN : *std::max_element(dts.begin(), dts.end());
  // RPM cycles (Z to Z) that hold any flagged sample: the RPM itself calls them irregular.
  std::vector<double> z;
  for (const auto& mk : trace.marks)
    if (mk.kind == 'Z') z.push_back(mk.time_s);
  std::vector<bool> rpm_bad(z.size() + 1, false);
  auto interval = [&z](double t) {
    return static_cast<std::size_t>(std::upper_bound(z.begin(), z.end(), t) - z.begin());
  };
  for (std::size_t i = 0; i < sig.size(); ++i)
    if (sig.flags[i]) rpm_bad[interval(sig.time_s[i])] = true;
  std::vector<double> pe, pe_reg;
  for (std::size_t i = 0; i < sig.size(); ++i) {
    if (sig.flags[i]) continue;
    const double t = sig.time_s[i];
    const double p = phase_at(m, t, PhaseMethod::kLinear);
    if (!std::isfinite(p)) continue;
    const double e = testing::phase_distance(p, trace.signal.device_phase[i] / (2 * kPi));
    pe.push_back(e);
    const int c = cycle_at(m, t);
    const std::size_t k = interval(t);
    if (c >= 0 && m.cycles[c].flags == 0 && k > 0 && k < z.size() && !rpm_bad[k]) pe_reg.push_back(e);
  }
  a.phase_median = testing::quantile(pe, 0.5);
  a.phase_p95 = testing::quantile(pe, 0.95);
  a.regular_median = testing::quantile(pe_reg, 0.5);
  a.regular_p95 = testing::quantile(pe_reg, 0.95);
  a.regular_samples = pe_reg.size();
  std::printf(
      "%s: sign %d, %zu/%zu Z marks matched, |dt| median %.3f s max %.3f s, phase error (valid samples) "
      "median %.4f p95 %.4f, (regular cycles, %zu samples) median %.4f p95 %.4f, quality %.2f, "
      "period %.2f s, %zu cycles\n",
      file.c_str(), a.sign, a.matched, a.marks, a.median_dt, a.max_dt, a.phase_median, a.phase_p95, a.regular_samples,
      a.regular_median, a.regular_p95, m.quality, m.median_period_s, m.cycles.size());
  return a;
}

TEST(SortingRealVxp, SiroTraceAgreesWithRpmMarksAndPhase) {
  CT4D_REQUIRE_REAL_DATA();
  const auto a = compare(real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp"), 1.0);
  EXPECT_EQ(a.sign, -1);  // this site's amplitude falls on inhale: Z (phase 0) sits at its minima
  // 25 Z marks; the RPM splits two irregular breaths in two (Z marks with validflag -2
  // at 301.0 s and 315.8 s) that we see as one cycle each. Measured: 23/25 matched,
  // median 0.045 s, largest 0.49 s (the RPM marks in real time).
  EXPECT_EQ(a.marks, 25u);
  EXPECT_GE(a.matched, 23u);
  EXPECT_LT(a.max_dt, 0.6);
  EXPECT_LT(a.median_dt, 0.1);
  EXPECT_LT(a.phase_median, 0.02);
  EXPECT_LT(a.phase_p95, 0.2);  // all valid samples, the RPM's split breaths included
  // Measured: median 0.011, p95 0.051 over 1093 samples.
  EXPECT_GT(a.regular_samples, 1000u);
  EXPECT_LT(a.regular_median, 0.015);
  EXPECT_LT(a.regular_p95, 0.06);
}

TEST(SortingRealVxp, PlastimatchSineAgreesExactly) {
  CT4D_REQUIRE_REAL_DATA();
  const auto a = compare(real_data::file("vxp/plastimatch_sine_SYNTHETIC.vxp"), 0.5);
  EXPECT_EQ(a.sign, -1);
  EXPECT_EQ(a.matched, a.marks);
  EXPECT_LT(a.max_dt, 0.03);
  EXPECT_LT(a.phase_p95, 0.01);
}

TEST(SortingRealVxp, SyncThroughTtlinWindow) {
  CT4D_REQUIRE_REAL_DATA();
  const auto trace = ingest::read_rpm(real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp"));
  std::vector<double> proj;  // 600 views over the 104.59 s window
  for (int i = 0; i < 600; ++i) proj.push_back(i * 104.59 / 599);
  const auto r = sync_rpm(trace.signal.time_s, trace.ttlin, proj, {}, NAN, 0.5);
  EXPECT_EQ(r.method, "ttlin");
  // ttlin is low from 227.774 s; 332.364 s is the first sample back at 1, so the last
  // low sample is one 40 ms sample earlier.
  EXPECT_NEAR(r.window_start_s, 227.774, 1e-6);
  EXPECT_NEAR(r.window_end_s, 332.323, 1e-6);
  EXPECT_NEAR(r.offset_s, 227.774, 1e-6);
  EXPECT_LT(r.disagreement_s, 0.045);
  EXPECT_TRUE(r.ok);
}

}  // namespace
}  // namespace ct4d::sorting
