// Sorting on synthetic traces with a known phase: peaks, phase, bins, coverage, outputs.

#include <unistd.h>
#include "synthetic.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/sorting.hpp"

namespace ct4d::sorting {
namespace {

using testing::make_synth;
using testing::phase_distance;
using testing::quantile;
using testing::SynthOptions;


struct Err {
  double median, p95;
};

// Phase error over samples in regular cycles, away from the trace ends.
Err phase_error(const testing::Synth& s, const BreathingModel& m, PhaseMethod method) {
  std::vector<double> e;
  const double t_end = s.signal.time_s.back();
  for (std::size_t i = 0; i < s.signal.size(); i += 3) {
    const double t = s.signal.time_s[i];
    if (s.irregular[i] || t < 5 || t > t_end - 5) continue;
    const double p = phase_at(m, t, method);
    if (!std::isfinite(p)) {
      e.push_back(0.5);
      continue;
    }
    e.push_back(phase_distance(p, s.phase[i]));
  }
  return {quantile(e, 0.5), quantile(e, 0.95)};
}

TEST(SortingExtrema, CleanCos4PeaksMatchTruth) {
  SynthOptions o;
  const auto s = make_synth(o);
  const auto m = find_extrema(s.signal);
  // Every true peak inside (2 s, end - 2 s) is found within 0.1 s.
  int matched = 0, expected = 0;
  for (double c : s.cycle_start) {
    if (c < 2 || c > o.duration_s - 2) continue;
    ++expected;
    for (const auto& e : m.extrema)
      if (e.peak && std::abs(e.time_s - c) < 0.1) {
        ++matched;
        break;
      }
  }
  EXPECT_EQ(matched, expected);
  EXPECT_NEAR(m.median_period_s, 4.0, 0.25);
  EXPECT_GT(m.quality, 0.9);
  const auto err = phase_error(s, m, PhaseMethod::kLinear);
  EXPECT_LT(err.median, 0.01);
  EXPECT_LT(err.p95, 0.02);
}

TEST(SortingExtrema, NoiseDriftAndIrregularCycles) {
  SynthOptions o;
  o.noise_sd = 0.05;
  o.drift_per_s = 0.01;  // 1.2 amplitudes over the trace
  o.deep_breath_at_s = 40;
  o.pause_at_s = 80;
  o.n = 3;
  const auto s = make_synth(o);
  const auto m = find_extrema(s.signal);
  const auto err = phase_error(s, m, PhaseMethod::kLinear);
  EXPECT_LT(err.median, 0.02);
  EXPECT_LT(err.p95, 0.05);
  // The local phase pins end exhale, which a flat cos^6 valley under noise places
  // less well; the truth here is linear between peaks, so it is looser by design.
  const auto err_local = phase_error(s, m, PhaseMethod::kLocal);
  EXPECT_LT(err_local.median, 0.04);
  EXPECT_LT(err_local.p95, 0.12);
  // The deep breath and the pause are told apart (and kept: their views are data);
  // few cycles are irregular.
  bool deep = false, pause = false;
  int flagged = 0;
  for (const auto& c : m.cycles) {
    if (c.flags) ++flagged;
    if (c.kind == Cycle::kDeep && c.start_s <= 40.5 && c.end_s >= 39.5) deep = true;
    if (c.kind == Cycle::kPause && c.start_s <= 80.5 && c.end_s >= 79.5) {
      pause = true;
      EXPECT_GT(c.hold_end_s - c.hold_start_s, 3.5);  // the 5 s pause, less the flanks' timing
      EXPECT_EQ(c.flags, 0u);
    }
  }
  EXPECT_TRUE(deep);
  EXPECT_TRUE(pause);
  EXPECT_LE(flagged, 3);
  EXPECT_GT(m.quality, 0.5);
}

TEST(SortingExtrema, HeavyNoiseStillWithinContract) {
  SynthOptions o;
  o.noise_sd = 0.15;
  o.n = 1;
  o.seed = 11;
  const auto s = make_synth(o);
  const auto m = find_extrema(s.signal);
  const auto err = phase_error(s, m, PhaseMethod::kLinear);
  EXPECT_LT(err.median, 0.02);
  EXPECT_LT(err.p95, 0.05);
}

TEST(SortingExtrema, GapsSplitSegmentsAndPhaseNeverCrossesThem) {
  SynthOptions o;
  o.dt_s = 0.2;
  const auto full = make_synth(o);
  BreathingSignal cut;
  std::vector<double> truth;
  for (std::size_t i = 0; i < full.signal.size(); ++i) {
    const double t = full.signal.time_s[i];
    if (std::fmod(t, 20.0) < 12.0) {  // 12 s on, 8 s gap: cine-like couch positions
      cut.time_s.push_back(t);
      cut.value.push_back(full.signal.value[i]);
      truth.push_back(full.phase[i]);
    }
  }
  const auto m = find_extrema(cut);
  EXPECT_EQ(m.segment_start_s.size(), 6u);
  EXPECT_TRUE(std::isnan(phase_at(m, 15.0, PhaseMethod::kLinear)));
  std::vector<double> e;
  for (std::size_t i = 0; i < cut.size(); ++i)
    e.push_back(phase_distance(phase_at(m, cut.time_s[i], PhaseMethod::kLinear), truth[i]));
  EXPECT_LT(quantile(e, 0.5), 0.02);
  EXPECT_LT(quantile(e, 0.95), 0.06);  // extrapolated ends included
}

TEST(SortingExtrema, RejectsBadInput) {
  BreathingSignal s;
  s.time_s = {0, 1, 2};
  s.value = {0, 1, 0};
  EXPECT_THROW(find_extrema(s), InvalidArgument);
  s.value = {0, 1};
  EXPECT_THROW(find_extrema(s), InvalidArgument);
}

TEST(SortingExtrema, NonFiniteSamplesAreSkipped) {
  SynthOptions o;
  auto s = make_synth(o);
  for (std::size_t i = 100; i < s.signal.size(); i += 97) s.signal.value[i] = NAN;
  const auto m = find_extrema(s.signal);
  const auto err = phase_error(s, m, PhaseMethod::kLinear);
  EXPECT_LT(err.median, 0.01);
  for (double d : m.detrended) EXPECT_FALSE(std::isinf(d));
}

TEST(SortingBins, PhaseAndAmplitudeBins) {
  EXPECT_EQ(phase_bin(0.0, 10), 0);
  EXPECT_EQ(phase_bin(0.999, 10), 9);
  EXPECT_EQ(phase_bin(0.25, 4), 1);
  EXPECT_EQ(phase_bin(NAN, 10), -1);
  // Amplitude: exhale bins 0..4 from high to low, inhale 5..9 from low to high.
  EXPECT_EQ(amplitude_bin(1.0, false, 10), 0);
  EXPECT_EQ(amplitude_bin(0.05, false, 10), 4);
  EXPECT_EQ(amplitude_bin(0.05, true, 10), 5);
  EXPECT_EQ(amplitude_bin(0.95, true, 10), 9);
}

TEST(SortingBins, CoverageFullAndShortScans) {
  std::vector<double> all;
  for (int i = 0; i < 360; ++i) all.push_back(i * kPi / 180);
  const auto full = scan_arc(all);
  EXPECT_TRUE(full.full);
  double cov, gap;
  angular_coverage({0.0, kPi / 2, kPi, 1.5 * kPi}, full, &cov, &gap);
  EXPECT_NEAR(gap, kPi / 2, 1e-9);
  EXPECT_NEAR(cov, 1.5 * kPi, 1e-9);
  // A 200 degree scan from 100 to 300 degrees: the scan's own ends count.
  std::vector<double> part;
  for (int i = 100; i <= 300; ++i) part.push_back(i * kPi / 180);
  const auto arc = scan_arc(part);
  EXPECT_FALSE(arc.full);
  EXPECT_NEAR(arc.arc_rad, 200 * kPi / 180, 1e-9);
  angular_coverage({150 * kPi / 180, 200 * kPi / 180}, arc, &cov, &gap);
  EXPECT_NEAR(cov, 50 * kPi / 180, 1e-9);
  EXPECT_NEAR(gap, 100 * kPi / 180, 1e-9);  // 200..300
}

// A 60 s, 360 degree scan at 10 views/s on a synthetic trace.
struct Scan {
  std::vector<double> t, a;
};
Scan make_scan(double duration = 60, double rate = 10) {
  Scan s;
  for (int i = 0; i < duration * rate; ++i) {
    s.t.push_back(5 + i / rate);
    s.a.push_back(2 * kPi * i / (duration * rate));
  }
  return s;
}

TEST(SortingBins, SortViewsPhaseModeOrderedStatesAndCoverage) {
  SynthOptions o;
  o.noise_sd = 0.03;
  o.deep_breath_at_s = 30;
  const auto syn = make_synth(o);
  const auto m = find_extrema(syn.signal);
  const auto scan = make_scan();
  BinOptions bo;
  bo.max_gap_rad = 80 * kPi / 180;  // the deep breath removes two cycles: about 72 degrees
  const auto r = sort_views(m, scan.t, scan.a, {}, {}, bo);
  ASSERT_EQ(r.table.rows.size(), scan.t.size());
  ASSERT_EQ(r.bin_reports.size(), 10u);
  // Only the views of the deep breath above every normal end inhale are excluded.
  EXPECT_GT(r.excluded_views, 3);
  EXPECT_LT(r.excluded_views, 40);
  for (const auto& row : r.table.rows) {
    const int c = cycle_at(m, row.time_s);
    if (row.bin < 0) {
      ASSERT_GE(c, 0) << row.time_s;
      EXPECT_EQ(m.cycles[static_cast<std::size_t>(c)].kind, Cycle::kDeep) << row.time_s;
      EXPECT_TRUE(row.flags & kSignalExcluded);
      EXPECT_TRUE(row.flags & kSignalIrregular);
      EXPECT_GE(row.amplitude, 1.0);
    }
  }
  // Mean true state per bin: decreasing from bin 0 to mid, then increasing.
  std::vector<double> sum(10, 0), cnt(10, 0);
  for (const auto& row : r.table.rows) {
    if (row.bin < 0) continue;
    const std::size_t i = static_cast<std::size_t>(std::lround(row.time_s / o.dt_s));
    sum[row.bin] += std::pow(std::cos(kPi * syn.phase[i]), 4);
    cnt[row.bin] += 1;
  }
  for (int b = 0; b < 10; ++b) sum[b] /= std::max(1.0, cnt[b]);
  for (int b = 0; b < 4; ++b) EXPECT_GT(sum[b], sum[b + 1]) << b;
  for (int b = 5; b < 9; ++b) EXPECT_LT(sum[b], sum[b + 1]) << b;
  for (const auto& br : r.bin_reports) {
    EXPECT_GT(br.views, 35);
    EXPECT_LT(br.largest_gap_rad, 80 * kPi / 180);
    EXPECT_GT(br.coverage_rad, 270 * kPi / 180);
    EXPECT_TRUE(br.usable) << br.problem;
    EXPECT_NEAR(br.mean_phase, (br.bin + 0.5) / 10, 0.03);
  }
}

TEST(SortingBins, EachBinReportsItsDroppedViewsAndWhy) {
  SynthOptions o;
  o.noise_sd = 0.03;
  o.deep_breath_at_s = 30;
  const auto syn = make_synth(o);
  const auto m = find_extrema(syn.signal);
  const auto scan = make_scan();
  // The RPM lost tracking for 2 s at t = 60.
  std::vector<std::uint32_t> flags(scan.t.size(), 0u);
  for (std::size_t i = 0; i < scan.t.size(); ++i)
    if (scan.t[i] >= 60 && scan.t[i] < 62) flags[i] = kSignalTrackingLost;
  BinOptions bo;
  bo.max_gap_rad = 80 * kPi / 180;
  const auto r = sort_views(m, scan.t, scan.a, {}, flags, bo);
  std::int64_t kept = 0, dropped = 0, lost = 0, irregular = 0;
  for (const auto& br : r.bin_reports) {
    kept += br.views;
    dropped += br.dropped_views();
    for (const auto& [why, n] : br.dropped) {
      EXPECT_TRUE(why == "tracking lost" || why == "irregular cycle" || why == "extrapolated" ||
                  why == "deep breath beyond the normal range")
          << why;
      if (why == "tracking lost") lost += n;
      if (why == "deep breath beyond the normal range") irregular += n;
    }
  }
  EXPECT_EQ(kept + dropped + r.unphased_views, static_cast<std::int64_t>(scan.t.size()));
  EXPECT_EQ(dropped + r.unphased_views, r.excluded_views);
  std::int64_t in_loss = 0;
  for (double t : scan.t) in_loss += t >= 60 && t < 62;
  EXPECT_EQ(lost, in_loss);
  EXPECT_GT(irregular, 3);  // the top of the deep breath
  // Nothing else is dropped: the tracking loss costs its own views, not its cycle.
  EXPECT_EQ(r.excluded_views, lost + irregular);
  const std::string json = summary_json(m, r, nullptr, {});
  EXPECT_NE(json.find("\"dropped_by_reason\": {"), std::string::npos);
  EXPECT_NE(json.find("\"tracking lost\": "), std::string::npos);
}

TEST(SortingBins, AnEndExhalePauseBelongsToTheEndExhaleBin) {
  SynthOptions o;
  o.noise_sd = 0.02;
  o.pause_at_s = 40;  // a 5 s hold at end exhale inside the scan (5..65 s)
  const auto syn = make_synth(o);
  const auto m = find_extrema(syn.signal);
  const auto scan = make_scan();
  const auto r = sort_views(m, scan.t, scan.a, {}, {}, BinOptions{});
  EXPECT_EQ(r.excluded_views, 0);
  const int exhale_bin = phase_bin(m.exhale_fraction, 10);
  int held = 0;
  for (const auto& row : r.table.rows) {
    const std::size_t i = static_cast<std::size_t>(std::lround(row.time_s / o.dt_s));
    // The truth holds at end exhale: its value sits at the valley for the whole pause.
    const int c = cycle_at(m, row.time_s);
    if (c < 0 || m.cycles[static_cast<std::size_t>(c)].kind != Cycle::kPause) continue;
    const auto& cy = m.cycles[static_cast<std::size_t>(c)];
    if (row.time_s < cy.hold_start_s || row.time_s > cy.hold_end_s) continue;
    ++held;
    EXPECT_EQ(row.bin, exhale_bin) << row.time_s;
    EXPECT_LT(syn.signal.value[i], 0.1) << row.time_s;
  }
  EXPECT_GT(held, 30);  // about 4 s of the pause at 10 views/s
}

TEST(SortingBins, ATrackingLossCostsItsOwnViewsWhenTheDevicePhaseTimesTheBreath) {
  SynthOptions o;
  o.noise_sd = 0.02;
  auto syn = make_synth(o);
  double peak = 0;
  for (double t0 : syn.cycle_start)
    if (t0 > 40) {
      peak = t0;
      break;
    }
  BreathingSignal& sig = syn.signal;
  sig.flags.assign(sig.size(), 0u);
  for (std::size_t i = 0; i < sig.size(); ++i) {
    sig.device_phase.push_back(2 * kPi * std::fmod(syn.phase[i], 1.0));
    if (sig.time_s[i] >= peak - 0.5 && sig.time_s[i] < peak + 1.0) sig.flags[i] = kSignalTrackingLost;
  }
  const auto m = find_extrema(sig);
  bool timing = false;
  for (const auto& c : m.cycles) timing |= c.timing_lost_only;
  EXPECT_TRUE(timing) << "the loss covers the end inhale at " << peak << " s";
  const auto scan = make_scan();
  const auto flags = flags_at(sig, scan.t);
  std::int64_t in_loss = 0;
  for (auto f : flags) in_loss += (f & kSignalTrackingLost) ? 1 : 0;
  EXPECT_GT(in_loss, 10);
  BinOptions device;
  device.phase_method = PhaseMethod::kDevice;
  const auto rd = sort_views(m, scan.t, scan.a, {}, flags, device);
  EXPECT_EQ(rd.excluded_views, in_loss);
  for (const auto& row : rd.table.rows)
    if (row.bin >= 0) {
      const std::size_t i = static_cast<std::size_t>(std::lround(row.time_s / o.dt_s));
      EXPECT_LT(phase_distance(row.phase, std::fmod(syn.phase[i], 1.0)), 0.01) << row.time_s;
    }
  // A phase timed by the extrema loses the cycles whose end inhale went with the loss.
  const auto rl = sort_views(m, scan.t, scan.a, {}, flags, BinOptions{});
  EXPECT_GT(rl.excluded_views, in_loss + 20);
}

TEST(SortingBins, AmplitudeModeKeepsInhaleAndExhaleApart) {
  SynthOptions o;
  o.n = 1;
  const auto syn = make_synth(o);
  const auto m = find_extrema(syn.signal);
  const auto scan = make_scan();
  BinOptions bo;
  bo.mode = BinMode::kAmplitude;
  const auto r = sort_views(m, scan.t, scan.a, {}, {}, bo);
  for (const auto& row : r.table.rows) {
    if (row.bin < 0) continue;
    const std::size_t i = static_cast<std::size_t>(std::lround(row.time_s / o.dt_s));
    const bool exhaling = std::fmod(syn.phase[i], 1.0) < 0.5;
    const double ph = std::fmod(syn.phase[i], 1.0);
    if (std::abs(ph - 0.5) > 0.04 && ph > 0.04 && ph < 0.96) EXPECT_EQ(row.bin < 5, exhaling) << row.time_s;
  }
  EXPECT_THROW(
      {
        bo.bins = 9;
        sort_views(m, scan.t, scan.a, {}, {}, bo);
      },
      ConfigError);
}

TEST(SortingBins, PolicyTurnsPoorBinsIntoErrors) {
  SynthOptions o;
  const auto syn = make_synth(o);
  const auto m = find_extrema(syn.signal);
  const auto scan = make_scan(20, 3);  // 60 views over 20 s: too few per bin
  BinOptions bo;
  const auto r = sort_views(m, scan.t, scan.a, {}, {}, bo);
  EXPECT_FALSE(r.warnings.empty());
  EXPECT_FALSE(r.bin_reports[0].usable);
  bo.bin_policy = Policy::kError;
  EXPECT_THROW(sort_views(m, scan.t, scan.a, {}, {}, bo), InputError);
}

TEST(SortingSignals, RpmSignFromDevicePhase) {
  BreathingSignal s;
  for (int i = 0; i < 400; ++i) {
    const double ph = std::fmod(i * 0.05, 2 * kPi);
    s.time_s.push_back(i * 0.04);
    s.device_phase.push_back(ph);
    s.value.push_back(-std::cos(ph));  // end inhale (phase 0) at low amplitude
  }
  double agree = 0;
  EXPECT_EQ(rpm_inhale_sign(s, &agree), -1);
  EXPECT_GT(agree, 0.99);
  const auto up = rpm_signal(s);
  EXPECT_NEAR(up.value[0], 1.0, 1e-12);
}

TEST(SortingSignals, TtlinSyncAndDisagreement) {
  std::vector<double> t;
  std::vector<int> ttl;
  for (int i = 0; i < 1000; ++i) {
    t.push_back(100 + i * 0.04);
    ttl.push_back(i >= 200 && i <= 700 ? 0 : 1);
  }
  std::vector<double> proj;
  for (int i = 0; i <= 200; ++i) proj.push_back(i * 0.1);  // 20 s
  const auto r = sync_rpm(t, ttl, proj, {}, NAN, 0.5);
  EXPECT_EQ(r.method, "ttlin");
  EXPECT_NEAR(r.offset_s, 108.0, 1e-9);
  EXPECT_NEAR(r.disagreement_s, 0.0, 1e-9);
  EXPECT_TRUE(r.ok);
  std::vector<double> proj2 = proj;
  for (auto& x : proj2) x *= 1.1;  // 22 s of projections in a 20 s window
  EXPECT_FALSE(sync_rpm(t, ttl, proj2, {}, NAN, 0.5).ok);
  std::vector<double> tags;
  for (double p : proj) tags.push_back(p + 108.2);
  const auto rt = sync_rpm(t, ttl, proj, tags, NAN, 0.5);
  EXPECT_EQ(rt.method, "time-tags");
  EXPECT_NEAR(rt.offset_s, 108.2, 1e-9);
  // Tags (ingest's sync) are checked against the x-ray window too: 22 s of projections
  // in a 20 s window is a 2 s disagreement whatever the tags say.
  std::vector<double> tags2;
  for (double p : proj2) tags2.push_back(p + 108.0);
  const auto rt2 = sync_rpm(t, ttl, proj2, tags2, NAN, 0.2);
  EXPECT_NEAR(rt2.disagreement_s, 2.0, 1e-6);
  EXPECT_FALSE(rt2.ok);
  std::vector<int> none(t.size(), 1);
  EXPECT_THROW(sync_rpm(t, none, proj, {}, NAN), InputError);
}

TEST(SortingSignals, FlagsAtViewTimes) {
  BreathingSignal s;
  s.time_s = {0, 1, 2, 3};
  s.value = {0, 0, 0, 0};
  s.flags = {0, kSignalTrackingLost, 0, 0};
  const auto f = flags_at(s, {0.5, 1.5, 2.5, 5.0});
  EXPECT_EQ(f[0], kSignalTrackingLost);
  EXPECT_EQ(f[1], kSignalTrackingLost);
  EXPECT_EQ(f[2], 0u);
  EXPECT_EQ(f[3], kSignalGap);
}

TEST(SortingSignals, AngleTrendRemoval) {
  std::vector<double> v, a, breath;
  for (int i = 0; i < 600; ++i) {
    const double ang = 2 * kPi * i / 600.0, t = i * 0.1;
    a.push_back(ang);
    breath.push_back(std::sin(2 * kPi * t / 4.0));
    v.push_back(1000 + 300 * std::cos(2 * ang) + 80 * std::sin(ang) + 50 * breath.back());
  }
  const auto r = remove_angle_trend(v, a, 4);
  double err = 0;
  for (std::size_t i = 0; i < r.size(); ++i) err = std::max(err, std::abs(r[i] - 50 * breath[i]));
  EXPECT_LT(err, 2.0);  // of a 50-unit breathing swing beside a 300-unit angle trend
}

TEST(SortingOutput, CsvRoundTripAndPng) {
  SynthOptions o;
  o.deep_breath_at_s = 30;
  const auto syn = make_synth(o);
  const auto m = find_extrema(syn.signal);
  const auto scan = make_scan();
  const auto r = sort_views(m, scan.t, scan.a, {}, {}, BinOptions{});
  const std::string csv = ::testing::TempDir() + "/phases_" + std::to_string(::getpid()) + ".csv";
  write_phase_csv(csv, r.table);
  const auto back = read_phase_csv(csv);
  ASSERT_EQ(back.rows.size(), r.table.rows.size());
  for (std::size_t i = 0; i < back.rows.size(); i += 37) {
    EXPECT_EQ(back.rows[i].bin, r.table.rows[i].bin);
    EXPECT_NEAR(back.rows[i].phase, r.table.rows[i].phase, 1e-5);
    EXPECT_NEAR(back.rows[i].angle_rad, r.table.rows[i].angle_rad, 1e-6);
    EXPECT_EQ(back.rows[i].flags, r.table.rows[i].flags);
  }
  const std::string png = ::testing::TempDir() + "/sort_" + std::to_string(::getpid()) + ".png";
  write_sort_png(png, syn.signal, m, r);
  std::ifstream f(png, std::ios::binary);
  char sig[8] = {};
  f.read(sig, 8);
  EXPECT_EQ(std::string(sig + 1, 3), "PNG");
  const auto js = summary_json(m, r, nullptr, {{"rpm/body-area", 0.97}});
  EXPECT_NE(js.find("\"bin_reports\""), std::string::npos);
  EXPECT_NE(js.find("\"rpm/body-area\": 0.9700"), std::string::npos);
  EXPECT_THROW(write_phase_csv("/nonexistent-dir/x.csv", r.table), OutputError);  // a write failure, not bad input
}

// A stack whose rows carry a diaphragm edge that moves with breathing, under an angle
// dependence of the body's width and a per-view common offset that jumps where a wide
// body starts to be cut by the detector edge (truncation), plus noise.
ProjectionStack diaphragm_stack(int views, double period_s, std::vector<double>* truth_s) {
  const int nu = 64, nv = 48;
  ProjectionStack st;
  st.geometry.detector = DetectorGrid::centred(nu, nv, 4.0, 4.0);
  std::uint32_t seed = 7;
  auto noise = [&seed]() {
    seed = seed * 1664525u + 1013904223u;
    return (static_cast<double>(seed >> 8) / 16777216.0 - 0.5) * 0.02;
  };
  for (int p = 0; p < views; ++p) {
    ViewGeometry g;
    g.gantry_angle_rad = -kPi + 2 * kPi * p / views;
    st.geometry.views.push_back(g);
    st.time_s.push_back(60.0 * p / views);
  }
  st.allocate(0.f);
  for (int p = 0; p < views; ++p) {
    const double a = st.geometry.views[p].gantry_angle_rad, t = st.time_s[p];
    const double c = std::cos(kPi * t / period_s);
    const double s = c * c;  // 1 at end inhale (t = 0, T, ...)
    truth_s->push_back(s);
    const double d = 20.0 - 6.0 * s;                     // the diaphragm row: inferior (lower row) on inhale
    const double half = 18 + 8 * std::abs(std::cos(a));  // body half width (columns)
    const double common = (std::abs(a) < 1.0 ? 0.4 : 0.0) + 0.1 * std::sin(a);
    float* v = st.view(p);
    for (int j = 0; j < nv; ++j)
      for (int i = 0; i < nu; ++i) {
        double x = 0;
        if (std::abs(i - 31.5) < half) {
          const double liver = std::clamp(d - j, 0.0, 1.0);  // partial volume at the edge
          x = 1.0 + 2.0 * liver;
        }
        v[j * nu + i] = static_cast<float>(x + common + noise());
      }
  }
  return st;
}

TEST(SortingSignals, BodyAreaRowsFollowTheDiaphragmAtEveryAngle) {
  std::vector<double> truth;
  ProjectionStack st = diaphragm_stack(240, 4.0, &truth);
  // A dead row and a dead view.
  for (int p = 0; p < st.count(); ++p)
    for (int i = 0; i < st.nu(); ++i) st.view(p)[30 * st.nu() + i] = NAN;
  for (std::int64_t k = 0; k < st.nu() * st.nv(); ++k) st.view(100)[k] = NAN;
  std::vector<double> raw;
  const auto sig = body_area_signal(st, BodyAreaOptions{}, &raw);
  // The row-PCA signal is named for what it is; "body-area" is the outline's count.
  EXPECT_EQ(sig.source, "row-pca");
  {
    BodyAreaOptions oo;
    oo.region = BodyRegion::kOutline;
    EXPECT_EQ(body_area_signal(st, oo).source, "body-area");
  }
  ASSERT_EQ(sig.size(), truth.size());
  ASSERT_EQ(raw.size(), truth.size());
  EXPECT_EQ(sig.unit, "line integral x pixels (rows)");
  EXPECT_TRUE(sig.flags[100] & kSignalTrackingLost);
  EXPECT_FALSE(std::isfinite(sig.value[100]));
  std::size_t lost = 0;
  for (auto f : sig.flags) lost += (f & kSignalTrackingLost) ? 1 : 0;
  EXPECT_EQ(lost, 1u);  // the dead row is left out, not counted against every view
  // Larger when inhaled, at every angle: correlation with the truth per quarter turn.
  for (int q = 0; q < 4; ++q) {
    std::vector<double> a, b;
    for (int p = q * 60; p < (q + 1) * 60; ++p)
      if (std::isfinite(sig.value[p])) {
        a.push_back(sig.value[p]);
        b.push_back(truth[p]);
      }
    double ma = 0, mb = 0, sab = 0, saa = 0, sbb = 0;
    for (std::size_t i = 0; i < a.size(); ++i) {
      ma += a[i] / a.size();
      mb += b[i] / b.size();
    }
    for (std::size_t i = 0; i < a.size(); ++i) {
      sab += (a[i] - ma) * (b[i] - mb);
      saa += (a[i] - ma) * (a[i] - ma);
      sbb += (b[i] - mb) * (b[i] - mb);
    }
    EXPECT_GT(sab / std::sqrt(saa * sbb), 0.99) << "quarter " << q;
  }
  // Phase over every view against the truth (end inhale at t = 0, 4, 8 ... s).
  const auto m = find_extrema(sig);
  std::vector<double> e;
  for (std::size_t p = 0; p < truth.size(); ++p) {
    if (p == 100) continue;
    const double ph = phase_at(m, st.time_s[p], PhaseMethod::kLinear);
    const double tp = st.time_s[p] / 4.0 - std::floor(st.time_s[p] / 4.0);
    e.push_back(std::isfinite(ph) ? phase_distance(ph, tp) : 0.5);
  }
  EXPECT_LE(quantile(e, 0.5), 0.02);
  EXPECT_LE(quantile(e, 0.95), 0.05);
  // The seed's outline count cannot see this motion (the outline does not move): the
  // rows region is what sees it; auto keeps the rows here.
  BodyAreaOptions ao;
  ao.region = BodyRegion::kAuto;
  EXPECT_EQ(body_area_signal(st, ao).unit, sig.unit);
  // Every row dead: a typed error, not a silent zero.
  ProjectionStack dead = st;
  std::fill(dead.data.begin(), dead.data.end(), NAN);
  EXPECT_THROW(body_area_signal(dead), InvalidArgument);
}

// The whole sort from a trace: one sync (the ingest's, by per-view trace times) checked
// against the x-ray window and flagged in the result beyond the tolerance; the typed
// result and its summary say which signal sorted and how.
TEST(SortingRun, OneSyncFlaggedInTheResultAndTheSignalNamed) {
  SynthOptions o;
  o.duration_s = 120;
  const auto syn = make_synth(o);
  BreathingSignal trace = syn.signal;
  trace.source = "rpm";
  trace.unit = "mm";
  for (std::size_t i = 0; i < trace.size(); ++i) {
    trace.value[i] = -trace.value[i];  // RPM block falls on inhale
    trace.device_phase.push_back(2 * kPi * std::fmod(syn.phase[i], 1.0));
  }
  const auto scan = make_scan();  // 5..65 s on the trace clock
  auto inputs = [&](double window_extra_s) {
    SortInputs in;
    for (double t : scan.t) {
      in.view_time_s.push_back(t - 5.0);  // scan clock: first view at 0
      in.view_trace_time_s.push_back(t);
    }
    in.view_angle_rad = scan.a;
    in.rpm = trace;
    for (double t : trace.time_s) in.rpm_ttlin.push_back(t >= 5.0 && t <= scan.t.back() + window_extra_s ? 0 : 1);
    return in;
  };
  SortOptions opt;
  const SortRun good = sort_acquisition(inputs(0.0), opt);
  ASSERT_TRUE(good.sync.has_value());
  EXPECT_EQ(good.sync->method, "ingest");
  EXPECT_NEAR(good.sync->offset_s, 5.0, 1e-9);
  EXPECT_TRUE(good.sync->ok) << good.sync->disagreement_s;
  EXPECT_EQ(good.signal.source, "rpm");
  EXPECT_EQ(good.phase_method, "device");
  for (const auto& w : good.result.warnings) EXPECT_EQ(w.find("RPM sync"), std::string::npos) << w;
  const std::string js = summary_json(good);
  EXPECT_NE(js.find("\"signal\": \"rpm\""), std::string::npos);
  EXPECT_NE(js.find("\"phase_method\": \"device\""), std::string::npos);
  EXPECT_NE(js.find("\"signal_quality\": {\"rpm\": "), std::string::npos);
  // A window 0.5 s longer than the projections: beyond the default 0.2 s, flagged.
  const SortRun off = sort_acquisition(inputs(0.5), opt);
  EXPECT_FALSE(off.sync->ok);
  bool flagged = false;
  for (const auto& w : off.result.warnings) flagged |= w.find("RPM sync") != std::string::npos;
  EXPECT_TRUE(flagged);
  EXPECT_NE(summary_json(off).find("\"ok\": false"), std::string::npos);
  opt.sync_tolerance_s = 1.0;
  EXPECT_TRUE(sort_acquisition(inputs(0.5), opt).sync->ok);
  opt.signal = "row-pca";
  EXPECT_THROW(sort_acquisition(inputs(0.0), opt), InputError);  // no projections
  opt.signal = "auto";
  opt.phase_method = "linear";
  EXPECT_EQ(sort_acquisition(inputs(0.0), opt).phase_method, "linear");
}

}  // namespace
}  // namespace ct4d::sorting

namespace ct4d::sorting {
namespace {

/// The high-passed correlation by its definition, every sample against every other
/// (the reference for the sliding-window version).
double correlation_by_definition(const BreathingSignal& a, const BreathingSignal& b, double highpass_s) {
  auto hp = [highpass_s](const BreathingSignal& s) {
    std::vector<double> out(s.value.size(), NAN);
    for (std::size_t i = 0; i < s.value.size(); ++i) {
      double sum = 0;
      int n = 0;
      for (std::size_t j = 0; j < s.value.size(); ++j)
        if (std::abs(s.time_s[j] - s.time_s[i]) <= 0.5 * highpass_s && std::isfinite(s.value[j])) sum += s.value[j], ++n;
      if (n > 0 && std::isfinite(s.value[i])) out[i] = s.value[i] - sum / n;
    }
    return out;
  };
  BreathingSignal bb = b;
  bb.value = hp(b);
  const auto bi = interpolate(bb, a.time_s);
  const auto ha = hp(a);
  double ma = 0, mb = 0;
  int n = 0;
  for (std::size_t i = 0; i < ha.size(); ++i)
    if (std::isfinite(ha[i]) && std::isfinite(bi[i])) ma += ha[i], mb += bi[i], ++n;
  ma /= n;
  mb /= n;
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < ha.size(); ++i)
    if (std::isfinite(ha[i]) && std::isfinite(bi[i]))
      sab += (ha[i] - ma) * (bi[i] - mb), saa += (ha[i] - ma) * (ha[i] - ma), sbb += (bi[i] - mb) * (bi[i] - mb);
  return sab / std::sqrt(saa * sbb);
}

BreathingSignal wobbly(std::size_t n, double dt, double period, double drift, unsigned seed) {
  BreathingSignal s;
  std::uint32_t x = seed;
  double t = 0;
  for (std::size_t i = 0; i < n; ++i) {
    x = x * 1664525u + 1013904223u;
    t += dt * (0.5 + static_cast<double>(x >> 8) / (1 << 24));  // irregular sampling
    s.time_s.push_back(t);
    s.value.push_back(i % 97 == 5 ? NAN : std::sin(2 * kPi * t / period) + drift * t);
  }
  return s;
}

TEST(SignalCorrelation, SlidingWindowEqualsTheDefinitionAndIsLinear) {
  const BreathingSignal a = wobbly(700, 0.033, 4.0, 0.01, 1), b = wobbly(300, 0.09, 4.0, -0.02, 2);
  EXPECT_NEAR(signal_correlation(a, b, 8.0), correlation_by_definition(a, b, 8.0), 1e-9);
  EXPECT_NEAR(signal_correlation(b, a, 3.0), correlation_by_definition(b, a, 3.0), 1e-9);
  // 102k samples (an hour of RPM at 30 Hz): seconds for every sample against every
  // other, milliseconds for the window.
  const BreathingSignal la = wobbly(102000, 0.033, 4.0, 0.001, 3), lb = wobbly(102000, 0.033, 4.0, 0.0, 4);
  const auto t0 = std::chrono::steady_clock::now();
  const double r = signal_correlation(la, lb, 8.0);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_TRUE(std::isfinite(r));
  EXPECT_LT(secs, 2.0) << "102000 samples took " << secs << " s";
}

}  // namespace
}  // namespace ct4d::sorting
