#include "ct4d/core/geometry.hpp"

#include "ct4d/core/file_io.hpp"

#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/xml_lite.hpp"

namespace ct4d {

namespace {

Mat3 mul(const Mat3& a, const Mat3& b) {
  Mat3 c{};
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 3; ++k) c[3 * r + k] = a[3 * r] * b[k] + a[3 * r + 1] * b[3 + k] + a[3 * r + 2] * b[6 + k];
  return c;
}
Vec3 mulv(const Mat3& a, const Vec3& v) {
  return {a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
          a[6] * v[0] + a[7] * v[1] + a[8] * v[2]};
}
Vec3 mulvT(const Mat3& a, const Vec3& v) {
  return {a[0] * v[0] + a[3] * v[1] + a[6] * v[2], a[1] * v[0] + a[4] * v[1] + a[7] * v[2],
          a[2] * v[0] + a[5] * v[1] + a[8] * v[2]};
}
Mat3 rx(double a) { return {1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a)}; }
Mat3 ry(double a) { return {std::cos(a), 0, std::sin(a), 0, 1, 0, -std::sin(a), 0, std::cos(a)}; }
Mat3 rz(double a) { return {std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1}; }

/// World (IEC fixed) -> rotated frame, RTK's Euler ZXY order.
Mat3 rtk_rotation(const ViewGeometry& g) {
  return mul(rz(-g.in_plane_angle_rad), mul(rx(-g.out_of_plane_angle_rad), ry(-g.gantry_angle_rad)));
}

bool invert3(const Mat3& m, Mat3& inv) {
  const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                     m[2] * (m[3] * m[7] - m[4] * m[6]);
  if (std::abs(det) < 1e-300) return false;
  const double d = 1.0 / det;
  inv = {(m[4] * m[8] - m[5] * m[7]) * d, (m[2] * m[7] - m[1] * m[8]) * d, (m[1] * m[5] - m[2] * m[4]) * d,
         (m[5] * m[6] - m[3] * m[8]) * d, (m[0] * m[8] - m[2] * m[6]) * d, (m[2] * m[3] - m[0] * m[5]) * d,
         (m[3] * m[7] - m[4] * m[6]) * d, (m[1] * m[6] - m[0] * m[7]) * d, (m[0] * m[4] - m[1] * m[3]) * d};
  return true;
}

double deg(double rad) { return rad * 180.0 / kPi; }
double rad(double deg) { return deg * kPi / 180.0; }

std::string fmt(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}

/// RTK's 3x4 matrix from fixed-frame mm to projection-image physical (u, v).
std::array<double, 12> rtk_matrix(const ViewGeometry& g) {
  const Mat3 r = rtk_rotation(g);
  // M = T2D(src - proj) * Mag(sdd, sid) * T3D(-src) * R
  std::array<double, 12> rt{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) rt[4 * i + j] = r[3 * i + j];
  rt[3] = -g.source_offset_x_mm;
  rt[7] = -g.source_offset_y_mm;
  // Mag: u = sdd*x/(sid - z) ; rows (sdd,0,0,0),(0,sdd,0,0),(0,0,-1,sid)
  std::array<double, 12> m{};
  for (int j = 0; j < 4; ++j) {
    m[j] = g.sdd_mm * rt[j];
    m[4 + j] = g.sdd_mm * rt[4 + j];
    m[8 + j] = -rt[8 + j];
  }
  m[11] += g.sid_mm;
  const double tu = g.source_offset_x_mm - g.projection_offset_x_mm;
  const double tv = g.source_offset_y_mm - g.projection_offset_y_mm;
  for (int j = 0; j < 4; ++j) {
    m[j] += tu * m[8 + j];
    m[4 + j] += tv * m[8 + j];
  }
  // RTK's magnification matrix has w = z - sid (negative in front of the source);
  // the same projective map, scaled by -1, as RTK's reader compares entries exactly.
  for (auto& e : m) e = -e;
  return m;
}

}  // namespace

DetectorGrid DetectorGrid::centred(std::int64_t nu, std::int64_t nv, double su, double sv) {
  DetectorGrid d;
  d.nu = nu;
  d.nv = nv;
  d.spacing_u_mm = su;
  d.spacing_v_mm = sv;
  d.origin_u_mm = -0.5 * static_cast<double>(nu - 1) * su;
  d.origin_v_mm = -0.5 * static_cast<double>(nv - 1) * sv;
  return d;
}

PatientOrientation parse_orientation(const std::string& s) {
  if (s == "HFS") return PatientOrientation::HFS;
  if (s == "FFS") return PatientOrientation::FFS;
  if (s == "HFP") return PatientOrientation::HFP;
  if (s == "FFP") return PatientOrientation::FFP;
  throw ConfigError("orientation", s, "expected HFS, FFS, HFP or FFP");
}

std::string to_string(PatientOrientation o) {
  switch (o) {
    case PatientOrientation::HFS: return "HFS";
    case PatientOrientation::FFS: return "FFS";
    case PatientOrientation::HFP: return "HFP";
    case PatientOrientation::FFP: return "FFP";
  }
  return "?";
}

Mat3 iec_from_lps(PatientOrientation o) {
  switch (o) {
    case PatientOrientation::HFS: return {1, 0, 0, 0, 0, 1, 0, -1, 0};
    case PatientOrientation::FFS: return {-1, 0, 0, 0, 0, -1, 0, -1, 0};
    case PatientOrientation::HFP: return {-1, 0, 0, 0, 0, 1, 0, 1, 0};
    case PatientOrientation::FFP: return {1, 0, 0, 0, 0, -1, 0, 1, 0};
  }
  return kIdentity3;
}

ViewVectors view_vectors(const ViewGeometry& g, const DetectorGrid& det, PatientOrientation o) {
  const Mat3 r = rtk_rotation(g);
  const Mat3 a = iec_from_lps(o);
  auto to_lps = [&](const Vec3& rot) { return mulvT(a, mulvT(r, rot)); };
  ViewVectors v;
  v.source_mm = to_lps({g.source_offset_x_mm, g.source_offset_y_mm, g.sid_mm});
  v.det_origin_mm = to_lps({det.origin_u_mm + g.projection_offset_x_mm, det.origin_v_mm + g.projection_offset_y_mm,
                            g.sid_mm - g.sdd_mm});
  v.det_u_mm = to_lps({det.spacing_u_mm, 0, 0});
  v.det_v_mm = to_lps({0, det.spacing_v_mm, 0});
  return v;
}

std::array<double, 12> ViewVectors::projection_matrix() const {
  const Vec3 w{det_origin_mm[0] - source_mm[0], det_origin_mm[1] - source_mm[1], det_origin_mm[2] - source_mm[2]};
  const Mat3 m{det_u_mm[0], det_v_mm[0], w[0], det_u_mm[1], det_v_mm[1], w[1], det_u_mm[2], det_v_mm[2], w[2]};
  Mat3 inv;
  if (!invert3(m, inv)) throw InvalidArgument("ViewVectors: degenerate detector (source in detector plane)");
  const Vec3 t = mulv(inv, source_mm);
  return {inv[0], inv[1], inv[2], -t[0], inv[3], inv[4], inv[5], -t[1], inv[6], inv[7], inv[8], -t[2]};
}

std::vector<ViewVectors> ScanGeometry::vectors() const {
  std::vector<ViewVectors> out;
  out.reserve(views.size());
  for (const auto& g : views) out.push_back(view_vectors(g, detector, orientation));
  return out;
}

std::string to_rtk_xml(const std::vector<ViewGeometry>& views) {
  std::ostringstream os;
  os << "<?xml version=\"1.0\"?>\n<!DOCTYPE RTKGEOMETRY>\n<RTKThreeDCircularGeometry version=\"3\">\n";
  for (const auto& g : views) {
    os << "  <Projection>\n";
    os << "    <SourceToIsocenterDistance>" << fmt(g.sid_mm) << "</SourceToIsocenterDistance>\n";
    os << "    <SourceOffsetX>" << fmt(g.source_offset_x_mm) << "</SourceOffsetX>\n";
    os << "    <SourceOffsetY>" << fmt(g.source_offset_y_mm) << "</SourceOffsetY>\n";
    os << "    <SourceToDetectorDistance>" << fmt(g.sdd_mm) << "</SourceToDetectorDistance>\n";
    os << "    <GantryAngle>" << fmt(deg(g.gantry_angle_rad)) << "</GantryAngle>\n";
    os << "    <OutOfPlaneAngle>" << fmt(deg(g.out_of_plane_angle_rad)) << "</OutOfPlaneAngle>\n";
    os << "    <InPlaneAngle>" << fmt(deg(g.in_plane_angle_rad)) << "</InPlaneAngle>\n";
    os << "    <ProjectionOffsetX>" << fmt(g.projection_offset_x_mm) << "</ProjectionOffsetX>\n";
    os << "    <ProjectionOffsetY>" << fmt(g.projection_offset_y_mm) << "</ProjectionOffsetY>\n";
    const auto m = rtk_matrix(g);
    os << "    <Matrix>\n";
    for (int r = 0; r < 3; ++r) {
      os << "      ";
      for (int c = 0; c < 4; ++c) os << fmt(m[4 * r + c]) << (c < 3 ? " " : "\n");
    }
    os << "    </Matrix>\n  </Projection>\n";
  }
  os << "</RTKThreeDCircularGeometry>\n";
  return os.str();
}

std::vector<ViewGeometry> from_rtk_xml(const std::string& xml, const std::string& src) {
  const xml_lite::Node root = xml_lite::parse(xml, src);
  const xml_lite::Node* geo = root.find("RTKThreeDCircularGeometry");
  if (!geo) throw InputError(src, "root element", root.children.empty() ? "" : root.children[0].name,
                             "expected RTKThreeDCircularGeometry");
  auto num = [&](const xml_lite::Node& n, const char* name, double dflt, bool& found) {
    const xml_lite::Node* c = n.find(name);
    found = c != nullptr;
    if (!c) return dflt;
    return xml_lite::to_double(c->text, src, name);
  };
  bool f = false;
  ViewGeometry global;
  global.sid_mm = num(*geo, "SourceToIsocenterDistance", 0.0, f);
  global.sdd_mm = num(*geo, "SourceToDetectorDistance", 0.0, f);
  global.source_offset_x_mm = num(*geo, "SourceOffsetX", 0.0, f);
  global.source_offset_y_mm = num(*geo, "SourceOffsetY", 0.0, f);
  global.gantry_angle_rad = rad(num(*geo, "GantryAngle", 0.0, f));
  global.out_of_plane_angle_rad = rad(num(*geo, "OutOfPlaneAngle", 0.0, f));
  global.in_plane_angle_rad = rad(num(*geo, "InPlaneAngle", 0.0, f));
  global.projection_offset_x_mm = num(*geo, "ProjectionOffsetX", 0.0, f);
  global.projection_offset_y_mm = num(*geo, "ProjectionOffsetY", 0.0, f);
  std::vector<ViewGeometry> out;
  for (const auto& p : geo->children) {
    if (p.name != "Projection") continue;
    ViewGeometry g = global;
    g.sid_mm = num(p, "SourceToIsocenterDistance", global.sid_mm, f);
    g.sdd_mm = num(p, "SourceToDetectorDistance", global.sdd_mm, f);
    g.source_offset_x_mm = num(p, "SourceOffsetX", global.source_offset_x_mm, f);
    g.source_offset_y_mm = num(p, "SourceOffsetY", global.source_offset_y_mm, f);
    double a = num(p, "GantryAngle", deg(global.gantry_angle_rad), f);
    g.gantry_angle_rad = rad(a);
    g.out_of_plane_angle_rad = rad(num(p, "OutOfPlaneAngle", deg(global.out_of_plane_angle_rad), f));
    g.in_plane_angle_rad = rad(num(p, "InPlaneAngle", deg(global.in_plane_angle_rad), f));
    g.projection_offset_x_mm = num(p, "ProjectionOffsetX", global.projection_offset_x_mm, f);
    g.projection_offset_y_mm = num(p, "ProjectionOffsetY", global.projection_offset_y_mm, f);
    const std::string idx = "Projection[" + std::to_string(out.size()) + "]";
    if (!(g.sid_mm > 0)) throw InputError(src, idx + ".SourceToIsocenterDistance", fmt(g.sid_mm), "must be positive");
    if (!(g.sdd_mm > 0)) throw InputError(src, idx + ".SourceToDetectorDistance", fmt(g.sdd_mm), "must be positive");
    out.push_back(g);
  }
  if (out.empty()) throw InputError(src, "Projection", "0 elements", "geometry has no projection");
  return out;
}

std::vector<ViewGeometry> read_rtk_geometry(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path, "file", path, "cannot open");
  std::ostringstream ss;
  ss << in.rdbuf();
  return from_rtk_xml(ss.str(), path);
}

void write_rtk_geometry(const std::string& path, const std::vector<ViewGeometry>& views) {
  write_file_atomic(path, to_rtk_xml(views));
}

}  // namespace ct4d
