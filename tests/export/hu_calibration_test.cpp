// The HU map from the data: the air and soft-tissue peaks of the full-scan image pinned
// to -1000 and +20 HU (the phantom's body), on the thorax phantom with a 2% attenuation
// scale error and a 10 HU offset (what a fixed constant turns into +30 HU of error) and
// noise; the fixed map where no peak can be found; bad input refused.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "ct4d/core/errors.hpp"
#include "ct4d/hu_calibration.hpp"
#include "ct4d/phantom/model.hpp"

namespace ct4d::exporter {
namespace {

constexpr double kMuW = phantom::kMuWaterPerMm;

/// The phantom thorax voxelised on a grid wider than the body (air around it), scaled by
/// `scale` and offset by `offset` (1/mm), with Gaussian noise of `sigma_hu` nominal HU.
Volume image(double scale, double offset, double sigma_hu) {
  Volume v = Volume::centred(96, 96, 24, {4.5, 4.5, 5});
  phantom::Thorax t;
  phantom::voxelise(t.at(phantom::BreathingState{}), v, 1);
  std::mt19937 g(3);
  std::normal_distribution<double> n(0, sigma_hu * kMuW / 1000);
  for (float& x : v.data) x = static_cast<float>(scale * x + offset + n(g));
  return v;
}

double mean_hu(const Volume& hu, const Volume& truth, double lo_mu, double hi_mu) {
  double s = 0, c = 0;
  for (std::size_t i = 0; i < hu.data.size(); ++i)
    if (truth.data[i] >= lo_mu && truth.data[i] <= hi_mu) s += hu.data[i], c += 1;
  return s / c;
}

TEST(HuCalibration, DataPinsAirAndTissueWhereTheFixedConstantIsOff) {
  const Volume truth = image(1.0, 0.0, 0.0);
  const Volume mu = image(1.02, 0.0002, 15.0);  // 2% scale, +10 HU offset, 15 HU noise
  const HuMap fixed = hu_map_fixed(kMuW);
  const HuMap data = hu_map_from_data(mu, kMuW);
  ASSERT_EQ(data.method, "data") << data.note;
  std::printf("%s\n%s\n", describe(fixed).c_str(), describe(data).c_str());
  const Volume hf = apply_hu_map(mu, fixed), hd = apply_hu_map(mu, data);
  // The body's soft tissue (truth +20 HU) and the air around the body.
  const double body = phantom::mu_from_hu(20.0), lo = 0.999 * body, hi = 1.001 * body;
  const double wf = mean_hu(hf, truth, lo, hi) - 20.0, wd = mean_hu(hd, truth, lo, hi) - 20.0;
  const double af = mean_hu(hf, truth, -1e-9, 1e-9), ad = mean_hu(hd, truth, -1e-9, 1e-9);
  std::printf("body error: fixed %+.1f HU, data %+.1f HU; air: fixed %+.1f, data %+.1f\n", wf, wd, af, ad);
  EXPECT_GT(std::abs(wf), 25.0);  // the fixed constant: 1.02 x 1020 - 1000 + 10 - 20 = +30 HU
  EXPECT_LT(std::abs(wd), 3.0);
  EXPECT_NEAR(ad, -1000.0, 3.0);
  EXPECT_NEAR(data.fixed_tissue_hu, wf + 20.0, 3.0);  // the report says what the constant would have done
  EXPECT_THROW(hu_map_from_data(mu, kMuW, 400.0), InvalidArgument);
}

TEST(HuCalibration, FallsBackToTheFixedMapWithItsReason) {
  Volume flat = Volume::centred(40, 40, 10, {1, 1, 1});
  flat.data.assign(flat.voxel_count(), static_cast<float>(kMuW));  // tissue only: no air peak
  const HuMap m = hu_map_from_data(flat, kMuW);
  EXPECT_EQ(m.method, "fixed");
  EXPECT_NE(m.note.find("air"), std::string::npos) << m.note;
  EXPECT_NE(describe(m).find("not used"), std::string::npos);
  Volume tiny = Volume::centred(5, 5, 5, {1, 1, 1});
  tiny.data.assign(tiny.voxel_count(), 0.f);
  EXPECT_EQ(hu_map_from_data(tiny, kMuW).method, "fixed");
  // Non-finite voxels are left out of the histogram, not propagated into the map.
  Volume nan = image(1.0, 0.0, 10.0);
  for (std::size_t i = 0; i < nan.data.size(); i += 7) nan.data[i] = std::numeric_limits<float>::quiet_NaN();
  const HuMap n = hu_map_from_data(nan, kMuW);
  EXPECT_EQ(n.method, "data") << n.note;
  EXPECT_TRUE(std::isfinite(n.slope) && std::isfinite(n.intercept));
  EXPECT_THROW(hu_map_fixed(0), InvalidArgument);
  EXPECT_THROW(apply_hu_map(flat, HuMap{}), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::exporter

namespace ct4d::exporter {
namespace {

// The map to the planning CT: the cone-beam image off by 3% in scale and +15 HU, with
// noise; the CT (1/mm, as ingest writes it) on the same grid, with 5% of its voxels
// replaced by a misplaced structure (breathing, edges). The fit recovers the true map
// and trims the misfits; other grids and no body are refused.
TEST(HuCalibration, PlanningCtFitsTheMapInsideTheBody) {
  const Volume ct = image(1.0, 0.0, 5.0);
  const Volume mu = image(1.03, 0.0003, 15.0);
  Volume ct_off = ct;
  std::mt19937 g(5);
  std::uniform_int_distribution<std::size_t> u(0, ct.data.size() - 1);
  for (int i = 0; i < static_cast<int>(ct.data.size() / 20); ++i) ct_off.data[u(g)] = static_cast<float>(phantom::mu_from_hu(900));
  const HuMap m = hu_map_from_planning_ct(mu, ct_off, kMuW);
  EXPECT_EQ(m.method, "planning-ct");
  std::printf("%s\n", describe(m).c_str());
  // HU of the CT = 1000 (x - mu_w) / mu_w with x = (mu - 0.0003) / 1.03.
  const double slope = 1000 / (kMuW * 1.03), intercept = -1000 - slope * 0.0003;
  EXPECT_NEAR(m.slope / slope, 1.0, 0.01);
  EXPECT_NEAR(m.intercept, intercept, 8.0);
  EXPECT_LT(m.fit_rms_hu, 25.0);
  EXPECT_GT(m.fit_voxels, 1000);
  const Volume hu = apply_hu_map(mu, m);
  const double body = phantom::mu_from_hu(20.0);
  EXPECT_NEAR(mean_hu(hu, ct, 0.999 * body, 1.001 * body), 20.0, 3.0);
  Volume other = Volume::centred(10, 10, 10, {1, 1, 1});
  EXPECT_THROW(hu_map_from_planning_ct(mu, other, kMuW), InvalidArgument);
  Volume air = ct;
  for (float& x : air.data) x = 0.f;
  EXPECT_THROW(hu_map_from_planning_ct(mu, air, kMuW), InvalidArgument);
}

// A CT shorter than the cone-beam image, its grid filled from that image beyond its
// extent (ct4d align): the fill is a map of the cone-beam image of its own (here 20% off
// in scale), and with the CT's weight only the voxels of the CT alone are fitted, which
// gives the map of the full CT; without the weight the fill pulls the slope towards its
// own.
TEST(HuCalibration, PlanningCtFitLeavesOutTheFill) {
  const Volume ct = image(1.0, 0.0, 5.0);
  const Volume mu = image(1.03, 0.0003, 15.0);
  const HuMap full = hu_map_from_planning_ct(mu, ct, kMuW);
  Volume filled = ct, weight = ct;
  const std::size_t plane = static_cast<std::size_t>(ct.size[0] * ct.size[1]);
  const std::size_t half = plane * static_cast<std::size_t>(ct.size[2] / 2);
  for (std::size_t q = 0; q < ct.data.size(); ++q) {
    const bool fill = q >= half;
    if (fill) filled.data[q] = static_cast<float>(1.2 * mu.data[q]);
    weight.data[q] = fill ? 0.f : (q + 2 * plane >= half ? 0.5f : 1.f);  // a seam of two planes
  }
  const HuMap w = hu_map_from_planning_ct(mu, filled, kMuW, &weight);
  const HuMap nw = hu_map_from_planning_ct(mu, filled, kMuW);
  std::printf("full CT: %s\nweighted: %s\nunweighted: %s\n", describe(full).c_str(), describe(w).c_str(), describe(nw).c_str());
  EXPECT_NEAR(w.slope / full.slope, 1.0, 0.01);
  EXPECT_NEAR(w.intercept, full.intercept, 8.0);
  EXPECT_GT(std::abs(nw.slope / full.slope - 1.0), 0.05) << "the fill did not pull the unweighted fit: the test proves nothing";
  Volume other = Volume::centred(10, 10, 10, {1, 1, 1});
  EXPECT_THROW(hu_map_from_planning_ct(mu, filled, kMuW, &other), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::exporter
