#pragma once
/// @file recon_internal.hpp
/// Host-side preparation shared by the CPU and CUDA backends: per-view matrices in
/// voxel-index space, ray geometry, FDK weights and the ramp filter's response.
/// Free of CUDA types.

#include <array>
#include <cstdint>
#include <vector>

#include "ct4d/recon.hpp"

namespace ct4d::recon::detail {

/// Per view: 3x4 row-major matrix mapping homogeneous voxel indices (i, j, k, 1) to
/// homogeneous detector pixel indices (u*w, v*w, w); w is the depth ratio of the voxel
/// (1 on the detector, 0 at the source).
std::vector<std::array<double, 12>> index_matrices(const ScanGeometry& g, const Volume& grid);

/// Per view, in voxel-index coordinates: source, centre of pixel (0,0), one pixel step
/// along u and along v.
struct RayView {
  std::array<double, 3> src, det0, du, dv;
};
std::vector<RayView> ray_views(const ScanGeometry& g, const Volume& grid);
/// Throws InvalidArgument unless the direction matrix is orthonormal (the projector
/// measures lengths with the spacing alone).
void require_orthonormal(const Volume& v, const char* what);

/// Everything FDK needs besides the data, computed once on the host.
struct FdkPrep {
  std::int64_t nu = 0, nv = 0, views = 0;
  std::int64_t n_fft = 0;       ///< padded row length (power of two)
  /// Output rows: a displaced detector is extended with zeros to be symmetric about the
  /// principal point (the filtered rows reach past the measured edge, and the
  /// conjugate views need those values). pad_lo pixels are added below u index 0.
  std::int64_t pad_lo = 0, nu_out = 0;
  DetectorGrid out_grid;        ///< detector grid of the filtered views
  std::vector<float> ramp;      ///< real frequency response, n_fft values, includes du and 1/n_fft
  std::vector<float> col_weight;  ///< views x nu: Parker * half-fan * 0.5 * dbeta * sid/sdd
  /// Per view: cosine weight sdd / sqrt(sdd^2 + u^2 + v^2), u = u0 + i*su, v = v0 + j*sv.
  std::vector<float> cos_u0, cos_v0, cos_sdd;
  float su = 1, sv = 1;
  ReconSummary summary;         ///< short_scan, displaced_detector, arc, fan angle, notes
};
FdkPrep prepare_fdk(const ProjectionStack& p, const FdkOptions& opt);

/// The weighting and row filtering on the CPU: `in` views x nv x nu, `out` views x nv x
/// nu_out. Non-finite input pixels are set to 0; returns their count.
std::int64_t weight_filter_cpu(const FdkPrep& prep, const FloatBuffer& in, FloatBuffer& out);

/// CPU voxel-driven FDK backprojection: vol += sum_p q_p(u, v) / w^2. Axial geometry
/// runs AVX2 columns where the CPU has AVX2 and FMA, scalar columns elsewhere.
void fdk_backproject_cpu(const ProjectionStack& filtered, Volume& vol);
/// The same, view p taken at voxel (i, j, k) + d (index units) with d the three values
/// at 3 * voxel of fields[field_of_view[p]] (nullptr or a negative index: d = 0).
void fdk_backproject_warped_cpu(const ProjectionStack& filtered, Volume& vol, const std::vector<int>& field_of_view,
                                const std::vector<const float*>& fields);
/// Whether fdk_backproject_cpu can take its AVX2 path on this CPU.
bool cpu_has_avx2();
/// Makes fdk_backproject_cpu take its scalar path even where AVX2 runs (so that tests
/// compare the two on one machine); returns the previous setting. Process-wide: set it
/// only while no backprojection runs.
bool force_scalar_backprojection(bool on);

/// CPU ray-driven projector pair (exact trilinear). back_cpu gives each thread a volume
/// of its own (plain adds, summed in a fixed order) while those copies fit the copy
/// budget, else one shared volume with atomic adds. `frac`: each ray's samples lie
/// `frac` of a voxel apart along the index axis it crosses fastest (its step in mm is
/// frac / max_a |d_a|, d its direction in voxels per mm).
void forward_cpu(const Volume& x, ProjectionStack& y, double frac);
void back_cpu(const ProjectionStack& y, Volume& x, double frac);
/// Tests: sets back_cpu's copy budget in bytes (default 2 GiB; 0 forces the atomic
/// path); returns the previous one.
std::uint64_t set_back_copy_budget(std::uint64_t bytes);

/// Seconds since an arbitrary epoch (steady clock).
double now_s();

}  // namespace ct4d::recon::detail
