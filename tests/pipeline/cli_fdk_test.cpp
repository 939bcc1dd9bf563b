// `ct4d fdk` records what it reconstructed in the volume (kind, bin, sorting's verdict,
// orientation and patient from the ingest), and takes the full-turn decision for a bin
// from the whole scan; run as a user runs it, on the tiny phantom.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "ct4d/image_io.hpp"
#include "test_util.hpp"
#include "volume_label.hpp"

using namespace ct4d;
using namespace ct4d::pipeline;
namespace fs = std::filesystem;

namespace {

struct Result {
  int code;
  std::string out;
};

Result run_plain(const std::string& args) {
  const std::string cmd = std::string(CT4D_BIN) + " --device cpu " + args + " 2>&1";
  Result r{0, ""};
  FILE* p = popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  while (p && fgets(buf.data(), buf.size(), p)) r.out += buf.data();
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

Result run(const std::string& args) {
  return run_plain("--set fdk.size_xy=24 --set fdk.size_z=8 --set fdk.spacing_xy_mm=10 --set fdk.spacing_z_mm=10 " + args);
}

/// A number from the first <name>...</name> of an RTK geometry file.
double rtk_field(const fs::path& xml, const std::string& name) {
  std::ifstream f(xml);
  std::stringstream b;
  b << f.rdbuf();
  const std::string t = b.str(), open = "<" + name + ">";
  const auto at = t.find(open);
  EXPECT_NE(at, std::string::npos) << name;
  return at == std::string::npos ? NAN : std::stod(t.substr(at + open.size()));
}

/// The radius every view's fan covers: a centred detector's nearer edge, a displaced
/// one's far edge, seen from the source at the isocentre distance.
double fov_radius(const fs::path& ing) {
  const ProjectionStack p = read_projections((ing / "projections.mha").string());
  const double sid = rtk_field(ing / "geometry.xml", "SourceToIsocenterDistance");
  const double sdd = rtk_field(ing / "geometry.xml", "SourceToDetectorDistance");
  const double off = rtk_field(ing / "geometry.xml", "ProjectionOffsetX");
  const auto& d = p.geometry.detector;
  const double a = d.origin_u_mm + off - 0.5 * d.spacing_u_mm, b = a + d.nu * d.spacing_u_mm;
  const bool half = std::abs(0.5 * (a + b)) > d.spacing_u_mm;
  const double edge = half ? std::max(std::abs(a), std::abs(b)) : std::min(std::abs(a), std::abs(b));
  return sid * std::sin(std::atan(edge / sdd));
}

class CliFdk : public ::testing::Test {
 protected:
  static fs::path dir_;
  static std::vector<double> angles_;
  static void SetUpTestSuite() {
    dir_ = fs::temp_directory_path() / ("ct4d_cli_fdk_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    Result r = run("phantom --preset tiny --out " + (dir_ / "acq").string());
    ASSERT_EQ(r.code, 0) << r.out;
    r = run("ingest " + (dir_ / "acq").string() + " --out " + (dir_ / "ing").string());
    ASSERT_EQ(r.code, 0) << r.out;
    std::ifstream v(dir_ / "ing" / "views.csv");
    std::string line;
    std::getline(v, line);
    while (std::getline(v, line)) {
      std::stringstream ss(line);
      std::string c;
      std::vector<std::string> cols;
      while (std::getline(ss, c, ',')) cols.push_back(c);
      angles_.push_back(std::stod(cols[2]));
    }
  }
  static void TearDownTestSuite() { fs::remove_all(dir_); }

  /// A hand-made sorting of two bins: bin 0 every view outside [a0, a0 + 60) degrees,
  /// bin 1 the rest; sort.json marks bin 0 `usable`.
  static std::string sorting(const std::string& name, bool usable) {
    const fs::path d = dir_ / name;
    fs::create_directories(d);
    std::ofstream p(d / "phases.csv");
    p << "index,time_s,angle_deg,signal,phase,amplitude,bin,flags\n";
    const double a0 = angles_.front() + 100;
    for (std::size_t i = 0; i < angles_.size(); ++i) {
      const double rel = std::fmod(angles_[i] - a0 + 720.0, 360.0);
      p << i << ",0," << angles_[i] << ",0,0,0," << (rel < 60 ? 1 : 0) << ",0\n";
    }
    std::ofstream j(d / "sort.json");
    j << "{\"signal\": \"rpm\", \"bins\": 2, \"mode\": \"phase\", \"bin_reports\": [{\"bin\": 0, \"usable\": "
      << (usable ? "true" : "false") << ", \"problem\": \"largest angular gap 60.0 deg > 40.0 deg\"}, {\"bin\": 1, "
      << "\"usable\": true, \"problem\": \"\"}]}\n";
    return (d / "phases.csv").string();
  }
};
fs::path CliFdk::dir_;
std::vector<double> CliFdk::angles_;


}  // namespace

TEST_F(CliFdk, ThePriorCarriesOrientationAndPatientFromTheIngest) {
  const std::string out = (dir_ / "prior.mha").string();
  const Result r = run("fdk " + (dir_ / "ing").string() + " --out " + out);
  ASSERT_EQ(r.code, 0) << r.out;
  const VolumeLabel l = label_from_tags(read_image_tags(out), out);
  EXPECT_EQ(l.kind, "prior");
  EXPECT_EQ(l.orientation, "HFS");
  EXPECT_NE(l.orientation_source.find("planning CT"), std::string::npos) << l.orientation_source;
  EXPECT_EQ(l.identity.patient_id, "CT4D-PHANTOM");
  EXPECT_FALSE(l.identity.study_instance_uid.empty());
  EXPECT_FALSE(l.identity.frame_of_reference_uid.empty());
  // A setting that contradicts the ingested orientation is an error.
  const Result e = run("--set ingest.orientation=FFS fdk " + (dir_ / "ing").string() + " --out " + (dir_ / "x.mha").string());
  EXPECT_EQ(e.code, 2) << e.out;
  EXPECT_NE(e.out.find("ingest.orientation"), std::string::npos) << e.out;
  EXPECT_FALSE(fs::exists(dir_ / "x.mha"));
}

TEST_F(CliFdk, ABinOfAFullScanGetsNoShortScanWeightsAndCarriesItsLabel) {
  const std::string phases = sorting("gap", false);
  const std::string out = (dir_ / "bin0.mha").string();
  const Result r = run("fdk " + (dir_ / "ing").string() + " --phases " + phases + " --phase 0 --out " + out);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(r.out.find("short scan over"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("whole scan a full turn"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("NOT USABLE"), std::string::npos) << r.out;
  const VolumeLabel l = label_from_tags(read_image_tags(out), out);
  EXPECT_EQ(l.kind, "fdk");
  EXPECT_EQ(l.bin, 0);
  EXPECT_EQ(l.bins, 2);
  EXPECT_EQ(l.signal, "rpm");
  EXPECT_FALSE(l.bin_usable);
  EXPECT_NE(l.bin_problem.find("60.0 deg"), std::string::npos);
  EXPECT_EQ(l.identity.patient_id, "CT4D-PHANTOM");
  EXPECT_EQ(phase_series_description(l), "CT 0% FDK");
  // The setting that turns a not usable bin into an error.
  const Result e = run("--set sorting.unusable_bin=error fdk " + (dir_ / "ing").string() + " --phases " + phases +
                       " --phase 0 --out " + (dir_ / "bin0_err.mha").string());
  EXPECT_EQ(e.code, 3) << e.out;
  EXPECT_FALSE(fs::exists(dir_ / "bin0_err.mha"));
  // A usable bin says nothing of it; a bin the sorting does not have is refused.
  const std::string ok = sorting("ok", true);
  const Result u = run("fdk " + (dir_ / "ing").string() + " --phases " + ok + " --phase 0 --out " + (dir_ / "u.mha").string());
  ASSERT_EQ(u.code, 0) << u.out;
  EXPECT_EQ(u.out.find("NOT USABLE"), std::string::npos) << u.out;
  const Result b = run("fdk " + (dir_ / "ing").string() + " --phases " + ok + " --phase 2 --out " + (dir_ / "b.mha").string());
  EXPECT_EQ(b.code, 2) << b.out;
}

// A scan shorter than a half turn: its full-scan FDK (every phase's prior) is a
// tomosynthesis, and the command says so as a warning, naming the arc and the way out.
TEST_F(CliFdk, AShortArcScanWarnsThatItsPriorIsATomosynthesis) {
  Result r = run_plain("phantom --preset short-arc --set views=30 --set truth_ceiling=false --out " + (dir_ / "acq_sa").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain("ingest " + (dir_ / "acq_sa").string() + " --out " + (dir_ / "ing_sa").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run("fdk " + (dir_ / "ing_sa").string() + " --out " + (dir_ / "sa.mha").string());
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("warning fdk: the scan covers 38.7 deg"), std::string::npos) << r.out;  // 30 views over 40 deg: 29 steps
  EXPECT_NE(r.out.find("its FDK is a tomosynthesis"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("restore.prior planning-ct"), std::string::npos) << r.out;
  // A full turn says nothing of it.
  r = run("fdk " + (dir_ / "ing").string() + " --out " + (dir_ / "full.mha").string());
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(r.out.find("tomosynthesis"), std::string::npos) << r.out;
}

TEST_F(CliFdk, TheDefaultGridCoversTheFieldOfViewAndMayBeNonSquare) {
  // Full fan (the tiny phantom) and half fan: x and y from the field of view, z from
  // the detector's axial coverage at the isocentre.
  Result r = run_plain("phantom --preset half-fan --set views=72 --out " + (dir_ / "acq_hf").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain("ingest " + (dir_ / "acq_hf").string() + " --out " + (dir_ / "ing_hf").string());
  ASSERT_EQ(r.code, 0) << r.out;
  double radius[2] = {0, 0};
  for (int half = 0; half < 2; ++half) {
    const fs::path ing = dir_ / (half ? "ing_hf" : "ing");
    const std::string out = (dir_ / (half ? "grid_hf.mha" : "grid.mha")).string();
    r = run_plain("--set fdk.spacing_xy_mm=8 --set fdk.spacing_z_mm=8 fdk " + ing.string() + " --out " + out);
    ASSERT_EQ(r.code, 0) << r.out;
    const Volume v = read_volume(out);
    radius[half] = fov_radius(ing);
    EXPECT_GE(v.size[0] * 8.0, 2 * radius[half]) << out;
    EXPECT_LT((v.size[0] - 1) * 8.0, 2 * radius[half]) << out;
    EXPECT_EQ(v.size[0], v.size[1]);
    const ProjectionStack p = read_projections((ing / "projections.mha").string());
    const double axial = p.nv() * p.geometry.detector.spacing_v_mm * rtk_field(ing / "geometry.xml", "SourceToIsocenterDistance") /
                         rtk_field(ing / "geometry.xml", "SourceToDetectorDistance");
    EXPECT_GE(v.size[2] * 8.0, axial - 1e-6) << out;
    EXPECT_LT((v.size[2] - 1) * 8.0, axial) << out;
  }
  EXPECT_GT(radius[1], 1.5 * radius[0]);  // the half fan's wider field of view
  // A non-square axial grid when asked.
  r = run_plain("--set fdk.size_x=30 --set fdk.size_y=20 --set fdk.size_z=6 --set fdk.spacing_xy_mm=10 fdk " +
                (dir_ / "ing").string() + " --out " + (dir_ / "rect.mha").string());
  ASSERT_EQ(r.code, 0) << r.out;
  const Volume rect = read_volume((dir_ / "rect.mha").string());
  EXPECT_EQ(rect.size[0], 30);
  EXPECT_EQ(rect.size[1], 20);
  EXPECT_EQ(rect.size[2], 6);
}

// restore.intensity_map auto and the half-fan TV weight on the half-fan phantom (an
// offset panel) from the full-scan FDK: no intensity map there, the image step under
// restore.refine_mu_half_fan, both named in the phase's summary; an explicit map and
// refine_mu_half_fan -1 are taken as given.
TEST(CliRestore, AutoMapAndHalfFanTvWeightOnAnOffsetPanel) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_cli_restore_hf_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  const std::string fast = "--set restore.levels=30 --set restore.max_iterations=2 --set restore.refine_iterations=2 "
                           "--set restore.refine_iterations_half_fan=2 ";
  Result r = run_plain("phantom --preset half-fan --set phase_bins=3 --out " + (d / "acq").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain(fast + "run " + (d / "acq").string() + " --out " + (d / "out").string() + " --phantom --prepare-only");
  ASSERT_EQ(r.code, 0) << r.out;
  const fs::path w = d / "out" / "work";
  r = run_plain(fast + "rerun " + w.string() + " --phase 1");
  ASSERT_EQ(r.code, 0) << r.out;
  const auto a = nlohmann::json::parse(std::ifstream(w / "recon" / "restored_01.json"));
  EXPECT_EQ(a["prior_kind"], "prior");
  EXPECT_EQ(a["intensity_map"]["mode"], "off") << "auto, from the scan's own FDK on an offset panel";
  EXPECT_DOUBLE_EQ(a["refine"]["mu"].get<double>(), 0.7) << a["refine"];
  EXPECT_DOUBLE_EQ(a["settings"]["refine_mu_half_fan"].get<double>(), 0.7);
  r = run_plain(fast + "--set restore.intensity_map=scale-offset --set restore.refine_mu_half_fan=-1 --set restore.refine_mu=0.4 "
                "rerun " + w.string() + " --phase 1");
  ASSERT_EQ(r.code, 0) << r.out;
  const auto b = nlohmann::json::parse(std::ifstream(w / "recon" / "restored_01.json"));
  EXPECT_EQ(b["intensity_map"]["mode"], "scale-offset");
  EXPECT_DOUBLE_EQ(b["refine"]["mu"].get<double>(), 0.4) << b["refine"];
  fs::remove_all(d);
}

// `ct4d align` on a phantom whose planning CT has the patient set up 6 mm left, 4 mm
// anterior and 5 mm superior of where the cone-beam scan has it: the alignment onto the
// full-scan FDK finds that shift beside the same phantom without it (the CT's breathing
// state against the FDK's average adds a shift of its own to both), and the aligned CT
// lies on the FDK's grid.
TEST(CliAlign, FindsThePlanningCtSetUpShift) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_cli_align_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  auto align = [&](const std::string& name, const std::string& shift) {
    const fs::path w = d / name;
    fs::create_directories(w);
    Result r = run_plain("phantom --preset tiny " + shift + " --out " + (w / "acq").string());
    EXPECT_EQ(r.code, 0) << r.out;
    r = run_plain("ingest " + (w / "acq").string() + " --out " + (w / "ing").string());
    EXPECT_EQ(r.code, 0) << r.out;
    r = run_plain("fdk " + (w / "ing").string() + " --out " + (w / "prior.mha").string());
    EXPECT_EQ(r.code, 0) << r.out;
    const std::string cmd = "align --ct " + (w / "ing" / "planning_ct.mha").string() + " --reference " + (w / "prior.mha").string() +
                            " --out " + (w / "prior_ct.mha").string();
    r = run_plain(cmd);
    EXPECT_EQ(r.code, 0) << r.out;
    EXPECT_TRUE(read_volume((w / "prior_ct.mha").string()).same_grid(read_volume((w / "prior.mha").string())));
    // Asked again without --force, it refuses to overwrite.
    EXPECT_NE(run_plain(cmd).code, 0);
    return nlohmann::json::parse(std::ifstream(w / "prior_ct.json"));
  };
  const auto j0 = align("plain", "");
  const auto j1 = align("shifted", "--set setup_shift_x_mm=6 --set setup_shift_y_mm=-4 --set setup_shift_z_mm=5");
  const double want[3] = {6, -4, 5};
  for (int a = 0; a < 3; ++a) {
    const double t0 = j0["translation_mm"][a].get<double>(), t1 = j1["translation_mm"][a].get<double>();
    EXPECT_NEAR(t1 - t0, want[a], 1.0) << "axis " << a << ": " << t1 << " with the shift, " << t0 << " without";
    EXPECT_NEAR(j1["rotation_deg"][a].get<double>(), 0.0, 1.0) << "axis " << a;
  }
  EXPECT_GT(j1["ncc_after"].get<double>(), j1["ncc_before"].get<double>() + 0.2);
  fs::remove_all(d);
}

// `ct4d run` with restore.prior planning-ct: the align stage runs before the phases
// (its record, the aligned CT and its JSON in the work folder), a phase's restore takes
// the aligned CT as its prior, and an acquisition without a planning CT is refused
// naming the setting.
TEST(CliAlign, RunRestoresFromTheAlignedPlanningCt) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_cli_run_ct_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  const std::string fast = "--set restore.prior=planning-ct --set restore.levels=30 --set restore.max_iterations=2 ";
  Result r = run_plain("phantom --preset tiny --set phase_bins=3 --out " + (d / "acq").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain(fast + "run " + (d / "acq").string() + " --out " + (d / "out").string() + " --phantom --prepare-only");
  ASSERT_EQ(r.code, 0) << r.out;
  const fs::path w = d / "out" / "work";
  EXPECT_TRUE(fs::exists(w / "recon" / "prior_ct.mha"));
  EXPECT_TRUE(fs::exists(w / "records" / "align_prior.json"));
  const auto a = nlohmann::json::parse(std::ifstream(w / "recon" / "prior_ct.json"));
  EXPECT_GT(a["ncc_after"].get<double>(), 0.5);
  r = run_plain(fast + "rerun " + w.string() + " --phase 1");
  ASSERT_EQ(r.code, 0) << r.out;
  const auto s = nlohmann::json::parse(std::ifstream(w / "recon" / "restored_01.json"));
  EXPECT_NE(s["prior"].get<std::string>().find("prior_ct.mha"), std::string::npos) << s["prior"];
  EXPECT_EQ(s["prior_kind"], "planning-ct");
  EXPECT_EQ(s["intensity_map"]["mode"], "scale") << "restore.intensity_map auto: a scale alone from a planning CT";
  EXPECT_DOUBLE_EQ(s["settings"]["refine_prior_tv"].get<double>(), 1.0) << "restore.refine_prior_tv -1: the change's TV from a planning CT";
  // The series says what it was made from (Derivation Description, 0008,2111).
  const fs::path series = d / "out" / "dicom" / "phase_01";
  ASSERT_TRUE(fs::is_directory(series));
  const std::string one = fs::directory_iterator(series)->path().string();
  const Result dump = Result{0, test::shell("dcmdump +L +P 0008,2111 " + one + " 2>&1")};
  if (test::have_program("dcmdump"))
    EXPECT_NE(dump.out.find("planning CT (rigidly aligned onto the full-scan FDK) deformed"), std::string::npos) << dump.out;
  // The same phase from the full-scan FDK: auto takes the scale and the offset there.
  r = run_plain("--set restore.prior=fdk --set restore.levels=30 --set restore.max_iterations=2 rerun " + w.string() +
                " --phase 1");
  ASSERT_EQ(r.code, 0) << r.out;
  const auto f = nlohmann::json::parse(std::ifstream(w / "recon" / "restored_01.json"));
  EXPECT_EQ(f["prior_kind"], "prior");  // the full-scan FDK
  EXPECT_EQ(f["intensity_map"]["mode"], "scale-offset") << "restore.intensity_map auto from the scan's own FDK";
  EXPECT_DOUBLE_EQ(f["settings"]["refine_prior_tv"].get<double>(), 0.0) << "restore.refine_prior_tv -1: the image's TV from the FDK";
  // No planning CT in the acquisition: refused before any phase, naming the setting.
  r = run_plain("phantom --preset tiny --set planning_ct=false --out " + (d / "acq2").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain(fast + "run " + (d / "acq2").string() + " --out " + (d / "out2").string() + " --phantom --prepare-only");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("restore.prior"), std::string::npos) << r.out;
  fs::remove_all(d);
}

// `ct4d run` with restore.prior planning-4dct on the tiny phantom with a cine 4D-CT that
// covers the scan's axial extent (a planning 4D-CT is longer than the CBCT's field, as
// the planning CT is): the cine sorting and the alignment of the chosen phase run as
// stages before the phases, every phase is restored from that phase and beats its FDK
// against the truth, the summaries, the report and the series name the prior and its
// phase; the 4D-CT's bins are the CBCT's (the chosen phase matches the truth of the same
// bin best); a run again redoes nothing, another phase redoes the alignment only; a phase
// the sorting has not, and an acquisition without a cine 4D-CT, are refused naming the
// setting.
TEST(CliAlign, RunRestoresFromAPhaseOfThePlanning4dCt) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_cli_run_4dct_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  const std::string fast =
      "--set restore.prior=planning-4dct --set sorting.bins=3 --set restore.levels=30 "
      "--set restore.max_iterations=6 ";
  Result r = run_plain(
      "phantom --preset tiny --set phase_bins=3 --set cine=true --set cine_z_from_mm=-120 "
      "--set cine_z_to_mm=120 --out " +
      (d / "acq").string());
  ASSERT_EQ(r.code, 0) << r.out;
  const std::string run_cmd = "run " + (d / "acq").string() + " --out " + (d / "out").string() + " --phantom";
  r = run_plain(fast + run_cmd);
  ASSERT_EQ(r.code, 0) << r.out;
  const fs::path w = d / "out" / "work";
  for (const char* rec : {"sort_cine", "align_prior_4dct"})
    EXPECT_TRUE(fs::exists(w / "records" / (std::string(rec) + ".json"))) << rec;
  // The default phase: end exhale, bin 3 / 2 = 1.
  const auto a = nlohmann::json::parse(std::ifstream(w / "recon" / "prior_4dct.json"));
  EXPECT_EQ(a["phase_bin"], 1);
  EXPECT_EQ(a["phase_bins"], 3);
  EXPECT_NE(a["ct"].get<std::string>().find("cine_phase_01.mha"), std::string::npos) << a["ct"];
  EXPECT_GT(a["ncc_after"].get<double>(), 0.5);
  const std::string words = "phase bin 1 of 3 (CT 33%) of the planning 4D-CT (rigidly aligned onto the full-scan FDK)";
  for (int k = 0; k < 3; ++k) {
    const auto s = nlohmann::json::parse(std::ifstream(w / "recon" / ("restored_0" + std::to_string(k) + ".json")));
    EXPECT_NE(s["prior"].get<std::string>().find("prior_4dct.mha"), std::string::npos) << s["prior"];
    EXPECT_EQ(s["prior_kind"], "planning-4dct");
    EXPECT_DOUBLE_EQ(s["settings"]["refine_prior_tv"].get<double>(), 1.0);
    EXPECT_EQ(s["prior_4dct_bin"], 1);
    EXPECT_EQ(s["prior_description"], words);
  }
  const auto rep = nlohmann::json::parse(std::ifstream(d / "out" / "report.json"));
  EXPECT_EQ(rep["prior"]["setting"], "planning-4dct");
  EXPECT_EQ(rep["prior"]["description"], words);
  EXPECT_EQ(rep["prior"]["planning_4dct_phase"]["bin"], 1);
  // Against the truth (scripts/report.py; skipped where python3 with numpy is not there).
  const auto& q = rep["quality"];
  if (q.value("kind", std::string()) != "data residuals") {
    ASSERT_EQ(q["phases"].size(), 3u) << q.dump();
    EXPECT_EQ(q["prior"]["name"], words);
    int best = -1;
    double best_ncc = -1;
    for (const auto& e : q["phases"]) {
      const int k = e["bin"].get<int>();
      const double fdk = e["fdk"]["ncc"].get<double>(), prior = e["prior"]["ncc"].get<double>(),
                   restored = e["restored"]["ncc"].get<double>();
      std::printf("phase %d: NCC FDK %.3f, 4D-CT prior %.3f, restored %.3f\n", k, fdk, prior, restored);
      EXPECT_GT(restored, fdk + 0.05) << "phase " << k;
      // The deformation, not the prior alone: the phases other than the prior's own nearer
      // their truth than the prior by a margin. The prior's own phase keeps the prior's
      // quality: there the image step's TV on the change from the warped prior
      // (restore.refine_prior_tv, 1 from a 4D-CT's phase) keeps it from taking the CBCT's
      // noise and scatter, which the CT has not, for the phase. Aligned on the bone the
      // 4D-CT's own phase is 0.985 against its truth at 4 mm; the restore gives 0.988 there
      // (0.971 with the TV on the image alone, bench/RESULTS.md).
      EXPECT_GT(restored, prior + (k == 1 ? -0.005 : 0.02)) << "phase " << k;
      if (prior > best_ncc) best = k, best_ncc = prior;
    }
    EXPECT_EQ(best, 1) << "the 4D-CT's bin 1 matches the truth of the CBCT's bin 1 best";
  }
  // The series say what they were made from (Derivation Description, 0008,2111).
  const fs::path series = d / "out" / "dicom" / "phase_02";
  ASSERT_TRUE(fs::is_directory(series));
  if (test::have_program("dcmdump")) {
    const std::string one = fs::directory_iterator(series)->path().string();
    const std::string dump = test::shell("dcmdump +L +P 0008,2111 " + one + " 2>&1");
    EXPECT_NE(dump.find(words + " deformed"), std::string::npos) << dump;
  }
  // Again: nothing redone. Another 4D-CT phase: the alignment again, the cine sorting reused.
  r = run_plain(fast + run_cmd);
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_EQ(r.out.find(", running"), std::string::npos) << r.out;
  r = run_plain(fast + "--set restore.prior_4dct_phase=0 " + run_cmd + " --prepare-only");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("sort_cine: up to date"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("align_prior_4dct: inputs or settings changed, running"), std::string::npos) << r.out;
  EXPECT_EQ(nlohmann::json::parse(std::ifstream(w / "recon" / "prior_4dct.json"))["phase_bin"], 0);
  r = run_plain(fast + "--set restore.prior_4dct_phase=3 " + run_cmd + " --prepare-only");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("restore.prior_4dct_phase"), std::string::npos) << r.out;
  // No cine 4D-CT in the acquisition: refused before any phase, naming the setting and the input.
  r = run_plain("phantom --preset tiny --set views=40 --out " + (d / "acq2").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain(fast + "run " + (d / "acq2").string() + " --out " + (d / "out2").string() +
                " --phantom --prepare-only");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("restore.prior = planning-4dct"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("no cine 4D-CT"), std::string::npos) << r.out;
  fs::remove_all(d);
}

// restore.prior planning-4dct with the tiny phantom's own cine 4D-CT, which covers only
// -40..40 mm of the scan's axial extent: the alignment counts only the overlap (its
// correlation passes align.min_overlap and align.min_correlation), the aligned prior is
// the full-scan FDK, mapped onto the CT's values, outside the 4D-CT's extent (finite, not
// zero in the body), and the JSON says how much; asked for more overlap than the 4D-CT
// has, ct4d align refuses naming the file, the setting and the phase.
TEST(CliAlign, AlignsAPlanning4dCtShorterThanTheScan) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_cli_align_short_" + std::to_string(::getpid()));
  fs::remove_all(d);
  fs::create_directories(d);
  const std::string fast = "--set restore.prior=planning-4dct --set sorting.bins=3 ";
  Result r = run_plain("phantom --preset tiny --set phase_bins=3 --set cine=true --out " + (d / "acq").string());
  ASSERT_EQ(r.code, 0) << r.out;
  r = run_plain(fast + "run " + (d / "acq").string() + " --out " + (d / "out").string() + " --phantom --prepare-only");
  ASSERT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("phase bin 1 of 3 of the planning 4D-CT onto"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("filled from the reference"), std::string::npos) << r.out;
  const fs::path w = d / "out" / "work";
  const auto a = nlohmann::json::parse(std::ifstream(w / "recon" / "prior_4dct.json"));
  std::printf("4D-CT of -40..40 mm: correlation %.3f -> %.3f, overlap %.3f, %.3f of the voxels from the FDK\n",
              a["ncc_before"].get<double>(), a["ncc_after"].get<double>(), a["overlap_after"].get<double>(),
              a["filled_from_reference"]["fraction"].get<double>());
  EXPECT_GT(a["ncc_after"].get<double>(), 0.5);
  const double overlap = a["overlap_after"].get<double>();
  EXPECT_GT(overlap, 0.2);
  EXPECT_LT(overlap, 0.8);
  const auto& fill = a["filled_from_reference"];
  EXPECT_GT(fill["fraction"].get<double>(), 0.2);
  EXPECT_GT(fill["seam_voxels"].get<std::int64_t>(), 0);
  const double scale = fill["scale"].get<double>(), offset = fill["offset_per_mm"].get<double>();
  const Volume fdk = read_volume(a["reference"].get<std::string>()), prior = read_volume((w / "recon" / "prior_4dct.mha").string());
  ASSERT_TRUE(prior.same_grid(fdk));
  const float body = 0.3f * *std::max_element(fdk.data.begin(), fdk.data.end());
  std::int64_t outside = 0, outside_body = 0;
  for (std::int64_t k = 0; k < fdk.size[2]; ++k) {
    if (std::abs(fdk.world(0, 0, static_cast<double>(k))[2]) < 60) continue;  // the 4D-CT, its seam, a set-up shift
    for (std::int64_t j = 0; j < fdk.size[1]; ++j)
      for (std::int64_t i = 0; i < fdk.size[0]; ++i) {
        const float v = prior.at(i, j, k);
        ASSERT_TRUE(std::isfinite(v));
        ASSERT_NEAR(v, scale * fdk.at(i, j, k) + offset, 1e-6) << i << " " << j << " " << k;
        ++outside;
        outside_body += fdk.at(i, j, k) > body && v > 0.5f * body;
      }
  }
  EXPECT_GT(outside, 0);
  EXPECT_GT(outside_body, outside / 20);
  for (float v : prior.data) ASSERT_TRUE(std::isfinite(v));
  // The CT's weight beside the prior (what a HU fit against it leaves out): 0 where filled.
  ASSERT_EQ(fill.value("ct_weight", std::string()), "prior_4dct_ct_weight.mha");
  const Volume weight = read_volume((w / "recon" / "prior_4dct_ct_weight.mha").string());
  ASSERT_TRUE(weight.same_grid(fdk));
  std::int64_t zero = 0;
  for (float v : weight.data) zero += v == 0.f;
  EXPECT_NEAR(static_cast<double>(zero) / weight.voxel_count(), fill["fraction"].get<double>(), 1e-9);
  r = run_plain("--set align.min_overlap=0.9 align --ct " + a["ct"].get<std::string>() + " --reference " +
                a["reference"].get<std::string>() + " --out " + (d / "again.mha").string());
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_NE(r.out.find("align.min_overlap 0.9"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("phase bin 1 of 3 of the planning 4D-CT"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("cine_phase_01.mha"), std::string::npos) << r.out;
  fs::remove_all(d);
}
