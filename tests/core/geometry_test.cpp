#include <gtest/gtest.h>

#include <cmath>

#include "ct4d/core.hpp"

using namespace ct4d;

namespace {
double norm(const Vec3& a) { return std::sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]); }
Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
}  // namespace

TEST(Geometry, SourceSidesHeadFirstSupine) {
  // IEC: gantry 0 puts the source up (anterior, -y LPS); 90 on the patient's left (+x LPS).
  const DetectorGrid det = DetectorGrid::centred(8, 6, 1.0, 1.0);
  ViewGeometry g;
  g.sid_mm = 1000;
  g.sdd_mm = 1500;
  ViewVectors v0 = view_vectors(g, det);
  EXPECT_NEAR(v0.source_mm[0], 0, 1e-9);
  EXPECT_NEAR(v0.source_mm[1], -1000, 1e-9);
  EXPECT_NEAR(v0.source_mm[2], 0, 1e-9);
  g.gantry_angle_rad = kPi / 2;
  ViewVectors v90 = view_vectors(g, det);
  EXPECT_NEAR(v90.source_mm[0], 1000, 1e-9);
  EXPECT_NEAR(v90.source_mm[1], 0, 1e-9);
  // detector opposite the source, 500 mm past the isocentre
  const Vec3 c = v90.det_origin_mm;
  EXPECT_NEAR(c[0], -500, 1e-9);
  // v runs along the rotation axis, toward the patient's head for HFS
  EXPECT_NEAR(v90.det_v_mm[2], 1.0, 1e-12);
}

TEST(Geometry, ProjectionMatrixMapsDetectorPixelsToThemselves) {
  DetectorGrid det = DetectorGrid::centred(64, 48, 0.8, 0.8);
  ViewGeometry g;
  g.gantry_angle_rad = 0.7;
  g.projection_offset_x_mm = 148;
  g.projection_offset_y_mm = -3;
  g.out_of_plane_angle_rad = 0.01;
  g.in_plane_angle_rad = -0.02;
  g.source_offset_x_mm = 2;
  for (auto o : {PatientOrientation::HFS, PatientOrientation::FFS, PatientOrientation::HFP, PatientOrientation::FFP}) {
    const ViewVectors v = view_vectors(g, det, o);
    EXPECT_NEAR(norm(sub(v.source_mm, {0, 0, 0})), std::sqrt(1000.0 * 1000 + 4), 1e-6);
    const auto m = v.projection_matrix();
    for (double i : {0.0, 10.5, 63.0})
      for (double j : {0.0, 20.0, 47.0}) {
        Vec3 p;
        for (int a = 0; a < 3; ++a) p[a] = v.det_origin_mm[a] + i * v.det_u_mm[a] + j * v.det_v_mm[a];
        // a point halfway along the ray projects to the same pixel
        Vec3 q;
        for (int a = 0; a < 3; ++a) q[a] = 0.5 * (p[a] + v.source_mm[a]);
        const double w = m[8] * q[0] + m[9] * q[1] + m[10] * q[2] + m[11];
        EXPECT_GT(w, 0);
        EXPECT_NEAR((m[0] * q[0] + m[1] * q[1] + m[2] * q[2] + m[3]) / w, i, 1e-8);
        EXPECT_NEAR((m[4] * q[0] + m[5] * q[1] + m[6] * q[2] + m[7]) / w, j, 1e-8);
      }
  }
}

TEST(Geometry, IecFromLpsIsProperRotation) {
  for (auto o : {PatientOrientation::HFS, PatientOrientation::FFS, PatientOrientation::HFP, PatientOrientation::FFP}) {
    const Mat3 a = iec_from_lps(o);
    const double det = a[0] * (a[4] * a[8] - a[5] * a[7]) - a[1] * (a[3] * a[8] - a[5] * a[6]) +
                       a[2] * (a[3] * a[7] - a[4] * a[6]);
    EXPECT_NEAR(det, 1.0, 1e-12) << to_string(o);
    EXPECT_EQ(parse_orientation(to_string(o)), o);
  }
  EXPECT_THROW(parse_orientation("XYZ"), ConfigError);
}

TEST(Geometry, RtkXmlRoundTrip) {
  std::vector<ViewGeometry> views(3);
  for (int i = 0; i < 3; ++i) {
    views[i].gantry_angle_rad = 0.1 * i;
    views[i].projection_offset_x_mm = 160.0 + i;
    views[i].sdd_mm = 1536;
    views[i].in_plane_angle_rad = 0.003;
  }
  const std::string xml = to_rtk_xml(views);
  const auto back = from_rtk_xml(xml, "mem.xml");
  ASSERT_EQ(back.size(), 3u);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(back[i].gantry_angle_rad, views[i].gantry_angle_rad, 1e-12);
    EXPECT_NEAR(back[i].projection_offset_x_mm, views[i].projection_offset_x_mm, 1e-12);
    EXPECT_NEAR(back[i].sdd_mm, 1536, 1e-12);
    EXPECT_NEAR(back[i].in_plane_angle_rad, 0.003, 1e-12);
  }
}

TEST(Geometry, RtkXmlFactoredValuesAndErrors) {
  const std::string xml =
      "<?xml version=\"1.0\"?><!DOCTYPE RTKGEOMETRY><RTKThreeDCircularGeometry version=\"3\">"
      "<SourceToIsocenterDistance>1000</SourceToIsocenterDistance>"
      "<SourceToDetectorDistance>1536</SourceToDetectorDistance>"
      "<Projection><GantryAngle>90</GantryAngle></Projection>"
      "<Projection><GantryAngle>91</GantryAngle><SourceToDetectorDistance>1500</SourceToDetectorDistance></Projection>"
      "</RTKThreeDCircularGeometry>";
  const auto v = from_rtk_xml(xml, "f.xml");
  ASSERT_EQ(v.size(), 2u);
  EXPECT_NEAR(v[0].sdd_mm, 1536, 1e-12);
  EXPECT_NEAR(v[1].sdd_mm, 1500, 1e-12);
  EXPECT_NEAR(v[0].gantry_angle_rad, kPi / 2, 1e-12);
  try {
    from_rtk_xml("<RTKThreeDCircularGeometry><Projection><GantryAngle>abc</GantryAngle></Projection>"
                 "</RTKThreeDCircularGeometry>",
                 "bad.xml");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "bad.xml");
    EXPECT_EQ(e.field(), "GantryAngle");
    EXPECT_NE(std::string(e.what()).find("abc"), std::string::npos);
  }
  EXPECT_THROW(from_rtk_xml("<Foo/>", "x.xml"), InputError);
  EXPECT_THROW(from_rtk_xml("<RTKThreeDCircularGeometry><Projection>", "x.xml"), InputError);
}

TEST(Backend, ParseAndResolve) {
  EXPECT_EQ(parse_device("cpu"), Device::Cpu);
  EXPECT_EQ(parse_device("auto"), Device::Auto);
  EXPECT_THROW(parse_device("gpu"), ConfigError);
  EXPECT_EQ(resolve_device(Device::Cpu), Device::Cpu);
  const Device d = resolve_device(Device::Auto);
  EXPECT_EQ(d == Device::Cuda, cuda_info().available);
  if (!cuda_info().available) EXPECT_THROW(resolve_device(Device::Cuda), DeviceError);
}
