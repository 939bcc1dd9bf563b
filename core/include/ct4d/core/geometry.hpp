#pragma once
/// @file geometry.hpp
/// Circular cone-beam geometry, one record per view, in RTK's parameterisation
/// (ThreeDCircularProjectionGeometry), and the plain per-view vectors every kernel takes.
///
/// Frames. RTK's fixed frame is IEC 61217's fixed frame (Xf, Yf, Zf): Yf is the gantry
/// rotation axis pointing toward the gantry, Zf points up. Kernels work in DICOM patient
/// coordinates (LPS); `PatientOrientation` maps one to the other (head-first supine:
/// Xf = +x_LPS (patient left), Yf = +z_LPS (superior), Zf = -y_LPS (anterior)).
///
/// RTK's convention for one view (all distances mm, angles radians in code):
/// rotation R = Rz(-in_plane) * Rx(-out_of_plane) * Ry(-gantry) (Euler ZXY); in the
/// rotated frame the source sits at (source_offset_x, source_offset_y, sid) and the
/// detector plane at z = sid - sdd; the projection image point with physical
/// coordinates (u, v) lies at rotated (u + projection_offset_x, v + projection_offset_y,
/// sid - sdd). World = R^T * rotated. Gantry angle 0 puts the source at +Zf; 90 degrees
/// at +Xf.

#include <cstdint>
#include <string>
#include <vector>

#include "ct4d/core/volume.hpp"

namespace ct4d {

/// pi: the one definition (angles are radians in code, degrees only at file boundaries).
inline constexpr double kPi = 3.14159265358979323846;

/// One view of a circular cone-beam scan, RTK's nine parameters.
struct ViewGeometry {
  double sid_mm = 1000.0;              ///< source to isocentre
  double sdd_mm = 1500.0;              ///< source to detector
  double gantry_angle_rad = 0.0;       ///< RTK/IEC gantry angle of the imaging source
  double projection_offset_x_mm = 0;   ///< detector shift along u (half fan: about 150)
  double projection_offset_y_mm = 0;   ///< detector shift along v
  double out_of_plane_angle_rad = 0;
  double in_plane_angle_rad = 0;
  double source_offset_x_mm = 0;
  double source_offset_y_mm = 0;
};

/// Detector pixel grid in projection image coordinates (RTK/ITK style): pixel (i,j)
/// sits at u = origin_u_mm + i*spacing_u_mm, v = origin_v_mm + j*spacing_v_mm.
/// v runs along the rotation axis (Yf); u along the rotated Xf.
struct DetectorGrid {
  std::int64_t nu = 0, nv = 0;
  double spacing_u_mm = 1.0, spacing_v_mm = 1.0;
  double origin_u_mm = 0.0, origin_v_mm = 0.0;
  /// A grid centred on the projection-image origin.
  static DetectorGrid centred(std::int64_t nu, std::int64_t nv, double su, double sv);
};

/// How the patient lies on the couch; maps DICOM patient coordinates to IEC fixed.
enum class PatientOrientation { HFS, FFS, HFP, FFP };
PatientOrientation parse_orientation(const std::string& s);  ///< "HFS", ... ; throws
std::string to_string(PatientOrientation o);
/// Rotation taking LPS coordinates to IEC fixed coordinates (row-major).
Mat3 iec_from_lps(PatientOrientation o);

/// The plain per-view record every kernel takes (ASTRA style), patient frame, mm:
/// the source position, the centre of detector pixel (0,0) and the steps of one pixel
/// along i (columns, u) and j (rows, v).
struct ViewVectors {
  Vec3 source_mm;
  Vec3 det_origin_mm;
  Vec3 det_u_mm;
  Vec3 det_v_mm;
  /// 3x4 matrix (row-major) mapping homogeneous patient coordinates (mm) to homogeneous
  /// detector pixel indices (i*w, j*w, w), w > 0 in front of the source.
  std::array<double, 12> projection_matrix() const;
};

ViewVectors view_vectors(const ViewGeometry& g, const DetectorGrid& det,
                         PatientOrientation o = PatientOrientation::HFS);

/// A scan: the detector grid, the patient orientation and one record per view.
struct ScanGeometry {
  DetectorGrid detector;
  PatientOrientation orientation = PatientOrientation::HFS;
  std::vector<ViewGeometry> views;
  std::vector<ViewVectors> vectors() const;
};

/// RTK geometry XML (RTKThreeDCircularGeometry, version 3). Angles in degrees in the file.
std::string to_rtk_xml(const std::vector<ViewGeometry>& views);
/// Parses RTK geometry XML (versions 2 and 3: per-projection or factored values).
/// `source_name` names the file in errors.
std::vector<ViewGeometry> from_rtk_xml(const std::string& xml, const std::string& source_name);
/// Reads/writes a file (the write goes to a temporary name, then rename).
std::vector<ViewGeometry> read_rtk_geometry(const std::string& path);
void write_rtk_geometry(const std::string& path, const std::vector<ViewGeometry>& views);

}  // namespace ct4d
