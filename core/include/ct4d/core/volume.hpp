#pragma once
/// @file volume.hpp
/// A float32 volume on a regular grid in DICOM patient coordinates (LPS, mm).

#include <array>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "ct4d/core/buffer.hpp"

namespace ct4d {

using Vec3 = std::array<double, 3>;
/// 3x3 matrix, row-major. As a direction matrix its columns are the patient-frame
/// unit vectors of the x, y and z index axes (ITK's convention).
using Mat3 = std::array<double, 9>;

constexpr Mat3 kIdentity3 = {1, 0, 0, 0, 1, 0, 0, 0, 1};

/// A scalar volume, float32, x fastest: data[i + nx*(j + ny*k)].
/// Physical position of voxel centre (i,j,k) in patient mm:
///   p = origin_mm + direction * (spacing_mm .* (i,j,k)).
/// Values are attenuation in 1/mm inside the pipeline; HU only at ingest and export.
struct Volume {
  std::array<std::int64_t, 3> size{0, 0, 0};  ///< nx, ny, nz (voxels)
  Vec3 spacing_mm{1, 1, 1};                   ///< voxel spacing (mm)
  Vec3 origin_mm{0, 0, 0};                    ///< centre of voxel (0,0,0) (mm, LPS)
  Mat3 direction = kIdentity3;                ///< index axes in patient frame
  FloatBuffer data;

  Volume() = default;
  /// Allocates nx*ny*nz voxels set to `fill`.
  Volume(std::int64_t nx, std::int64_t ny, std::int64_t nz, Vec3 spacing, Vec3 origin, float fill = 0.f);
  /// A volume of the given size and spacing centred on `centre_mm` (identity direction).
  static Volume centred(std::int64_t nx, std::int64_t ny, std::int64_t nz, Vec3 spacing,
                        Vec3 centre_mm = {0, 0, 0}, float fill = 0.f);

  std::size_t voxel_count() const { return static_cast<std::size_t>(size[0] * size[1] * size[2]); }
  std::size_t index(std::int64_t i, std::int64_t j, std::int64_t k) const {
    return static_cast<std::size_t>(i + size[0] * (j + size[1] * k));
  }
  float& at(std::int64_t i, std::int64_t j, std::int64_t k) { return data[index(i, j, k)]; }
  float at(std::int64_t i, std::int64_t j, std::int64_t k) const { return data[index(i, j, k)]; }
  /// Patient position (mm) of a continuous index.
  Vec3 world(double i, double j, double k) const;
  /// Continuous index of a patient position (mm).
  Vec3 continuous_index(const Vec3& p_mm) const;
  /// Same grid (size, spacing, origin, direction) within 1e-6 mm.
  bool same_grid(const Volume& other) const;
  /// This volume's grid (size, spacing, origin, direction) without its voxels.
  Volume grid() const {
    Volume g;
    g.size = size;
    g.spacing_mm = spacing_mm;
    g.origin_mm = origin_mm;
    g.direction = direction;
    return g;
  }
  /// Throws InvalidArgument when data.size() does not match size or spacing <= 0.
  void validate(const char* what) const;
};

/// A displacement field on `grid` (three floats a voxel, x y z interleaved, patient mm)
/// along the grid's index axes in voxel units: d_a = (M^T D)_a / spacing_a, interleaved
/// the same way. The caller checks D's size (3 x the grid's voxels).
std::vector<float> field_in_voxels(const Volume& grid, const std::vector<float>& D);

}  // namespace ct4d
