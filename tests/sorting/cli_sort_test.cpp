// `ct4d sort` end to end on the phantom: write the acquisition (HND, VXP with its ttlin
// window), ingest it, sort it; phases against the truth, outputs present.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/phantom/acquisition.hpp"
#include "ct4d/sorting.hpp"
#include "test_util.hpp"
#include "synthetic.hpp"

namespace ct4d::sorting {
namespace {

namespace fs = std::filesystem;

std::vector<double> truth_column(const fs::path& views_csv, const std::string& name) {
  std::ifstream f(views_csv);
  std::string line;
  std::getline(f, line);
  std::vector<std::string> head;
  {
    std::stringstream ss(line);
    std::string c;
    while (std::getline(ss, c, ',')) head.push_back(c);
  }
  const int col = static_cast<int>(std::find(head.begin(), head.end(), name) - head.begin());
  EXPECT_LT(col, static_cast<int>(head.size())) << "truth/views.csv has no " << name << " column: " << line;
  std::vector<double> out;
  while (std::getline(f, line)) {
    std::stringstream ss(line);
    std::string c;
    for (int i = 0; std::getline(ss, c, ','); ++i)
      if (i == col) out.push_back(std::stod(c));
  }
  return out;
}

std::vector<double> truth_phase(const fs::path& views_csv) {
  return truth_column(views_csv, "phase");
}
std::vector<bool> truth_irregular(const fs::path& views_csv) {
  std::vector<bool> out;
  for (double v : truth_column(views_csv, "irregular")) out.push_back(v != 0);
  return out;
}

class SortingCli : public ::testing::TestWithParam<std::string> {};

TEST_P(SortingCli, PhantomThroughIngestAndSort) {
  const std::string preset = GetParam();
  const fs::path dir = test::fresh_temp("ct4d_sort_cli", preset);
  auto spec = phantom::preset(preset);
  spec.cine = preset == "tiny";
  spec.planning_ct = false;
  spec.truth_dvf = false;
  spec.truth_nx = spec.truth_ny = 16;
  spec.truth_nz = 12;
  spec.truth_spacing_mm = 16;
  phantom::write_acquisition(spec, (dir / "acq").string());
  pipeline::Context ctx;
  ctx.settings.set("sorting.bin_policy", "ignore", "test");
  pipeline::IngestArgs ia;
  ia.acquisition = (dir / "acq").string();
  ia.out = (dir / "ingested").string();
  ASSERT_EQ(pipeline::run_ingest(ctx, ia), 0);
  pipeline::SortArgs sa;
  sa.input = ia.out;
  sa.out = (dir / "sorted").string();
  if (spec.cine) sa.cine = (dir / "acq" / "cine_4dct").string();
  ASSERT_EQ(pipeline::run_sort(ctx, sa), 0);
  for (const char* f : {"phases.csv", "sort.png", "sort.json"}) EXPECT_TRUE(fs::exists(dir / "sorted" / f)) << f;
  if (spec.cine)
    for (const char* f : {"cine_phase_00.mha", "cine_phase_09.mha", "cine_phases.csv", "cine_sort.png"})
      EXPECT_TRUE(fs::exists(dir / "sorted" / f)) << f;
  const auto table = read_phase_csv((dir / "sorted" / "phases.csv").string());
  const auto truth = truth_phase(dir / "acq" / "truth" / "views.csv");
  ASSERT_EQ(truth.size(), table.rows.size());
  std::vector<double> e;
  for (std::size_t i = 0; i < truth.size(); ++i)
    if (!(table.rows[i].flags & kSignalIrregular)) e.push_back(testing::phase_distance(table.rows[i].phase, truth[i]));
  std::ifstream js(dir / "sorted" / "sort.json");
  std::stringstream buf;
  buf << js.rdbuf();
  std::printf("%s: %zu views, RPM phase error median %.4f p95 %.4f\n%s\n", preset.c_str(), e.size(),
              testing::quantile(e, 0.5), testing::quantile(e, 0.95), buf.str().substr(0, 900).c_str());
  EXPECT_LE(testing::quantile(e, 0.5), 0.02);
  EXPECT_LE(testing::quantile(e, 0.95), 0.05);
  EXPECT_NE(buf.str().find("\"method\": \"ingest\""), std::string::npos);  // the one sync, ingest's
  EXPECT_NE(buf.str().find("\"signal\": \"rpm\""), std::string::npos);
  // A sorting is not replaced without --force.
  EXPECT_THROW(pipeline::run_sort(ctx, sa), InputError);
  {
    pipeline::SortArgs again = sa;
    again.force = true;
    again.cine.clear();
    EXPECT_EQ(pipeline::run_sort(ctx, again), 0);
  }
  {
    // The body-area signal agrees with the RPM on every preset (measured 0.995-0.998;
    // the short arc's was 0.34 while all angle harmonics were removed over its 40 deg).
    const std::string key = "\"rpm/row-pca\": ";
    const auto at = buf.str().find(key);
    ASSERT_NE(at, std::string::npos) << "sort.json has no rpm/row-pca correlation";
    EXPECT_GT(std::stod(buf.str().substr(at + key.size(), 12)), 0.95) << preset;
  }
  if (preset != "few-views" && preset != "short-arc") {
    // The body-area signal (the default region: attenuation per detector row) through
    // the same files, judged over every view outside the truth's irregular cycles and
    // over the views it bins. Measured (all views / binned): tiny 0.005, 0.026 / 0.004,
    // 0.014; irregular 0.012, 0.033 / 0.012, 0.028; truncation 0.005, 0.034 / 0.004,
    // 0.013; half-fan p95 0.030 / 0.016; low-dose 0.024 / 0.018. (The short arc's 1.7
    // cycles and the few-views preset's 40 views are mostly extrapolated: not judged.)
    pipeline::SortArgs sb = sa;
    sb.out = (dir / "sorted_body").string();
    sb.signal = "row-pca";
    sb.cine.clear();
    ASSERT_EQ(pipeline::run_sort(ctx, sb), 0);
    const auto tb = read_phase_csv((dir / "sorted_body" / "phases.csv").string());
    {
      std::ifstream jb(dir / "sorted_body" / "sort.json");
      std::stringstream b;
      b << jb.rdbuf();
      EXPECT_NE(b.str().find("\"signal\": \"row-pca\""), std::string::npos) << "the report names the signal";
    }
    const auto irregular = truth_irregular(dir / "acq" / "truth" / "views.csv");
    ASSERT_EQ(irregular.size(), truth.size());
    // Views of the truth's irregular cycles that keep a bin (the pause, held at end
    // exhale; a deep breath within the normal range) are judged by their anatomy: the
    // truth's state lies within what regular breaths reach. Their truth phase runs on
    // linearly through a pause, so they are not judged by it.
    const auto state = truth_column(dir / "acq" / "truth" / "views.csv", "state_s");
    double s_max = 0;
    for (std::size_t i = 0; i < truth.size(); ++i)
      if (!irregular[i]) s_max = std::max(s_max, state[i]);
    std::vector<double> eb, ea;
    for (std::size_t i = 0; i < truth.size(); ++i) {
      const double d = std::isfinite(tb.rows[i].phase) ? testing::phase_distance(tb.rows[i].phase, truth[i]) : 0.5;
      if (!irregular[i]) ea.push_back(d);
      if (tb.rows[i].bin >= 0 && !irregular[i]) eb.push_back(d);
      if (tb.rows[i].bin >= 0 && irregular[i]) EXPECT_LE(state[i], 1.2 * s_max) << "view " << i << " of a deep breath binned";
    }
    std::printf(
        "%s: body-area over %zu regular views: median %.4f p95 %.4f; over %zu binned views: median %.4f p95 %.4f\n",
        preset.c_str(), ea.size(), testing::quantile(ea, 0.5), testing::quantile(ea, 0.95), eb.size(),
        testing::quantile(eb, 0.5), testing::quantile(eb, 0.95));
    EXPECT_LE(testing::quantile(ea, 0.5), 0.02);
    EXPECT_LE(testing::quantile(ea, 0.95), 0.05);
    EXPECT_LE(testing::quantile(eb, 0.5), 0.02);
    EXPECT_LE(testing::quantile(eb, 0.95), 0.05);
    EXPECT_GE(eb.size(), truth.size() / 2);
  }
  if (!std::getenv("CT4D_SORT_KEEP")) fs::remove_all(dir);
}

INSTANTIATE_TEST_SUITE_P(Presets, SortingCli,
                         ::testing::Values("tiny", "irregular", "few-views", "short-arc", "large-motion", "truncation",
                                           "bad-pixels", "half-fan", "low-dose"));

// The two ways to a phase from the RPM trace, measured on the irregular phantom (one
// deep breath, a 4 s end-exhale pause, a 1.5 s tracking loss; 404 views): the share of
// binned views in regular cycles that land in their true bin. Measured: device phase
// 99.6% (276/277), linear between end inhales 82.8% (212/256); the default (auto) takes
// the device phase where the trace has one.
TEST(SortingCliPhaseMethod, DevicePhaseBeatsLinearBetweenPeaksOnTheIrregularPhantom) {
  const fs::path dir = test::fresh_temp("ct4d_sort_cli", "phase_method");
  auto spec = phantom::preset("irregular");
  spec.views = 404;
  spec.planning_ct = false;
  spec.truth_dvf = false;
  spec.truth_nx = spec.truth_ny = 16;
  spec.truth_nz = 12;
  spec.truth_spacing_mm = 16;
  phantom::write_acquisition(spec, (dir / "acq").string());
  pipeline::Context ctx;
  pipeline::IngestArgs ia;
  ia.acquisition = (dir / "acq").string();
  ia.out = (dir / "ingested").string();
  ASSERT_EQ(pipeline::run_ingest(ctx, ia), 0);
  const auto truth_bin = truth_column(dir / "acq" / "truth" / "views.csv", "bin");
  const auto irregular = truth_irregular(dir / "acq" / "truth" / "views.csv");
  auto right_share = [&](const std::string& method) {
    pipeline::Context c = ctx;
    c.settings.set("sorting.phase_method", method, "test");
    pipeline::SortArgs sa;
    sa.input = ia.out;
    sa.out = (dir / ("sorted_" + method)).string();
    EXPECT_EQ(pipeline::run_sort(c, sa), 0);
    const auto t = read_phase_csv(sa.out + "/phases.csv");
    std::size_t n = 0, right = 0;
    for (std::size_t i = 0; i < t.rows.size(); ++i) {
      if (t.rows[i].bin < 0 || irregular[i]) continue;
      ++n;
      right += t.rows[i].bin == static_cast<int>(truth_bin[i]) ? 1 : 0;
    }
    std::printf("phase method %s: %zu/%zu binned views of regular cycles in their true bin\n", method.c_str(), right, n);
    return n ? static_cast<double>(right) / n : 0.0;
  };
  const double device = right_share("device"), linear = right_share("linear"), dflt = right_share("auto");
  EXPECT_GE(device, 0.97);
  EXPECT_GT(device, linear + 0.05);
  EXPECT_EQ(dflt, device);
  if (!std::getenv("CT4D_SORT_KEEP")) fs::remove_all(dir);
}

}  // namespace
}  // namespace ct4d::sorting
