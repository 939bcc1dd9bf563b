// The half-fan side and the angle direction, end to end: the phantom (markers at its
// left-anterior-superior and right-posterior-inferior) is written as an OBI half-fan
// folder (HND + ProjectionInfo.xml), ingested, reconstructed by FDK with displaced-
// detector weights, and compared with its truth. With the offset on the other side, or
// the angles running the other way, the same data reconstruct clearly worse.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include <unistd.h>

#include "ct4d/image_io.hpp"
#include "ct4d/ingest.hpp"
#include "ct4d/phantom/acquisition.hpp"
#include "ct4d/recon.hpp"

using namespace ct4d;
namespace fs = std::filesystem;

namespace {

double ncc_inside(const Volume& a, const Volume& b) {
  // Central cylinder (radius 0.4 of the width), all slices but two at each end.
  double sa = 0, sb = 0, saa = 0, sbb = 0, sab = 0;
  std::size_t n = 0;
  const double cx = 0.5 * (a.size[0] - 1), cy = 0.5 * (a.size[1] - 1), r = 0.4 * a.size[0];
  for (std::int64_t k = 2; k < a.size[2] - 2; ++k)
    for (std::int64_t j = 0; j < a.size[1]; ++j)
      for (std::int64_t i = 0; i < a.size[0]; ++i) {
        if ((i - cx) * (i - cx) + (j - cy) * (j - cy) > r * r) continue;
        const double x = a.at(i, j, k), y = b.at(i, j, k);
        sa += x;
        sb += y;
        saa += x * x;
        sbb += y * y;
        sab += x * y;
        ++n;
      }
  const double ma = sa / n, mb = sb / n;
  return (sab / n - ma * mb) / std::sqrt((saa / n - ma * ma) * (sbb / n - mb * mb));
}

}  // namespace

TEST(HalfFanPhantom, OffsetSideAndAngleDirectionProvedByReconstruction) {
  const fs::path d = fs::temp_directory_path() / ("ct4d_ingest_halffan_" + std::to_string(::getpid()));
  fs::remove_all(d);
  phantom::AcquisitionSpec s = phantom::preset("half-fan");
  phantom::apply_setting(s, "static", "true");
  s.thorax.orientation_markers = true;
  s.views = 180;
  s.photons_per_pixel = 0;
  s.planning_ct = false;
  s.truth_dvf = false;
  s.write_vxp = false;
  phantom::write_acquisition(s, d.string());
  ingest::IngestOptions o;
  o.intensity.i0 = s.i0_counts;
  o.intensity.use_norm_chamber = false;
  const ingest::IngestResult r = ingest::ingest_acquisition((d / "acquisition").string(), o);
  ASSERT_TRUE(r.acquisition && r.acquisition->half_fan);
  EXPECT_NEAR(r.stack.geometry.views[0].projection_offset_x_mm, s.half_fan_offset_mm, 1e-9);
  const Volume truth = read_volume((d / "truth/planning_state.mha").string());

  recon::FdkOptions fo;
  fo.device = Device::Cpu;
  fo.window = recon::RampWindow::Hann;
  auto reconstruct = [&](const ProjectionStack& p) {
    Volume v = truth;
    recon::fdk(p, v, fo);
    return v;
  };
  const Volume rec = reconstruct(r.stack);
  const double c = ncc_inside(rec, truth);
  ProjectionStack other_side = r.stack;
  for (auto& g : other_side.geometry.views) g.projection_offset_x_mm = -g.projection_offset_x_mm;
  const double c_side = ncc_inside(reconstruct(other_side), truth);
  ProjectionStack other_way = r.stack;
  for (auto& g : other_way.geometry.views) g.gantry_angle_rad = -g.gantry_angle_rad;
  const double c_way = ncc_inside(reconstruct(other_way), truth);
  std::printf("[half fan] NCC with truth: as ingested %.3f, offset on the other side %.3f, angles reversed %.3f\n", c,
              c_side, c_way);
  EXPECT_GT(c, 0.9);
  EXPECT_LT(c_side, c - 0.2);
  EXPECT_LT(c_way, c - 0.1);  // a full turn run backwards gives the mirror image
  // The left-anterior-superior marker is where it belongs, not at its mirror images.
  auto at = [&](double x, double y, double z) {
    const Vec3 q = rec.continuous_index({x, y, z});
    return rec.at(std::lround(q[0]), std::lround(q[1]), std::lround(q[2]));
  };
  const double m = at(45, -65, 65);
  EXPECT_GT(m, at(-45, -65, 65) + 0.005);
  EXPECT_GT(m, at(45, 65, 65) + 0.005);
  EXPECT_GT(m, at(45, -65, -65) + 0.005);
  fs::remove_all(d);
}
