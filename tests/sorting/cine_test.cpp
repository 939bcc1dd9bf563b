// The cine 4D-CT written by the phantom (DICOM CT images with acquisition times over
// several couch positions): body-area curve against the true breathing state, and the
// phase volumes against an ideal sorting by the true phase.

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include "ct4d/phantom/acquisition.hpp"
#include "ct4d/ingest.hpp"
#include "ct4d/sorting.hpp"
#include "synthetic.hpp"
#include "test_util.hpp"

namespace ct4d::sorting {
namespace {

struct TruthRow {
  double z, acq_time, s, phase;
  int position;
};

std::map<std::pair<long long, long long>, TruthRow> read_truth(const std::string& path) {
  std::ifstream f(path);
  std::string line;
  std::getline(f, line);
  std::map<std::pair<long long, long long>, TruthRow> out;
  while (std::getline(f, line)) {
    std::stringstream ss(line);
    std::string c[9];
    for (auto& x : c) std::getline(ss, x, ',');
    TruthRow r{std::stod(c[3]), std::stod(c[5]), std::stod(c[6]), std::stod(c[8]), std::stoi(c[1])};
    out[{std::llround(r.acq_time * 1000), std::llround(r.z * 100)}] = r;
  }
  return out;
}

TEST(SortingCine, BodyAreaFollowsBreathingAndPhaseVolumesMatchTruth) {
  namespace fs = std::filesystem;
  const fs::path dir = test::fresh_temp("ct4d", "sorting_cine");
  auto spec = phantom::preset("tiny");
  spec.cine = true;
  spec.planning_ct = false;
  spec.truth_dvf = false;
  spec.views = 20;
  spec.write_vxp = false;
  phantom::write_acquisition(spec, dir.string());
  auto images = ingest::read_cine_ct_dir((dir / "cine_4dct").string()).images;
  const auto truth = read_truth((dir / "truth" / "cine.csv").string());
  ASSERT_EQ(images.size(), truth.size());
  std::vector<const TruthRow*> tr;
  for (const auto& im : images) {
    const auto it = truth.find({std::llround(im.acquisition_time_s * 1000), std::llround(im.slice_location_mm * 100)});
    ASSERT_NE(it, truth.end()) << im.file;
    tr.push_back(&it->second);
  }
  const auto sig = cine_body_area_signal(images);
  // Couch positions found from the time gaps agree with the truth's.
  int positions = 0;
  for (std::size_t i = 0; i < images.size(); ++i) {
    EXPECT_EQ(images[i].couch_position, tr[i]->position);
    positions = std::max(positions, images[i].couch_position + 1);
  }
  EXPECT_GE(positions, 3);
  // The curve against the true state at the same times.
  std::map<long long, double> s_at;
  for (const auto* t : tr) s_at[std::llround(t->acq_time * 1000)] = t->s;
  std::vector<double> a, b;
  for (std::size_t i = 0; i < sig.size(); ++i) {
    a.push_back(sig.value[i]);
    b.push_back(s_at.at(std::llround(sig.time_s[i] * 1000)));
  }
  // The truth's state minus its mean per couch position (the curve is mean-zero per position).
  std::map<int, std::pair<double, int>> pm;
  std::vector<int> pos_of(sig.size());
  for (std::size_t i = 0; i < sig.size(); ++i) {
    for (std::size_t k = 0; k < images.size(); ++k)
      if (std::llround(images[k].acquisition_time_s * 1000) == std::llround(sig.time_s[i] * 1000)) {
        pos_of[i] = images[k].couch_position;
        break;
      }
    pm[pos_of[i]].first += b[i];
    pm[pos_of[i]].second += 1;
  }
  for (std::size_t i = 0; i < sig.size(); ++i) b[i] -= pm[pos_of[i]].first / pm[pos_of[i]].second;
  double ma = 0, mb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    ma += a[i] / a.size();
    mb += b[i] / b.size();
  }
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    sab += (a[i] - ma) * (b[i] - mb);
    saa += (a[i] - ma) * (a[i] - ma);
    sbb += (b[i] - mb) * (b[i] - mb);
  }
  const double r = sab / std::sqrt(saa * sbb);
  // Phases and volumes.
  const auto m = find_extrema(sig);
  if (std::getenv("CT4D_SORT_DEBUG")) {
    for (std::size_t i = 0; i < sig.size(); ++i)
      std::printf("sig %.2f %.2f %.3f fl %u\n", sig.time_s[i], sig.value[i], b[i], sig.flags[i]);
    for (const auto& e : m.extrema) std::printf("ext %.2f %d seg %d\n", e.time_s, e.peak, e.segment);
  }
  std::vector<double> pe;
  for (std::size_t i = 0; i < images.size(); ++i)
    pe.push_back(
        testing::phase_distance(phase_at(m, images[i].acquisition_time_s, PhaseMethod::kLinear), tr[i]->phase));
  std::vector<std::vector<std::int64_t>> chosen;
  const auto vols = cine_phase_volumes(images, m, 10, PhaseMethod::kLinear, &chosen);
  ASSERT_EQ(vols.size(), 10u);
  // Ideal: per bin and slice location, the image whose TRUE phase is nearest the centre.
  double worst_mean_abs = 0;
  std::vector<double> chosen_err;
  for (int bin = 0; bin < 10; ++bin) {
    const double centre = (bin + 0.5) / 10;
    double sum_abs = 0;
    std::size_t n = 0;
    for (std::size_t k = 0; k < chosen[bin].size(); ++k) {
      const auto& ours = images[chosen[bin][k]];
      std::int64_t ideal = -1;
      double bd = 1e9;
      for (std::size_t i = 0; i < images.size(); ++i) {
        if (std::llround(images[i].slice_location_mm * 100) != std::llround(ours.slice_location_mm * 100)) continue;
        const double d = testing::phase_distance(tr[i]->phase, centre);
        if (d < bd) {
          bd = d;
          ideal = static_cast<std::int64_t>(i);
        }
      }
      chosen_err.push_back(testing::phase_distance(tr[chosen[bin][k]]->phase, centre) - bd);
      for (std::size_t p = 0; p < ours.hu.size(); ++p) {
        sum_abs += std::abs(ours.hu[p] - images[ideal].hu[p]);
        ++n;
      }
    }
    worst_mean_abs = std::max(worst_mean_abs, sum_abs / n);
  }
  std::printf(
      "cine: %zu images, %d couch positions, %zu curve samples; r(body area, true state) %.4f; phase error "
      "median %.4f p95 %.4f; chosen-vs-ideal phase excess median %.4f p95 %.4f; worst bin mean |HU diff| "
      "%.2f; quality %.2f, period %.2f s\n",
      images.size(), positions, sig.size(), r, testing::quantile(pe, 0.5), testing::quantile(pe, 0.95),
      testing::quantile(chosen_err, 0.5), testing::quantile(chosen_err, 0.95), worst_mean_abs, m.quality,
      m.median_period_s);
  EXPECT_GE(r, 0.95);
  EXPECT_LE(testing::quantile(pe, 0.5), 0.03);
  EXPECT_LE(testing::quantile(chosen_err, 0.95), 0.06);
  EXPECT_LE(worst_mean_abs, 15.0);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace ct4d::sorting
