// Rigid alignment of a planning CT onto the cone-beam image: a known set-up shift and
// rotation recovered, from a CT covering the whole scan or half of it (the rest filled from
// the reference), a CT of another anatomy or of too little overlap refused.
#include <gtest/gtest.h>

#include <algorithm>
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

/// The cone-beam reference of the set-up cases: the body on a 2.5 mm grid, z from -58.75
/// to 58.75 mm.
Volume reference() {
  Volume fixed = Volume::centred(64, 56, 48, {2.5, 2.5, 2.5});
  phantom::voxelise(body({0, 0, 0}, 0), fixed, 2);
  return fixed;
}

/// The planning CT of the set-up cases: a larger, coarser grid, the patient 7 mm left,
/// 4 mm anterior, 6 mm superior of where the cone-beam CT has it, and turned 3 degrees;
/// 1.1 x the scale.
const Vec3 kSetUpShift{7, -4, 6};
Volume set_up_ct() {
  Volume moving = Volume::centred(72, 64, 60, {3, 3, 3});
  phantom::voxelise(body(kSetUpShift, 3), moving, 2, 1.1);
  return moving;
}

/// The set-up found: x in the cone-beam frame maps to R (x - c) + c + t in the CT; with c
/// at the centre (the origin here) t is the shift and the z angle the turn. The
/// correlation's ceiling is below 1: the CT's 3 mm voxels, linearly resampled, blur every
/// edge.
void expect_set_up(const AlignResult& r, const Volume& fixed) {
  EXPECT_EQ(r.start, "identity");
  EXPECT_GT(r.ncc_after, 0.9) << r.stop;
  EXPECT_GT(r.ncc_after, r.ncc_before + 0.1);
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(r.translation_mm[a], kSetUpShift[a], 0.75) << "axis " << a;
  EXPECT_NEAR(r.rotation_rad[2] * 180 / kPi, 3.0, 0.5);
  EXPECT_NEAR(r.rotation_rad[0], 0.0, 0.01);
  EXPECT_NEAR(r.rotation_rad[1], 0.0, 0.01);
  ASSERT_TRUE(r.aligned.same_grid(fixed));
}

TEST(Align, RecoversASetUpShiftAndRotation) {
  const Volume fixed = reference();
  const AlignResult r = align_rigid(set_up_ct(), fixed);
  std::printf("align: NCC %.4f -> %.4f, %s\n", r.ncc_before, r.ncc_after, r.stop.c_str());
  expect_set_up(r, fixed);
  EXPECT_EQ(r.overlap_after, 1.0);
  EXPECT_EQ(r.filled_voxels, 0);
  EXPECT_TRUE(r.ct_weight.data.empty());
  EXPECT_EQ(r.seam_voxels, 0);
}

/// `full`'s slices whose centres lie between z0 and z1 (mm): a CT of a shorter axial extent.
Volume axial_part(const Volume& full, double z0, double z1) {
  const std::int64_t k0 = static_cast<std::int64_t>(std::ceil(full.continuous_index({0, 0, z0})[2])),
                     k1 = static_cast<std::int64_t>(std::floor(full.continuous_index({0, 0, z1})[2]));
  Volume v = full;
  v.size[2] = k1 - k0 + 1;
  v.origin_mm = full.world(0, 0, static_cast<double>(k0));
  v.data.assign(full.data.begin() + static_cast<std::ptrdiff_t>(full.index(0, 0, k0)),
                full.data.begin() + static_cast<std::ptrdiff_t>(full.index(0, 0, k1 + 1)));
  return v;
}

// A CT covering about the upper half of the scan's axial extent (a 4D-CT of the tumour
// region), set up as in the full case, and the reference's centre outside it: the same
// shift and rotation found, to the same tolerance; the correlation counts only the overlap;
// outside the CT's extent the aligned volume is the reference under the map of its values
// onto the CT's (1.1 x here, less the blur of the CT's voxels), finite and not zero in the
// body.
TEST(Align, AlignsACtCoveringHalfTheScan) {
  const Volume fixed = reference(), whole = set_up_ct();
  // The reference's z maps to z + 6 in the CT: the CT from 3 to 66 mm covers the
  // reference above about -3 mm.
  const Volume moving = axial_part(whole, 3, 66);
  ASSERT_LT(moving.size[2], whole.size[2] / 2);
  const AlignResult r = align_rigid(moving, fixed);
  std::printf("align (half): NCC %.4f -> %.4f, overlap %.3f, %lld voxels filled, %lld on the seam, map %.4f x + %.5f; %s\n",
              r.ncc_before, r.ncc_after, r.overlap_after, static_cast<long long>(r.filled_voxels),
              static_cast<long long>(r.seam_voxels), r.fill_scale, r.fill_offset_per_mm, r.stop.c_str());
  expect_set_up(r, fixed);
  EXPECT_GT(r.overlap_after, 0.4);
  EXPECT_LT(r.overlap_after, 0.6);
  EXPECT_NEAR(r.fill_scale, 1.1, 0.05);
  EXPECT_GT(r.filled_voxels, fixed.voxel_count() * 4 / 10);
  EXPECT_LT(r.filled_voxels, fixed.voxel_count() * 6 / 10);
  EXPECT_GT(r.seam_voxels, 0);
  for (float v : r.aligned.data) ASSERT_TRUE(std::isfinite(v));
  // Below z = -10 mm (past the seam): the reference, mapped; the body there not zero.
  std::int64_t body = 0;
  for (std::int64_t k = 0; k < fixed.size[2]; ++k) {
    if (fixed.world(0, 0, static_cast<double>(k))[2] > -10) continue;
    for (std::int64_t j = 0; j < fixed.size[1]; ++j)
      for (std::int64_t i = 0; i < fixed.size[0]; ++i) {
        const float want = static_cast<float>(r.fill_scale * fixed.at(i, j, k) + r.fill_offset_per_mm);
        ASSERT_NEAR(r.aligned.at(i, j, k), want, 1e-6f) << i << " " << j << " " << k;
        body += r.aligned.at(i, j, k) > 0.01f;
      }
  }
  EXPECT_GT(body, fixed.voxel_count() / 10);
  // The CT's weight: 0 where filled, between 0 and 1 on the seam, 1 where the CT alone is.
  ASSERT_TRUE(r.ct_weight.same_grid(fixed));
  std::int64_t zero = 0, part = 0, one = 0;
  for (float w : r.ct_weight.data) zero += w == 0.f, part += w > 0.f && w < 1.f, one += w == 1.f;
  EXPECT_EQ(zero, r.filled_voxels);
  EXPECT_EQ(part, r.seam_voxels);
  EXPECT_EQ(zero + part + one, static_cast<std::int64_t>(fixed.voxel_count()));
}

// A CT covering a sixth of the scan's body: refused before it is aligned, naming the
// setting and what was aligned.
TEST(Align, RefusesACtOfTooLittleOverlap) {
  Volume fixed = Volume::centred(64, 56, 48, {2.5, 2.5, 2.5});
  phantom::voxelise(body({0, 0, 0}, 0), fixed, 1);
  Volume whole = Volume::centred(72, 64, 60, {3, 3, 3});
  phantom::voxelise(body({0, 0, 0}, 0), whole, 1);
  const Volume moving = axial_part(whole, 36, 60);
  const std::string what = "phase bin 1 of 3 of the planning 4D-CT";
  try {
    align_rigid(moving, fixed, AlignOptions{}, what);
    ADD_FAILURE() << "no error";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("align.min_overlap 0.2"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(what), std::string::npos) << e.what();
  }
  AlignOptions o;
  o.min_overlap = 0.1;  // the same CT, let through: it covers about a sixth
  const AlignResult r = align_rigid(moving, fixed, o, what);
  EXPECT_GT(r.overlap_after, 0.1);
  EXPECT_LT(r.overlap_after, 0.2);
  o.min_overlap = 0;
  EXPECT_THROW(align_rigid(moving, fixed, o), ConfigError);
}

/// A breathing body: body() with the lungs and the nodule `s` x 8 mm inferior (s = 0 at
/// end exhale, 1 at end inhale); the outline, the spine's vertebrae (12 mm long, 4 mm
/// apart) and three bony landmarks static; all of it moved by `shift` (mm).
phantom::AnalyticPhantom breathing_body(double s, Vec3 shift = {0, 0, 0}) {
  phantom::AnalyticPhantom p;
  auto add = [&](Vec3 centre, Vec3 axes, double mu, bool moves) {
    phantom::Shape sh;
    sh.centre_mm = {centre[0] + shift[0], centre[1] + shift[1], centre[2] - (moves ? 8.0 * s : 0.0) + shift[2]};
    sh.semi_axes_mm = axes;
    sh.mu_per_mm = mu;
    p.add(sh);
  };
  add({0, 0, 0}, {60, 45, 70}, 0.0195, false);
  add({-25, -5, 5}, {18, 22, 40}, -0.015, true);
  add({25, -2, -5}, {16, 20, 35}, -0.015, true);
  for (double z = -56; z <= 56; z += 16) add({0, 30, z}, {8, 8, 6}, 0.02, false);
  add({30, 25, 40}, {6, 6, 6}, 0.02, false);
  add({-35, 20, -30}, {6, 6, 6}, 0.02, false);
  add({10, -35, 10}, {6, 6, 6}, 0.02, false);
  add({-22, -8, 12}, {6, 6, 6}, 0.016, true);
  return p;
}

// A CT at end exhale onto a reference that is the mean of end exhale and end inhale (the
// full-scan FDK is the mean of every breathing state), with a set-up shift: aligned on
// the body, the CT is pulled toward the breathing's mean; aligned on the bone (the static
// spine, landmarks and a margin), the set-up is found. A threshold no voxel reaches falls
// back to the body and says so.
TEST(Align, OnTheBoneIsNotPulledTowardTheBreathingsMean) {
  Volume fixed = Volume::centred(64, 56, 48, {2.5, 2.5, 2.5}), inhale = fixed;
  phantom::voxelise(breathing_body(0), fixed, 2);
  phantom::voxelise(breathing_body(1), inhale, 2);
  for (std::size_t i = 0; i < fixed.data.size(); ++i) fixed.data[i] = 0.5f * (fixed.data[i] + inhale.data[i]);
  const Vec3 set_up{4, -3, 5};
  Volume ct = Volume::centred(72, 64, 60, {3, 3, 3});
  phantom::voxelise(breathing_body(0, set_up), ct, 2);
  auto shift = [&](const AlignResult& r) {  // the error of the set-up found
    double e = 0;
    for (int a = 0; a < 3; ++a) e += (r.translation_mm[a] - set_up[a]) * (r.translation_mm[a] - set_up[a]);
    return std::sqrt(e);
  };
  const AlignResult body = align_rigid(ct, fixed);
  AlignOptions o;
  o.region_min_per_mm = 0.03;  // the spine (0.0395 /mm), not the soft tissue (0.0195)
  o.region_margin_mm = 5;
  const AlignResult bone = align_rigid(ct, fixed, o);
  std::printf("set-up (4, -3, 5) mm found on the body: (%.2f, %.2f, %.2f) mm; on the bone: (%.2f, %.2f, %.2f) mm, region %s\n", body.translation_mm[0],
              body.translation_mm[1], body.translation_mm[2], bone.translation_mm[0], bone.translation_mm[1], bone.translation_mm[2],
              bone.region.c_str());
  EXPECT_EQ(body.region, "body");
  EXPECT_NE(bone.region.find("voxels at or above 0.03"), std::string::npos) << bone.region;
  EXPECT_GT(shift(body), 0.3);  // 0.44 mm when written
  EXPECT_LT(shift(bone), 0.2);  // 0.10 mm
  EXPECT_LT(shift(bone), 0.5 * shift(body));
  EXPECT_LT(std::abs(bone.rotation_rad[0]) + std::abs(bone.rotation_rad[1]) + std::abs(bone.rotation_rad[2]), 0.005);
  o.region_min_per_mm = 1.0;  // no voxel is this dense
  const AlignResult none = align_rigid(ct, fixed, o);
  EXPECT_EQ(none.region.rfind("body (0 of the reference's voxels", 0), 0u) << none.region;
  for (int a = 0; a < 3; ++a) EXPECT_NEAR(none.translation_mm[a], body.translation_mm[a], 0.2) << a;
}

// The cubic B-spline resampling of a sub-voxel shift: nearer the CT's truth at the
// reference's voxels than the linear one (which blurs every edge), never negative.
TEST(Align, CubicResamplingBlursLess) {
  const Vec3 t{1.1, -0.9, 1.3};  // a third of a voxel and more along each axis
  Volume fixed = Volume::centred(64, 56, 48, {2.5, 2.5, 2.5}), truth = fixed;
  phantom::voxelise(body({0, 0, 0}, 0), fixed, 2);
  phantom::voxelise(body({0, 0, 0}, 0), truth, 3);  // the anatomy on the reference's grid, sharp
  Volume ct = fixed;  // the same grid, the patient moved by t: resampled between its voxels
  phantom::voxelise(body(t, 0), ct, 3);
  AlignOptions lin, cub;
  lin.interpolation = "linear";
  cub.interpolation = "cubic";
  const AlignResult a = align_rigid(ct, fixed, lin), b = align_rigid(ct, fixed, cub);
  auto err = [&](const Volume& v) {
    double e = 0;
    for (std::size_t i = 0; i < v.data.size(); ++i) e += (double(v.data[i]) - truth.data[i]) * (double(v.data[i]) - truth.data[i]);
    return std::sqrt(e / double(v.data.size()));
  };
  // Both find the set-up: compare their resampling alone.
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(a.translation_mm[k], t[k], 0.3) << k;
    EXPECT_NEAR(b.translation_mm[k], t[k], 0.3) << k;
  }
  std::printf("RMS against the truth: linear %.3g, cubic %.3g /mm\n", err(a.aligned), err(b.aligned));
  EXPECT_LT(err(b.aligned), 0.85 * err(a.aligned));
  EXPECT_GE(*std::min_element(b.aligned.data.begin(), b.aligned.data.end()), 0.f);
  cub.interpolation = "nearest";
  EXPECT_THROW(align_rigid(ct, fixed, cub), ConfigError);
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
