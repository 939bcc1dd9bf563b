#include "ct4d/phantom/acquisition.hpp"

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <gtest/gtest.h>

#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <set>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/ingest.hpp"
#include "test_util.hpp"
#include "real_data.hpp"

namespace fs = std::filesystem;
using namespace ct4d;
using namespace ct4d::phantom;

namespace {


std::vector<std::uint8_t> read_all(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<std::uint8_t>((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

/// The tiny acquisition, written once for the tests that only read it.
const fs::path& tiny_dir() {
  static const test::TempFolder dir("ct4d_phantom_test", "tiny");
  static const bool written = [] {
    AcquisitionSpec s = preset("tiny");
    s.cine = true;
    write_acquisition(s, dir.path.string());
    return true;
  }();
  (void)written;
  return dir.path;
}

double ncc(const std::vector<float>& a, const std::vector<float>& b) {
  double ma = 0, mb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ma += a[i];
    mb += b[i];
  }
  ma /= a.size();
  mb /= b.size();
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    sab += (a[i] - ma) * (b[i] - mb);
    saa += (a[i] - ma) * (a[i] - ma);
    sbb += (b[i] - mb) * (b[i] - mb);
  }
  return sab / std::sqrt(saa * sbb);
}

}  // namespace

TEST(PhantomHnd, EncoderReproducesTheRealFileBitExactly) {
  CT4D_REQUIRE_REAL_DATA();
  const fs::path real = real_data::file("hnd/winkpoke_test_data_1.hnd");
  const fs::path raw = real_data::file("hnd/winkpoke_test_data_1.decoded_u32le_1024x768.raw");
  const auto file = read_all(real);
  const auto rb = read_all(raw);
  ASSERT_EQ(rb.size(), 1024u * 768u * 4u);
  std::vector<std::uint32_t> px(1024 * 768);
  std::memcpy(px.data(), rb.data(), rb.size());
  const auto enc = encode_hnd(HndFields{}, px.data(), 1024, 768);
  ASSERT_EQ(enc.size(), file.size());  // 1225359 bytes
  EXPECT_TRUE(std::equal(enc.begin() + 1024, enc.end(), file.begin() + 1024)) << "compressed stream differs";
}

TEST(PhantomHnd, RoundTripThroughTheIngestReaderIsBitExact) {
  std::mt19937_64 g(11);
  const std::uint32_t w = 64, h = 40;
  std::vector<std::uint32_t> px(w * h);
  for (auto& v : px) {
    const int kind = static_cast<int>(g() % 4);
    v = kind == 0   ? 1000 + static_cast<std::uint32_t>(g() % 50)      // int8 differences
        : kind == 1 ? 20000 + static_cast<std::uint32_t>(g() % 20000)  // int16
        : kind == 2 ? static_cast<std::uint32_t>(g())                  // int32, wrapping
                    : 0u;
  }
  HndFields f;
  f.ct_projection_angle_deg = -71.25;
  f.gantry_rtn_deg = 18.75;
  f.idu_pos_lat_cm = 14.8;
  const auto enc = encode_hnd(f, px.data(), w, h);
  std::size_t used = 0;
  const auto dec = ingest::decode_hnd_pixels(enc.data(), enc.size(), w, h, "roundtrip", &used);
  EXPECT_EQ(used, enc.size());
  EXPECT_EQ(dec, px);
  const auto hdr = ingest::parse_hnd_header(enc.data(), enc.size(), "roundtrip");
  EXPECT_EQ(hdr.file_type, "VARIAN_VA_INTERNAL_HND_1.0");
  EXPECT_DOUBLE_EQ(hdr.ct_projection_angle, -71.25);
  EXPECT_DOUBLE_EQ(hdr.gantry_rtn, 18.75);
  EXPECT_DOUBLE_EQ(hdr.idu_pos_lat, 14.8);
  EXPECT_DOUBLE_EQ(hdr.sad, 100.0);
  EXPECT_DOUBLE_EQ(hdr.idu_pos_vrt, -50.0);
  EXPECT_THROW(encode_hnd(f, px.data(), 62, h), InvalidArgument);
}

TEST(PhantomAcquisition, TinyIsFastAndComplete) {
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "tiny_timed");
  const auto t0 = std::chrono::steady_clock::now();
  AcquisitionSpec spec = preset("tiny");
  spec.truth_ceiling = false;  // ten FDKs more (CeilingIsTheFrozenPhaseFdk reads them)
  const auto rep = write_acquisition(spec, d.string());
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_LT(s, 30.0);  // about 1 s on 2 cores; generous for sanitizer builds
  EXPECT_EQ(rep.views, 120);
  EXPECT_FALSE(fs::exists(d.string() + ".partial"));
  for (const char* f :
       {"acquisition/Proj_00000.hnd", "acquisition/Proj_00119.hnd", "acquisition/ProjectionInfo.xml", "rpm/trace.vxp",
        "truth/views.csv", "truth/geometry.xml", "truth/phase_00.mha", "truth/phase_09.mha", "truth/dvf_phase_05.mha",
        "truth/planning_state.mha", "truth/mean_all_views.mha", "truth/truth.json", "phantom.json"})
    EXPECT_TRUE(fs::exists(d / f)) << f;
  std::size_t ct = 0;
  for (const auto& e : fs::directory_iterator(d / "planning_ct")) ct += e.path().extension() == ".dcm";
  EXPECT_EQ(ct, 48u);
  EXPECT_THROW(write_acquisition(preset("tiny"), d.string()), InvalidArgument);  // not empty
  fs::remove_all(d);
}

TEST(PhantomAcquisition, IngestReadsBackTheTruthLineIntegralsAndGeometry) {
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "noiseless");
  AcquisitionSpec s = preset("tiny");
  s.photons_per_pixel = 0;
  s.views = 60;
  s.planning_ct = false;
  s.truth_dvf = false;
  write_acquisition(s, d.string());
  // The tube output varies by 1 % per view; the norm chamber in each header follows it.
  ingest::IngestOptions o;
  o.intensity.i0 = s.i0_counts;
  o.intensity.use_norm_chamber = true;
  o.intensity.flood_norm_chamber = s.norm_chamber;
  const auto r = ingest::ingest_acquisition((d / "acquisition").string(), o);
  const ProjectionStack truth = read_projections((d / "truth/line_integrals_noiseless.mha").string());
  const ScanPlan plan = plan_scan(s);
  ASSERT_EQ(r.stack.count(), 60);
  ASSERT_EQ(r.stack.nu(), 128);
  ASSERT_EQ(r.stack.nv(), 96);
  // Counts are integers: the error of the log is at most 0.5 / I, about 6e-4 at I = 850.
  double max_err = 0;
  for (std::size_t k = 0; k < truth.data.size(); ++k)
    max_err = std::max(max_err, std::abs(double(r.stack.data[k]) - truth.data[k]));
  EXPECT_LT(max_err, 2e-3);
  for (int p = 0; p < 60; ++p) {
    const auto& a = r.stack.geometry.views[static_cast<std::size_t>(p)];
    const auto& b = plan.geometry.views[static_cast<std::size_t>(p)];
    EXPECT_NEAR(std::remainder(a.gantry_angle_rad - b.gantry_angle_rad, 2 * kPi), 0.0, 1e-9) << p;
    EXPECT_NEAR(a.sid_mm, 1000, 1e-9);
    EXPECT_NEAR(a.sdd_mm, 1500, 1e-9);
    EXPECT_NEAR(a.projection_offset_x_mm, 0.0, 1e-9);
    EXPECT_NEAR(r.stack.time_s[static_cast<std::size_t>(p)], plan.time_s[static_cast<std::size_t>(p)], 1e-5);
  }
  EXPECT_NEAR(r.stack.geometry.detector.spacing_u_mm, 3.104, 1e-12);
  double nf_min = 10, nf_max = 0;
  for (const auto& c : r.corrections) {
    nf_min = std::min(nf_min, c.norm_factor);
    nf_max = std::max(nf_max, c.norm_factor);
  }
  EXPECT_GT(nf_max - nf_min, 0.01);  // the fluctuation is there and was corrected
  // Without the correction the error is the fluctuation itself.
  o.intensity.use_norm_chamber = false;
  const auto r2 = ingest::ingest_acquisition((d / "acquisition").string(), o);
  double max_err2 = 0;
  for (std::size_t k = 0; k < truth.data.size(); ++k)
    max_err2 = std::max(max_err2, std::abs(double(r2.stack.data[k]) - truth.data[k]));
  EXPECT_GT(max_err2, 5e-3);
  fs::remove_all(d);
}

TEST(PhantomAcquisition, HalfFanOffsetReachesTheIngest) {
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "halffan");
  AcquisitionSpec s = preset("half-fan");
  s.views = 16;
  s.planning_ct = false;
  s.truth_dvf = false;
  s.write_vxp = false;
  write_acquisition(s, d.string());
  const auto acq = ingest::read_acquisition_xml((d / "acquisition/ProjectionInfo.xml").string());
  EXPECT_TRUE(acq.half_fan);
  EXPECT_NEAR(acq.offset_x_mm, 148.0, 1e-9);
  const auto hdr = ingest::read_projection((d / "acquisition/Proj_00003.hnd").string());
  EXPECT_NEAR(hdr.detector_lat_mm, 148.0, 1e-9);
  fs::remove_all(d);
}

TEST(PhantomAcquisition, SameSeedSameFilesOtherSeedOtherNoise) {
  AcquisitionSpec s = preset("tiny");
  s.views = 12;
  s.planning_ct = false;
  s.truth_dvf = false;
  const fs::path a = test::fresh_temp("ct4d_phantom_test", "seed_a"),
                 b = test::fresh_temp("ct4d_phantom_test", "seed_b"),
                 c = test::fresh_temp("ct4d_phantom_test", "seed_c");
  write_acquisition(s, a.string());
  write_acquisition(s, b.string());
  s.seed = 2;
  write_acquisition(s, c.string());
  for (const char* f : {"acquisition/Proj_00005.hnd", "rpm/trace.vxp", "truth/views.csv"}) {
    EXPECT_EQ(read_all(a / f), read_all(b / f)) << f;
    EXPECT_NE(read_all(a / f), read_all(c / f)) << f;
  }
  for (const auto& p : {a, b, c}) fs::remove_all(p);
}

TEST(PhantomAcquisition, VxpParsesAndFollowsTheRealSamplesConventions) {
  const auto ours = ingest::read_rpm((tiny_dir() / "rpm/trace.vxp").string());
  const AcquisitionSpec s = preset("tiny");
  EXPECT_EQ(ours.version, "1.6");
  EXPECT_DOUBLE_EQ(ours.samples_per_second, 30.0);
  EXPECT_DOUBLE_EQ(ours.scale_factor, 10.0);
  EXPECT_EQ(ours.signal.size(), static_cast<std::size_t>((s.rpm_lead_s + s.scan_time_s + s.rpm_tail_s) * 30) + 1);
  const auto w = ours.main_xray_window();
  ASSERT_TRUE(w.has_value());
  EXPECT_NEAR(w->start_s, (s.rpm_clock_at_trace_start_ms + 1000 * s.rpm_lead_s) / 1000.0, 0.04);
  EXPECT_NEAR(w->end_s - w->start_s, s.scan_time_s * (1.0 - 1.0 / s.views), 0.07);
  const auto bytes = read_all(tiny_dir() / "rpm/trace.vxp");
  const std::string text(bytes.begin(), bytes.end());
  EXPECT_NE(text.find("\r\n"), std::string::npos);
  // Both traces: Z marks sit at the trace minima (inhale), P marks near phase pi higher up.
  // The real trace too, where the real-data folder is present (CI requires it).
  std::vector<ingest::RpmTrace> traces{ours};
  if (real_data::missing().empty() || real_data::in_ci())
    traces.push_back(ingest::read_rpm(real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp")));
  for (const auto& t : traces) {
    double z = 0, p = 0;
    int nz = 0, np = 0;
    for (const auto& m : t.marks) {
      const double a = t.amplitude_cm[m.sample];
      if (m.kind == 'Z') {
        z += a;
        ++nz;
        EXPECT_LT(t.signal.device_phase[m.sample], 0.3) << t.file;
      } else {
        p += a;
        ++np;
        EXPECT_NEAR(t.signal.device_phase[m.sample], kPi, 0.3) << t.file;
      }
    }
    ASSERT_GT(nz, 5) << t.file;
    ASSERT_GT(np, 5) << t.file;
    EXPECT_LT(z / nz, p / np - 0.2) << t.file << ": Z marks should be at lower amplitude than P marks";
    for (double ph : t.signal.device_phase) {
      EXPECT_GE(ph, 0.0);
      EXPECT_LT(ph, 2 * kPi + 1e-3);
    }
  }
}

TEST(PhantomAcquisition, PlanningCtReadsBackInHu) {
  const auto ct = ingest::read_planning_ct_dir((tiny_dir() / "planning_ct").string(), [] {
    ingest::CtOptions o;
    o.keep_hu = true;
    return o;
  }());
  EXPECT_EQ(ct.volume.size[0], 64);
  EXPECT_EQ(ct.volume.size[2], 48);
  EXPECT_NEAR(ct.volume.spacing_mm[2], 5.0, 1e-6);
  // Voxel containing (-70, -3, 60): deep in the right lung.
  const Vec3 c = ct.volume.continuous_index({-70, -3, 60});
  const float lung = ct.volume.at(std::lround(c[0]), std::lround(c[1]), std::lround(c[2]));
  EXPECT_NEAR(lung, -800, 5);
  const Vec3 o = ct.volume.continuous_index({0, 0, 0});
  EXPECT_NEAR(ct.volume.at(std::lround(o[0]), std::lround(o[1]), std::lround(o[2])), 20,
              30);  // soft tissue (heart edge)
  if (!test::shell("command -v dciodvfy").empty()) {
    fs::path first;
    for (const auto& e : fs::directory_iterator(tiny_dir() / "planning_ct")) first = e.path();
    const std::string out = test::shell("dciodvfy " + first.string() + " 2>&1");
    EXPECT_EQ(out.find("Error"), std::string::npos) << out;
  }
}

TEST(PhantomAcquisition, CineFourDctHasTimedImagesAndCouchGaps) {
  std::vector<std::pair<double, double>> zt;  // (z, acquisition time s)
  for (const auto& e : fs::directory_iterator(tiny_dir() / "cine_4dct")) {
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(e.path().string().c_str()).good());
    OFString t;
    Float64 z = 0;
    ff.getDataset()->findAndGetOFString(DCM_AcquisitionTime, t);
    ff.getDataset()->findAndGetFloat64(DCM_ImagePositionPatient, z, 2);
    const std::string ts = t.c_str();
    ASSERT_GE(ts.size(), 6u);
    zt.emplace_back(z, std::stod(ts.substr(0, 2)) * 3600 + std::stod(ts.substr(2, 2)) * 60 + std::stod(ts.substr(4)));
  }
  // tiny: z from -40 to 40 mm, 8 slices of 2.5 mm per couch position = 4 positions.
  std::sort(zt.begin(), zt.end(),
            [](auto& a, auto& b) { return a.second < b.second || (a.second == b.second && a.first < b.first); });
  ASSERT_GT(zt.size(), 100u);
  double max_gap = 0;
  int positions = 1;
  for (std::size_t k = 1; k < zt.size(); ++k) {
    const double gap = zt[k].second - zt[k - 1].second;
    if (gap > 1.0) ++positions;
    max_gap = std::max(max_gap, gap);
  }
  EXPECT_EQ(positions, 4);
  EXPECT_NEAR(max_gap, 2.3, 0.01);  // couch move, no images
  // Every position is imaged for at least one breathing period plus one second.
  const double period = 0.5 * (preset("tiny").breathing.period_min_s + preset("tiny").breathing.period_max_s);
  EXPECT_GE((zt.back().second - zt.front().second) / 4.0, period + 1.0 - 0.5);
}

// The ceiling of a bin is the FDK of every view with the breathing frozen at the bin's
// state: on the truth grid, finite, and inside the body closer to its own phase's truth
// than to the opposite phase's (end inhale against end exhale), both ways round.
TEST(PhantomAcquisition, CeilingIsTheFrozenPhaseFdk) {
  const fs::path t = tiny_dir() / "truth";
  auto vol = [&](const char* fmt, int k) {
    char name[40];
    std::snprintf(name, sizeof name, fmt, k);
    return read_volume((t / name).string());
  };
  const Volume t0 = vol("phase_%02d.mha", 0), t5 = vol("phase_%02d.mha", 5);
  const Volume c0 = vol("ceiling_phase_%02d.mha", 0), c5 = vol("ceiling_phase_%02d.mha", 5);
  ASSERT_TRUE(c0.same_grid(t0));
  for (float v : c0.data) ASSERT_TRUE(std::isfinite(v));
  auto body = [&](const Volume& v) {
    std::vector<float> o;
    for (std::size_t i = 0; i < t0.data.size(); ++i)
      if (t0.data[i] > 0.01f) o.push_back(v.data[i]);
    return o;
  };
  const double own0 = ncc(body(c0), body(t0)), other0 = ncc(body(c0), body(t5));
  const double own5 = ncc(body(c5), body(t5)), other5 = ncc(body(c5), body(t0));
  std::printf("ceiling NCC: phase 0 %.4f (against phase 5 %.4f), phase 5 %.4f (against phase 0 %.4f)\n", own0, other0,
              own5, other5);
  EXPECT_GT(own0, 0.85);  // measured 0.884 and 0.916 on tiny's 120 noisy views
  EXPECT_GT(own5, 0.85);
  EXPECT_GT(own0, other0 + 0.01);
  EXPECT_GT(own5, other5 + 0.01);
}

TEST(PhantomAcquisition, PlastimatchReconstructionCorrelatesWithTruth) {
  if (test::shell("command -v plastimatch").empty()) GTEST_SKIP() << "plastimatch not installed";
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "plastimatch");
  AcquisitionSpec s = preset("tiny");
  apply_setting(s, "static", "true");
  s.thorax.orientation_markers = true;
  s.views = 240;
  s.planning_ct = false;
  s.truth_dvf = false;
  write_acquisition(s, d.string());
  const fs::path out = d / "plastimatch_fdk.mha";
  test::shell("plastimatch fdk -I " + (d / "acquisition").string() + " -O " + out.string() +
              " -r \"64 64 48\" -z \"256 256 192\" > /dev/null 2>&1");
  ASSERT_TRUE(fs::exists(out)) << "plastimatch fdk wrote nothing";
  const Volume rec = read_volume(out.string());
  const Volume truth = read_volume((d / "truth/planning_state.mha").string());
  ASSERT_TRUE(rec.same_grid(truth));
  // Inside the field (4 voxels in from each side) plastimatch's image (no log, no
  // cosine weights: see formats.md) correlates with the truth, and better than with
  // the truth mirrored along any axis.
  auto crop = [](const Volume& v, int fx, int fy, int fz) {
    std::vector<float> o;
    for (std::int64_t k = 2; k < v.size[2] - 2; ++k)
      for (std::int64_t j = 4; j < v.size[1] - 4; ++j)
        for (std::int64_t i = 4; i < v.size[0] - 4; ++i)
          o.push_back(v.at(fx ? v.size[0] - 1 - i : i, fy ? v.size[1] - 1 - j : j, fz ? v.size[2] - 1 - k : k));
    return o;
  };
  const auto t0 = crop(truth, 0, 0, 0);
  const double c = ncc(crop(rec, 0, 0, 0), t0);
  EXPECT_GT(c, 0.78);
  EXPECT_LT(ncc(crop(rec, 0, 0, 1), t0), c - 0.03);  // superior/inferior
  EXPECT_LT(ncc(crop(rec, 0, 1, 0), t0), c - 0.005);
  EXPECT_LT(ncc(crop(rec, 1, 0, 0), t0), c);
  // The left-anterior-superior marker is brightest where it is, not where a mirror would put it.
  auto at = [&](double x, double y, double z) {
    const Vec3 q = rec.continuous_index({x, y, z});
    return rec.at(std::lround(q[0]), std::lround(q[1]), std::lround(q[2]));
  };
  const double m = at(45, -65, 65);
  EXPECT_GT(m, at(-45, -65, 65) + 20);
  EXPECT_GT(m, at(45, 65, 65) + 20);
  EXPECT_GT(m, at(45, -65, -65) + 20);
  fs::remove_all(d);
}

TEST(PhantomPresets, AllValidateWithRealisticCounts) {
  for (const auto& n : preset_names()) {
    const AcquisitionSpec s = preset(n);
    EXPECT_NO_THROW(s.validate()) << n;
  }
  EXPECT_EQ(preset("small").views, 680);
  EXPECT_NEAR(preset("small").views / preset("small").scan_time_s, 11.33, 0.01);
  EXPECT_EQ(preset("clinical").views, 2640);
  EXPECT_EQ(preset("clinical").detector_nu / preset("clinical").binning, 1024);
  EXPECT_TRUE(preset("clinical").half_fan);
  EXPECT_DOUBLE_EQ(preset("short-arc").arc_deg, 40.0);
  EXPECT_DOUBLE_EQ(preset("large-motion").thorax.motion.tumour_si_mm, 30.0);
  EXPECT_THROW(preset("huge"), ConfigError);
  AcquisitionSpec s = preset("tiny");
  apply_setting(s, "views", "200");
  apply_setting(s, "half_fan", "true");
  apply_setting(s, "breathing.pause_at_s", "10,20");
  EXPECT_EQ(s.views, 200);
  EXPECT_TRUE(s.half_fan);
  EXPECT_EQ(s.breathing.pause_at_s.size(), 2u);
  EXPECT_THROW(apply_setting(s, "views", "many"), ConfigError);
  EXPECT_THROW(apply_setting(s, "no_such_key", "1"), ConfigError);
  apply_setting(s, "binning", "3");
  EXPECT_THROW(s.validate(), ConfigError);
  // Every setting reads back as it is written: a preset rebuilt from its listing is itself.
  for (const auto& n : preset_names()) {
    AcquisitionSpec rebuilt = preset("tiny");
    for (const auto& [k, v] : settings_of(preset(n))) apply_setting(rebuilt, k, v);
    EXPECT_EQ(settings_of(rebuilt), settings_of(preset(n))) << n;
  }
  // Per-view truth: breathing periods within 3-6 s show up as phase wraps.
  const ScanPlan plan = plan_scan(preset("small"));
  int wraps = 0;
  for (std::size_t p = 1; p < plan.states.size(); ++p) wraps += plan.states[p].phase < plan.states[p - 1].phase;
  EXPECT_GE(wraps, 60 / 6 - 1);
  EXPECT_LE(wraps, 60 / 3 + 1);
}

TEST(PhantomAcquisition, IrregularBreathingIsFlaggedInTruthAndTrace) {
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "irregular");
  AcquisitionSpec s = preset("irregular");
  s.planning_ct = false;
  s.truth_dvf = false;
  s.setup_shift_mm = {5, 0, 0};
  write_acquisition(s, d.string());
  const auto t = ingest::read_rpm((d / "rpm/trace.vxp").string());
  int lost = 0, irregular = 0;
  for (int v : t.validflag) {
    lost += v == -1;
    irregular += v == -2;
  }
  EXPECT_NEAR(lost, 1.5 * 30, 2);  // one 1.5 s tracking loss at 30 Hz
  EXPECT_GT(irregular, 30 * 4);    // the deep breath and the 4 s pause
  std::ifstream f(d / "truth/views.csv");
  std::string line;
  std::getline(f, line);
  int flagged = 0, rows = 0;
  while (std::getline(f, line)) {
    ++rows;
    std::stringstream ss(line);
    std::string cell;
    for (int c = 0; c <= 11; ++c) std::getline(ss, cell, ',');
    flagged += cell == "1";
  }
  EXPECT_EQ(rows, s.views);
  EXPECT_GT(flagged, 10);
  EXPECT_LT(flagged, rows / 2);
  const std::string truth(std::istreambuf_iterator<char>(std::ifstream(d / "truth/truth.json").rdbuf()), {});
  EXPECT_NE(truth.find("\"setup_shift_mm\": [5, 0, 0]"), std::string::npos);
  fs::remove_all(d);
}

TEST(PhantomAcquisition, ScatterOnlyLowersLineIntegralsAndDefectsAreCounted) {
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "scatter");
  AcquisitionSpec s = preset("bad-pixels");
  s.views = 8;
  s.photons_per_pixel = 0;
  s.norm_chamber_variation = 0;
  s.scatter_fraction = 0.2;
  s.planning_ct = false;
  s.truth_dvf = false;
  s.write_vxp = false;
  write_acquisition(s, d.string());
  ingest::IngestOptions o;
  o.intensity.i0 = s.i0_counts;
  o.intensity.use_norm_chamber = false;
  const auto r = ingest::ingest_acquisition((d / "acquisition").string(), o);
  const ProjectionStack truth = read_projections((d / "truth/line_integrals_noiseless.mha").string());
  // Distinct dead positions from defects.csv (file coordinates).
  std::set<std::pair<int, int>> dead;
  std::ifstream f(d / "truth/defects.csv");
  std::string line;
  std::getline(f, line);
  while (std::getline(f, line)) {
    std::stringstream ss(line);
    std::string kind, col, row, srow;
    std::getline(ss, kind, ',');
    std::getline(ss, col, ',');
    std::getline(ss, row, ',');
    std::getline(ss, srow, ',');
    if (kind == "row")
      for (int i = 0; i < 128; ++i) dead.insert({i, std::stoi(srow)});
    else
      dead.insert({std::stoi(col), std::stoi(srow)});
  }
  ASSERT_GT(dead.size(), 300u);
  double max_drop = 0, max_rise = 0;
  for (int p = 0; p < 8; ++p) {
    EXPECT_EQ(r.corrections[static_cast<std::size_t>(p)].dead, static_cast<std::int64_t>(dead.size())) << p;
    for (int j = 0; j < 96; ++j)
      for (int i = 0; i < 128; ++i) {
        if (dead.count({i, j})) continue;
        const double diff = truth.view(p)[i + 128 * j] - r.stack.view(p)[i + 128 * j];
        max_drop = std::max(max_drop, diff);
        max_rise = std::max(max_rise, -diff);
      }
  }
  EXPECT_GT(max_drop, 0.1);   // scatter adds counts behind the body: lower line integrals
  EXPECT_LT(max_rise, 2e-3);  // never higher (rounding only)
  fs::remove_all(d);
}
