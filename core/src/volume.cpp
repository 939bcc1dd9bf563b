#include "ct4d/core/volume.hpp"

#include <cmath>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"

namespace ct4d {

Volume::Volume(std::int64_t nx, std::int64_t ny, std::int64_t nz, Vec3 spacing, Vec3 origin, float fill)
    : size{nx, ny, nz}, spacing_mm(spacing), origin_mm(origin) {
  if (nx <= 0 || ny <= 0 || nz <= 0) throw InvalidArgument("Volume: size must be positive");
  fill_parallel(data, static_cast<std::size_t>(nx * ny * nz), fill);
}

Volume Volume::centred(std::int64_t nx, std::int64_t ny, std::int64_t nz, Vec3 spacing, Vec3 c, float fill) {
  Vec3 o{c[0] - 0.5 * (nx - 1) * spacing[0], c[1] - 0.5 * (ny - 1) * spacing[1],
         c[2] - 0.5 * (nz - 1) * spacing[2]};
  return Volume(nx, ny, nz, spacing, o, fill);
}

Vec3 Volume::world(double i, double j, double k) const {
  const double a[3] = {i * spacing_mm[0], j * spacing_mm[1], k * spacing_mm[2]};
  Vec3 p;
  for (int r = 0; r < 3; ++r)
    p[r] = origin_mm[r] + direction[3 * r] * a[0] + direction[3 * r + 1] * a[1] + direction[3 * r + 2] * a[2];
  return p;
}

Vec3 Volume::continuous_index(const Vec3& p) const {
  const double d[3] = {p[0] - origin_mm[0], p[1] - origin_mm[1], p[2] - origin_mm[2]};
  Vec3 idx;
  // direction is a rotation: inverse = transpose
  for (int c = 0; c < 3; ++c)
    idx[c] = (direction[c] * d[0] + direction[3 + c] * d[1] + direction[6 + c] * d[2]) / spacing_mm[c];
  return idx;
}

bool Volume::same_grid(const Volume& o) const {
  if (size != o.size) return false;
  for (int a = 0; a < 3; ++a) {
    if (std::abs(spacing_mm[a] - o.spacing_mm[a]) > 1e-6) return false;
    if (std::abs(origin_mm[a] - o.origin_mm[a]) > 1e-6) return false;
  }
  for (int a = 0; a < 9; ++a)
    if (std::abs(direction[a] - o.direction[a]) > 1e-9) return false;
  return true;
}

void Volume::validate(const char* what) const {
  for (int a = 0; a < 3; ++a) {
    if (size[a] <= 0) throw InvalidArgument(std::string(what) + ": volume size must be positive");
    if (!(spacing_mm[a] > 0)) throw InvalidArgument(std::string(what) + ": volume spacing must be positive");
  }
  if (data.size() != voxel_count())
    throw InvalidArgument(std::string(what) + ": volume holds " + std::to_string(data.size()) +
                          " values for " + std::to_string(voxel_count()) + " voxels");
}

std::vector<float> field_in_voxels(const Volume& grid, const std::vector<float>& D) {
  const Mat3& M = grid.direction;
  const std::int64_t n = static_cast<std::int64_t>(D.size() / 3);
  std::vector<float> d(3 * static_cast<std::size_t>(n));
  parallel_for(n, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t q = b; q < e; ++q)
      for (int a = 0; a < 3; ++a)
        d[3 * q + a] = static_cast<float>((M[a] * D[3 * q] + M[3 + a] * D[3 * q + 1] + M[6 + a] * D[3 * q + 2]) / grid.spacing_mm[a]);
  }, 1 << 14);
  return d;
}

}  // namespace ct4d
