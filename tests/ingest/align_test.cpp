// Rigid alignment of a planning CT onto the cone-beam image: a known set-up shift and
// rotation recovered, a CT of another anatomy refused.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>

#include "ct4d/ingest.hpp"
#include "ct4d/phantom/model.hpp"

namespace ct4d::ingest {
namespace {

/// A thorax-like body with a spine, a lung and a nodule, moved by `shift` (mm) and turned
/// by `yaw_deg` about the patient z axis through the origin.
phantom::AnalyticPhantom body(Vec3 shift, double yaw_deg) {
  phantom::AnalyticPhantom p;
  const double c = std::cos(yaw_deg * kPi / 180), s = std::sin(yaw_deg * kPi / 180);
  auto add = [&](Vec3 centre, Vec3 axes, double mu) {
    phantom::Shape sh;
    sh.centre_mm = {c * centre[0] - s * centre[1] + shift[0], s * centre[0] + c * centre[1] + shift[1], centre[2] + shift[2]};
    sh.semi_axes_mm = axes;
    sh.rotation = {c, -s, 0, s, c, 0, 0, 0, 1};
    sh.mu_per_mm = mu;
    p.add(sh);
  };
  add({0, 0, 0}, {60, 45, 70}, 0.0195);
  add({-25, -5, 5}, {18, 22, 40}, -0.015);
  add({25, -2, -5}, {16, 20, 35}, -0.015);
  add({0, 30, 0}, {8, 8, 70}, 0.02);
  add({-22, -8, 12}, {6, 6, 6}, 0.016);
  return p;
}

TEST(Align, RecoversASetUpShiftAndRotation) {
  Volume fixed = Volume::centred(64, 56, 48, {2.5, 2.5, 2.5});
  phantom::voxelise(body({0, 0, 0}, 0), fixed, 2);
  // The planning CT: a larger, coarser grid, the patient 7 mm left, 4 mm anterior, 6 mm
  // superior of where the cone-beam CT has it, and turned 3 degrees; 1.1 x the scale.
  Volume moving = Volume::centred(72, 64, 60, {3, 3, 3});
  const Vec3 shift{7, -4, 6};
  phantom::voxelise(body(shift, 3), moving, 2, 1.1);
  const AlignResult r = align_rigid(moving, fixed);
  EXPECT_EQ(r.start, "identity");
  // The ceiling is below 1: the CT's 3 mm voxels, linearly resampled, blur every edge.
  EXPECT_GT(r.ncc_after, 0.9) << r.stop;
  std::printf("align: NCC %.4f -> %.4f, %s\n", r.ncc_before, r.ncc_after, r.stop.c_str());
  EXPECT_GT(r.ncc_after, r.ncc_before + 0.1);
  // x in the cone-beam frame maps to R (x - c) + c + t in the CT; with c at the centre
  // (the origin here) t is the shift and the z angle the turn.
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(r.translation_mm[a], shift[a], 0.75) << "axis " << a;
  EXPECT_NEAR(r.rotation_rad[2] * 180 / kPi, 3.0, 0.5);
  EXPECT_NEAR(r.rotation_rad[0], 0.0, 0.01);
  EXPECT_NEAR(r.rotation_rad[1], 0.0, 0.01);
  ASSERT_TRUE(r.aligned.same_grid(fixed));
}

TEST(Align, RefusesWhatCannotBeThisPatientAndBadOptions) {
  Volume fixed = Volume::centred(48, 48, 40, {2.5, 2.5, 2.5});
  phantom::voxelise(body({0, 0, 0}, 0), fixed, 1);
  Volume moving = Volume::centred(48, 48, 40, {3, 3, 3});
  phantom::voxelise(body({16, 0, 0}, 0), moving, 1);
  AlignOptions o;
  o.max_shift_mm = 10;  // the 16 mm shift is found, and is more than the clinic allows
  try {
    align_rigid(moving, fixed, o);
    ADD_FAILURE() << "no error";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("max_shift_mm"), std::string::npos) << e.what();
  }
  // Another anatomy altogether (a plain cylinder): no alignment makes it correlate.
  phantom::AnalyticPhantom other;
  phantom::Shape cyl;
  cyl.semi_axes_mm = {50, 10, 45};
  cyl.mu_per_mm = 0.02;
  other.add(cyl);
  Volume wrong = Volume::centred(48, 48, 40, {3, 3, 3});
  phantom::voxelise(other, wrong, 1);
  o = AlignOptions{};
  o.min_correlation = 0.8;
  try {
    align_rigid(wrong, fixed, o);
    ADD_FAILURE() << "no error for another anatomy";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("min_correlation"), std::string::npos) << e.what();
  }
  o = AlignOptions{};
  o.sampling = 0;
  EXPECT_THROW(align_rigid(moving, fixed, o), ConfigError);
  Volume tiny = Volume::centred(4, 48, 40, {3, 3, 3});
  EXPECT_THROW(align_rigid(tiny, fixed), InvalidArgument);
}

}  // namespace
}  // namespace ct4d::ingest
