// Writes random geometries as RTK XML (argv[1]) and our source positions and detector
// pixel (0,0) centres, in RTK's fixed frame, as text (argv[2]), for rtk_geometry_check.py.
#include <cstdio>
#include <random>

#include "ct4d/core.hpp"

int main(int argc, char** argv) {
  if (argc != 3) return 2;
  using namespace ct4d;
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  std::vector<ViewGeometry> views;
  for (int i = 0; i < 40; ++i) {
    ViewGeometry g;
    g.sid_mm = 1000 + 50 * u(rng);
    g.sdd_mm = 1500 + 80 * u(rng);
    g.gantry_angle_rad = 3.14159 * (1 + u(rng));
    g.projection_offset_x_mm = 160 * u(rng);
    g.projection_offset_y_mm = 10 * u(rng);
    g.out_of_plane_angle_rad = 0.05 * u(rng);
    g.in_plane_angle_rad = 0.05 * u(rng);
    g.source_offset_x_mm = 5 * u(rng);
    g.source_offset_y_mm = 5 * u(rng);
    views.push_back(g);
  }
  write_rtk_geometry(argv[1], views);
  FILE* f = std::fopen(argv[2], "w");
  if (!f) return 1;
  const DetectorGrid det = DetectorGrid::centred(100, 80, 0.776, 0.776);
  const Mat3 a = iec_from_lps(PatientOrientation::HFS);
  auto iec = [&](const Vec3& p) {
    return Vec3{a[0] * p[0] + a[1] * p[1] + a[2] * p[2], a[3] * p[0] + a[4] * p[1] + a[5] * p[2],
                a[6] * p[0] + a[7] * p[1] + a[8] * p[2]};
  };
  for (const auto& g : views) {
    const ViewVectors v = view_vectors(g, det);
    const Vec3 s = iec(v.source_mm), d = iec(v.det_origin_mm);
    std::fprintf(f, "%.12f %.12f %.12f %.12f %.12f %.12f %.12f %.12f\n", s[0], s[1], s[2], d[0], d[1], d[2],
                 det.origin_u_mm, det.origin_v_mm);
  }
  std::fclose(f);
  return 0;
}
