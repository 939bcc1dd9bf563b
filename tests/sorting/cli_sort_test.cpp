// `ct4d sort` end to end on the phantom: write the acquisition (HND, VXP with its ttlin
// window), ingest it, sort it; phases against the truth, outputs present.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "commands.hpp"
#include "ct4d/phantom/acquisition.hpp"
#include "ct4d/sorting.hpp"
#include "synthetic.hpp"

namespace ct4d::sorting {
namespace {

namespace fs = std::filesystem;

std::vector<double> truth_phase(const fs::path& views_csv) {
  std::ifstream f(views_csv);
  std::string line;
  std::getline(f, line);
  std::vector<std::string> head;
  {
    std::stringstream ss(line);
    std::string c;
    while (std::getline(ss, c, ',')) head.push_back(c);
  }
  const int col = static_cast<int>(std::find(head.begin(), head.end(), "phase") - head.begin());
  EXPECT_LT(col, static_cast<int>(head.size())) << "truth/views.csv has no phase column: " << line;
  std::vector<double> out;
  while (std::getline(f, line)) {
    std::stringstream ss(line);
    std::string c;
    for (int i = 0; std::getline(ss, c, ','); ++i)
      if (i == col) out.push_back(std::stod(c));
  }
  return out;
}

class SortingCli : public ::testing::TestWithParam<std::string> {};

TEST_P(SortingCli, PhantomThroughIngestAndSort) {
  const std::string preset = GetParam();
  const fs::path dir = fs::path(::testing::TempDir()) / ("ct4d_sort_cli_" + preset);
  fs::remove_all(dir);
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
  EXPECT_NE(buf.str().find("\"method\": \"ttlin\""), std::string::npos);
  if (preset == "tiny") {
    // The body-area signal through the same files, judged over the views it bins. (The
    // irregular preset at this preset's 2 views/s and 3.1 mm pixels bins 35 views at a
    // p95 of 0.051; phantom_test holds the irregular case at 6 views/s, 2 mm pixels.)
    pipeline::SortArgs sb = sa;
    sb.out = (dir / "sorted_body").string();
    sb.signal = "body-area";
    sb.cine.clear();
    ASSERT_EQ(pipeline::run_sort(ctx, sb), 0);
    const auto tb = read_phase_csv((dir / "sorted_body" / "phases.csv").string());
    std::vector<double> eb;
    for (std::size_t i = 0; i < truth.size(); ++i)
      if (tb.rows[i].bin >= 0) eb.push_back(testing::phase_distance(tb.rows[i].phase, truth[i]));
    std::printf("%s: body-area over %zu binned views: median %.4f p95 %.4f\n", preset.c_str(), eb.size(),
                testing::quantile(eb, 0.5), testing::quantile(eb, 0.95));
    EXPECT_LE(testing::quantile(eb, 0.5), 0.02);
    EXPECT_LE(testing::quantile(eb, 0.95), 0.05);
    EXPECT_GE(eb.size(), truth.size() / 3);
  }
  if (!std::getenv("CT4D_SORT_KEEP")) fs::remove_all(dir);
}

INSTANTIATE_TEST_SUITE_P(Presets, SortingCli, ::testing::Values("tiny", "irregular", "few-views", "short-arc"));

}  // namespace
}  // namespace ct4d::sorting
