// Sorting on the breathing phantom: the RPM-like trace and the body-area surrogate from
// projections of the thorax at each view's own breathing state, against the truth.

#include <unistd.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>

#include "ct4d/phantom/model.hpp"
#include "ct4d/sorting.hpp"
#include "synthetic.hpp"

namespace ct4d::sorting {
namespace {


struct Case {
  std::string name;
  phantom::BreathingParams breathing;
  phantom::ThoraxParams thorax;
  double scan_s = 60;
  int views = 360;
};

std::vector<Case> cases() {
  std::vector<Case> c;
  c.push_back({"regular", {}, {}});
  Case irr{"irregular", {}, {}};
  irr.breathing.period_min_s = 3;
  irr.breathing.period_max_s = 6;
  irr.breathing.amplitude_variation = 0.3;
  irr.breathing.drift_per_s = 0.003;
  irr.breathing.deep_breath_at_s = {15};
  irr.breathing.pause_at_s = {35};
  c.push_back(irr);
  Case lm{"large-motion", {}, {}};
  lm.thorax.motion.diaphragm_si_mm = 30;
  lm.thorax.motion.chest_wall_ap_mm = 5;
  c.push_back(lm);
  Case tr{"truncation", {}, {}};
  tr.thorax.lateral_scale = 1.4;
  c.push_back(tr);
  return c;
}

struct Errors {
  double median = 1, p95 = 1;
  std::size_t n = 0;
};

// Phase error over the views in regular cycles (the truth's own irregular flag).
Errors errors(const std::vector<double>& ours, const std::vector<phantom::BreathingState>& truth) {
  std::vector<double> e;
  for (std::size_t i = 0; i < ours.size(); ++i) {
    if (truth[i].irregular) continue;
    e.push_back(std::isfinite(ours[i]) ? testing::phase_distance(ours[i], truth[i].phase) : 0.5);
  }
  return {testing::quantile(e, 0.5), testing::quantile(e, 0.95), e.size()};
}

class SortingPhantom : public ::testing::TestWithParam<int> {};

TEST_P(SortingPhantom, RpmAndBodyAreaPhaseAgainstTruth) {
  const Case c = cases()[GetParam()];
  const double lead = 20, tail = 10;
  phantom::BreathingParams bp = c.breathing;
  // Trace clock: 0 = first RPM sample, scan starts at `lead`.
  for (auto& t : bp.deep_breath_at_s) t += lead;
  for (auto& t : bp.pause_at_s) t += lead;
  const phantom::BreathingModel bm(bp, lead + c.scan_s + tail);
  // RPM-like trace at 30 Hz: block amplitude falls on inhale, 8 mm at s = 1, 0.05 mm noise.
  BreathingSignal rpm;
  std::mt19937 rng(5);
  std::normal_distribution<double> nz(0, 0.05);
  for (double t = 0; t < lead + c.scan_s + tail; t += 1.0 / 30) {
    const auto s = bm.at(t);
    rpm.time_s.push_back(t - lead);  // on the scan clock (sync is tested elsewhere)
    rpm.value.push_back(-8.0 * s.s + nz(rng));
    rpm.device_phase.push_back(2 * kPi * s.phase);
  }
  rpm.source = "rpm";
  // Views.
  // Views on the scan clock (t_trace = t_scan + lead), a small detector (96 x 48 pixels
  // of 4.2 mm: 403 x 202 mm), quantum noise of about 20000 photons per pixel in air.
  std::vector<phantom::BreathingState> states;
  ProjectionStack st;
  st.geometry.detector = DetectorGrid::centred(192, 144, 2.07, 2.07);
  for (int i = 0; i < c.views; ++i) {
    ViewGeometry g;
    g.gantry_angle_rad = -kPi + 2 * kPi * i / c.views;
    st.geometry.views.push_back(g);
    st.time_s.push_back(c.scan_s * i / (c.views - 1));
    states.push_back(bm.at(st.time_s.back() + lead));
  }
  st.allocate(0.f);
  phantom::project_4d(phantom::Thorax(c.thorax), states, st);
  std::mt19937 r2(3);
  std::normal_distribution<double> n2(0, 1);
  for (auto& v : st.data) v += static_cast<float>(n2(r2) * std::sqrt(std::exp(v) / 20000.0));
  std::vector<double> angles;
  for (const auto& v : st.geometry.views) angles.push_back(v.gantry_angle_rad);

  // RPM.
  const auto up = rpm_signal(rpm);
  const auto m_rpm = find_extrema(up);
  std::vector<double> ph_rpm;
  for (double t : st.time_s) ph_rpm.push_back(phase_at(m_rpm, t, PhaseMethod::kLinear));
  const auto e_rpm = errors(ph_rpm, states);

  // Body area from the projections.
  std::vector<double> raw;
  const auto body = body_area_signal(st, BodyAreaOptions{}, &raw);
  const auto m_body = find_extrema(body);
  if (const char* d = std::getenv("CT4D_SORT_DUMP")) {
    FILE* f = std::fopen((std::string(d) + "/" + c.name + ".csv").c_str(), "w");
    std::vector<double> ro, rl;
    BodyAreaOptions oo, ol;
    oo.region = BodyRegion::kOutline;
    ol.region = BodyRegion::kLung;
    const auto so = body_area_signal(st, oo, &ro), sl = body_area_signal(st, ol, &rl);
    for (std::size_t i = 0; i < raw.size(); ++i)
      std::fprintf(f, "%g,%g,%g,%g,%g,%g,%g\n", st.time_s[i], angles[i], ro[i], so.value[i], rl[i], sl.value[i],
                   states[i].s);
    std::fclose(f);
  }
  std::vector<double> ph_body;
  for (double t : st.time_s) ph_body.push_back(phase_at(m_body, t, PhaseMethod::kLinear));
  if (const char* d = std::getenv("CT4D_SORT_DUMP")) {
    FILE* f = std::fopen((std::string(d) + "/" + c.name + ".raw").c_str(), "wb");
    std::fwrite(st.data.data(), sizeof(float), st.data.size(), f);
    std::fclose(f);
    f = std::fopen((std::string(d) + "/" + c.name + "_truth.csv").c_str(), "w");
    for (std::size_t i = 0; i < states.size(); ++i)
      std::fprintf(f, "%g,%g,%g,%g,%d,%g\n", st.time_s[i], angles[i], states[i].s, states[i].phase,
                   states[i].irregular ? 1 : 0, ph_body[i]);
    std::fclose(f);
  }
  const auto e_body = errors(ph_body, states);

  // Shroud as cross-check.
  const auto shroud = amsterdam_shroud_signal(st);
  const auto m_shroud = find_extrema(shroud);
  std::vector<double> ph_shroud;
  for (double t : st.time_s) ph_shroud.push_back(phase_at(m_shroud, t, PhaseMethod::kLinear));
  const auto e_shroud = errors(ph_shroud, states);
  std::printf("%s: shroud phase error median %.4f p95 %.4f (q %.2f)\n", c.name.c_str(), e_shroud.median, e_shroud.p95,
              m_shroud.quality);
  const double r_body_rpm = signal_correlation(body, up, 8.0);
  const double r_shroud_rpm = signal_correlation(shroud, up, 8.0);
  std::printf(
      "%s: rpm phase error median %.4f p95 %.4f (q %.2f); body-area median %.4f p95 %.4f (q %.2f); "
      "r(body,rpm) %.3f r(shroud,rpm) %.3f, %zu views\n",
      c.name.c_str(), e_rpm.median, e_rpm.p95, m_rpm.quality, e_body.median, e_body.p95, m_body.quality, r_body_rpm,
      r_shroud_rpm, e_rpm.n);
  // The RPM trace meets the contract on every case, over every view.
  EXPECT_LE(e_rpm.median, 0.02);
  EXPECT_LE(e_rpm.p95, 0.05);
  EXPECT_GT(r_shroud_rpm, 0.4);  // the shroud is a cross-check (measured 0.46-0.85)
  // The body-area signal (attenuation per detector row, the default region) meets the
  // contract over EVERY view too, the first and last part cycles (phase extrapolated
  // through their end exhale) included, on every case: the rows the diaphragm crosses
  // change at every angle, and the lungs stay on the detector when the body is wider
  // than the field. Measured all-view median 0.004-0.012, p95 0.017-0.038.
  EXPECT_LE(e_body.median, 0.02) << c.name;
  EXPECT_LE(e_body.p95, 0.05) << c.name;
  EXPECT_GT(r_body_rpm, 0.95) << c.name;
  EXPECT_GT(m_body.quality, 0.7) << c.name;

  // Bins' mean true states are ordered (falling from end inhale to end exhale, then
  // rising), for the RPM and for the body-area sorting; the body-area phase meets the
  // contract over the views that get a bin as well (irregular cycles and the
  // extrapolated ends get none).
  for (const BreathingModel* m : {&m_rpm, &m_body}) {
    const bool is_body = m == &m_body;
    BinOptions bo;
    bo.bin_policy = Policy::kIgnore;
    const auto r = is_body ? sort_views(*m, st.time_s, angles, body.value, body.flags, bo)
                           : sort_views(*m, st.time_s, angles, {}, {}, bo);
    std::vector<double> sum(10, 0), cnt(10, 0), eb;
    for (std::size_t i = 0; i < r.table.rows.size(); ++i)
      if (r.table.rows[i].bin >= 0) {
        sum[r.table.rows[i].bin] += states[i].s;
        cnt[r.table.rows[i].bin] += 1;
        if (!states[i].irregular) eb.push_back(testing::phase_distance(r.table.rows[i].phase, states[i].phase));
      }
    for (int b = 0; b < 10; ++b) sum[b] /= std::max(1.0, cnt[b]);
    for (int b = 0; b < 4; ++b) EXPECT_GT(sum[b], sum[b + 1]) << c.name << (is_body ? " body" : " rpm") << " bin " << b;
    for (int b = 5; b < 9; ++b) EXPECT_LT(sum[b], sum[b + 1]) << c.name << (is_body ? " body" : " rpm") << " bin " << b;
    if (is_body) {
      std::printf("%s: body-area over binned views: %zu of %zu, median %.4f p95 %.4f\n", c.name.c_str(), eb.size(),
                  r.table.rows.size(), testing::quantile(eb, 0.5), testing::quantile(eb, 0.95));
      EXPECT_LE(testing::quantile(eb, 0.5), 0.02) << c.name;
      EXPECT_LE(testing::quantile(eb, 0.95), 0.05) << c.name;
      EXPECT_GE(eb.size(), r.table.rows.size() / 2) << c.name;
    }
    if (GetParam() == 1 && !is_body) write_sort_png(::testing::TempDir() + "/phantom_irregular_" + std::to_string(::getpid()) + ".png", up, *m, r);
  }
  if (c.name == "regular" || c.name == "truncation") {
    // The seed's outline count stays available: over the views it bins it meets the
    // contract on the regular case (measured median 0.006, p95 0.025); it loses the
    // truncated views (flagged tracking lost). Auto keeps the best quality, here the rows.
    BodyAreaOptions oo;
    oo.region = BodyRegion::kOutline;
    const auto so = body_area_signal(st, oo);
    std::size_t lost = 0;
    for (auto f : so.flags) lost += (f & kSignalTrackingLost) ? 1 : 0;
    if (c.name == "truncation") {
      EXPECT_GT(lost, so.size() / 4) << "truncated views must be flagged";
    } else {
      EXPECT_EQ(so.unit, "pixels (outline)");
      EXPECT_EQ(lost, 0u);
      const auto mo = find_extrema(so);
      BinOptions bo;
      bo.bin_policy = Policy::kIgnore;
      const auto r = sort_views(mo, st.time_s, angles, so.value, so.flags, bo);
      std::vector<double> eo;
      for (std::size_t i = 0; i < r.table.rows.size(); ++i)
        if (r.table.rows[i].bin >= 0 && !states[i].irregular)
          eo.push_back(testing::phase_distance(r.table.rows[i].phase, states[i].phase));
      std::printf("%s: outline over %zu binned views: median %.4f p95 %.4f\n", c.name.c_str(), eo.size(),
                  testing::quantile(eo, 0.5), testing::quantile(eo, 0.95));
      EXPECT_LE(testing::quantile(eo, 0.5), 0.02);
      EXPECT_LE(testing::quantile(eo, 0.95), 0.05);
      BodyAreaOptions ao;
      ao.region = BodyRegion::kAuto;
      EXPECT_EQ(body_area_signal(st, ao).unit, body.unit);
    }
  }
  {
    // Amplitude binning by the RPM: exhale bins 0..4 from high to low state, inhale bins
    // 5..9 from low to high; the mean true state follows.
    BinOptions bo;
    bo.bin_policy = Policy::kIgnore;
    bo.mode = BinMode::kAmplitude;
    const auto r = sort_views(m_rpm, st.time_s, angles, {}, {}, bo);
    std::vector<double> sum(10, 0), cnt(10, 0);
    for (std::size_t i = 0; i < r.table.rows.size(); ++i)
      if (r.table.rows[i].bin >= 0) {
        sum[r.table.rows[i].bin] += states[i].s;
        cnt[r.table.rows[i].bin] += 1;
      }
    for (int b = 0; b < 10; ++b) sum[b] = cnt[b] > 0 ? sum[b] / cnt[b] : NAN;
    for (int b = 0; b < 4; ++b)
      if (cnt[b] > 0 && cnt[b + 1] > 0) EXPECT_GT(sum[b], sum[b + 1]) << c.name << " amplitude bin " << b;
    for (int b = 5; b < 9; ++b)
      if (cnt[b] > 0 && cnt[b + 1] > 0) EXPECT_LT(sum[b], sum[b + 1]) << c.name << " amplitude bin " << b;
    EXPECT_GT(cnt[0] + cnt[4] + cnt[5] + cnt[9], 0);
  }
  if (const char* d = std::getenv("CT4D_SORT_DUMP")) {
    BinOptions bo;
    bo.bin_policy = Policy::kIgnore;
    write_sort_png(std::string(d) + "/body_" + c.name + ".png", body, m_body,
                   sort_views(m_body, st.time_s, angles, body.value, body.flags, bo));
  }
}

INSTANTIATE_TEST_SUITE_P(Cases, SortingPhantom, ::testing::Values(0, 1, 2, 3));

}  // namespace
}  // namespace ct4d::sorting
