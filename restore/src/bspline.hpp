#pragma once
/// @file bspline.hpp
/// The cubic B-spline control grid of the free-form deformation, its separable
/// evaluation and transpose on the CPU, and the exact refinement of a grid to half its
/// spacing. Plain C++: the CUDA engine takes the same tables.
///
/// Along one axis, control point q sits at voxel coordinate origin + (q - 1) h (h in
/// voxels of the level's grid). Voxel i has s = (i - origin) / h + 1, m = floor(s),
/// u = s - m, and the four controls m - 1 .. m + 2 with the uniform cubic B-spline
/// weights B0(u) = (1-u)^3/6, B1 = (3u^3 - 6u^2 + 4)/6, B2 = (-3u^3 + 3u^2 + 3u + 1)/6,
/// B3 = u^3/6. Coefficients are component-major: phi[c * points + qx + nx (qy + ny qz)].

#include <array>
#include <cstdint>
#include <vector>

#include "ct4d/core/volume.hpp"

namespace ct4d::restore::detail {

/// The B-spline tables of one axis.
struct AxisBasis {
  std::vector<int> base;   ///< per voxel: first control index (m - 1)
  std::vector<float> w;    ///< per voxel: 4 weights
  std::vector<int> lo, hi; ///< per control: voxels [lo, hi) whose support holds it
};
AxisBasis axis_basis(std::int64_t n_vox, double origin, double h, int n_ctrl);

/// Control grid of one level on a voxel grid.
struct ControlGrid {
  std::array<std::int64_t, 3> vox{0, 0, 0};  ///< voxel grid size
  std::array<int, 3> n{0, 0, 0};             ///< control points per axis
  Vec3 h{1, 1, 1};                           ///< spacing (voxels)
  Vec3 origin{0, 0, 0};                      ///< position of the anchor (control 1) in voxels
  Vec3 h_mm{1, 1, 1};                        ///< spacing (mm)
  std::array<AxisBasis, 3> axis;
  std::size_t points() const { return static_cast<std::size_t>(n[0]) * n[1] * n[2]; }
  std::size_t coefficients() const { return 3 * points(); }
  std::size_t voxels() const { return static_cast<std::size_t>(vox[0] * vox[1] * vox[2]); }
};

/// Control points per axis for spacing h_mm over a grid of n voxels at s mm: the
/// smallest count whose supports cover every voxel.
int control_count(std::int64_t n_vox, double spacing_mm, double h_mm);
/// The control grid on `grid` with spacing h_mm, anchored at `origin` (voxels of
/// `grid`) with n controls per axis.
ControlGrid make_control_grid(const Volume& grid, double h_mm, const Vec3& origin, const std::array<int, 3>& n);

/// The uniform cubic B-spline weights B0..B3 at fraction u in [0, 1) (see above).
inline void cubic_weights(double u, double w[4]) {
  const double u2 = u * u, u3 = u2 * u;
  w[0] = (1 - u) * (1 - u) * (1 - u) / 6.0;
  w[1] = (3 * u3 - 6 * u2 + 4) / 6.0;
  w[2] = (-3 * u3 + 3 * u2 + 3 * u + 1) / 6.0;
  w[3] = u3 / 6.0;
}

/// D at one continuous voxel index c of the grid (mm along the index axes), from the
/// component-major coefficients phi; controls outside the grid count as zero.
Vec3 bspline_eval_at(const ControlGrid& g, const float* phi, const Vec3& c);

/// D_c = sum B phi_c on every voxel: out[c] has grid.voxels() floats (planar).
void bspline_eval_cpu(const ControlGrid& g, const float* phi, float* const out[3]);
/// The transpose: grad[c * points + q] = sum over voxels B_q(x) G_c(x) (gather, no atomics).
void bspline_adjoint_cpu(const ControlGrid& g, const float* const G[3], float* grad);

/// Coefficients of the same field on the grid of half the spacing (cubic B-spline
/// subdivision along each axis: fine 2q-1 = (c[q-1] + 6 c[q] + c[q+1]) / 8, fine 2q =
/// (c[q] + c[q+1]) / 2, the coarse grid extended by its edge value).
std::vector<float> refine(const std::array<int, 3>& n_coarse, const std::vector<float>& phi, const std::array<int, 3>& n_fine);

}  // namespace ct4d::restore::detail
