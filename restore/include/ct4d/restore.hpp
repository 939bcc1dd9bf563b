#pragma once
/// @file restore.hpp
/// Prior-image restore of one breathing phase: the full-scan prior f0 is deformed by a
/// cubic B-spline free-form deformation so that its projections match the phase's views,
///
///     minimise g(phi) = ||W (P f(phi) - y)||^2 / d0 + mu TV_eta(f(phi)) / t0 + lambda R(phi),
///     f(phi)(x) = a f0(x + D_phi(x)) + b,
///
/// found by nonlinear conjugate gradient (Fletcher-Reeves or Polak-Ribiere+) with Armijo
/// backtracking, coarse to fine over control grids. After the prior-image deformation
/// method of the seed thesis (B-spline FFD of a prior by NLCG on a data term plus TV), with
/// the corrections in DESIGN.md: trilinear warp, the prior's central-difference gradient
/// sampled at x + D, a penalty on the displacement and a stop at the data floor.
///
/// Units and frames: volumes in 1/mm on their grid (ct4d/core/volume.hpp); D in mm along
/// the volume's index axes (for an identity direction, LPS x, y, z), f(phi)(x) = f0(x + D):
/// a point at x in the phase sits at x + D in the prior (the phantom's truth DVF
/// convention). Terms are normalised so one weight works across sizes: d0 the data term
/// at phi = 0, t0 the TV of the mapped prior, R the mean squared second difference of
/// the coefficients divided by the control spacing (dimensionless).
///
/// After the deformation, optionally (RestoreOptions::refine_iterations), an image step:
/// the warped prior is the start of a solve over the voxels themselves (data term, TV and
/// a pull towards the warped prior, the same solver), which a warp alone cannot do: give
/// back the sharpness and the densities that the motion-blurred prior lost. The field
/// returned is the warp's.
///
/// Rays that leave the volume through its top or bottom face (the body goes on past the
/// slab) or that miss it are left out of the data term (W = 0): the forward model holds
/// only what the volume contains.

#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "ct4d/core/backend.hpp"
#include "ct4d/core/projections.hpp"
#include "ct4d/core/volume.hpp"

namespace ct4d::restore {

/// Search direction of the nonlinear conjugate gradient.
enum class Direction {
  FletcherReeves,      ///< beta = |g_k|^2 / |g_{k-1}|^2 (the seed's choice)
  PolakRibierePlus     ///< beta = max(0, g_k . (g_k - g_{k-1}) / |g_{k-1}|^2)
};
Direction parse_direction(const std::string& s);  ///< "fr" | "pr+"; throws ConfigError
std::string to_string(Direction d);

/// Linear intensity map between the prior and the phase data, estimated before deforming.
enum class IntensityMap {
  Off,          ///< a = 1, b = 0
  Scale,        ///< a from least squares on the projections, b = 0
  ScaleOffset   ///< a, b from least squares on the projections (b over the whole volume box)
};
IntensityMap parse_intensity_map(const std::string& s);  ///< "off" | "scale" | "scale-offset"
std::string to_string(IntensityMap m);

/// True where every view's panel centre sits more than a pixel off its central ray along
/// u (a half-fan acquisition): the FDK's test for its displaced-detector weights, and the
/// restore's for refine_iterations_half_fan and refine_mu_half_fan.
bool offset_panel(const ProjectionStack& views);

/// Why the solver stopped.
enum class Termination {
  DataFloor,          ///< the data term reached its noise level (discrepancy principle)
  GradientTolerance,  ///< |grad| <= gradient_tolerance * |grad at start| (or exactly 0)
  CostChange,         ///< relative cost decrease below cost_tolerance
  IterationLimit,     ///< max_iterations reached (a result, not a failure)
  LineSearchFailed    ///< no step along the steepest descent lowered the cost
};
std::string to_string(Termination t);

/// One level of the coarse-to-fine schedule. A field of control spacing h needs neither
/// the prior's finest voxels nor the detector's finest pixels to be found: by default
/// (0) each level takes the coarsest image with voxels no larger than h / 7.5 (f in 1, 2,
/// 4) and the coarsest binning whose pixels, at the isocentre, are no larger than those
/// voxels; the result is always warped at full resolution.
struct Level {
  double control_spacing_mm = 30;  ///< B-spline control spacing (mm), every axis
  int image_downsample = 0;        ///< the prior averaged over f^3 voxels for this level (1, 2 or 4; 0: auto)
  int detector_binning = 0;        ///< the phase views averaged over b x b pixels for this level (1..8; 0: auto)
};

/// Restore settings. validate() throws ConfigError naming the field.
struct RestoreOptions {
  /// Coarse-to-fine levels, coarsest first; each control spacing equal to or half of the
  /// previous one (the coarse field is then exactly a field of the finer grid). Empty: one
  /// level of 30 mm.
  std::vector<Level> levels{Level{60, 0, 0}, Level{30, 0, 0}, Level{15, 0, 0}};
  double mu = 0.05;                ///< weight of TV_eta(f) / TV_eta(prior)  (0: off)
  double tv_eta = 1e-8;            ///< eta of TV (1/mm^2)^2: keeps flat regions finite
  double lambda = 1.0;             ///< weight of the bending penalty R  (0: off)
  IntensityMap intensity = IntensityMap::ScaleOffset;
  Direction direction = Direction::PolakRibierePlus;
  int restart_every = 20;          ///< steepest-descent restart every n iterations (and on loss of descent)
  int max_iterations = 40;         ///< per level
  double gradient_tolerance = 1e-4;   ///< relative to the gradient norm at the level's start
  double cost_tolerance = 1e-4;       ///< stop when (E_prev - E) / E_prev stays below this for 2 iterations
  /// Discrepancy principle: stop when the data term falls to (1 + data_floor_margin)
  /// times the noise floor estimated from the views (robust second differences along
  /// rows). Negative: never stop on the floor.
  double data_floor_margin = 0.05;
  double initial_step_mm = 1.0;    ///< first trial moves the largest coefficient this far (mm)
  double armijo_alpha = 1e-4;      ///< sufficient decrease
  double armijo_beta = 0.5;        ///< backtracking: the next trial is the quadratic's minimiser within [min(0.1, beta) t, beta t]
  double step_growth = 2.0;        ///< a step accepted at once starts the next search this much longer
  int max_trials = 12;             ///< backtracking trials per line search
  double step_fraction = 1.0;      ///< projector ray step as a fraction of a voxel along each ray's fastest axis
  /// Mass-preserving warp: the phase is (f0 o phi) det(D phi), the prior's attenuation
  /// carried with its tissue, so that a region the field compresses becomes denser (lung
  /// at exhale, a motion-smeared tumour pulled together) instead of keeping the prior's
  /// values over a wider region. Off: f0 o phi.
  bool mass_preserving = false;
  /// Reproducible on the GPU: the adjoint sums in 32-bit fixed point scaled to each
  /// level's geometry (recon::DeviceProjector), so the same phase restores to the same
  /// volume bit for bit, run to run (the CPU engine ignores it). Off: float atomics, and
  /// the result varies in its last digits with the order the card adds in, which the
  /// solver's line search can carry into different iteration counts.
  bool reproducible = true;
  /// Active control points (model only where motion is): at each level's start, a control
  /// point moves only when the norm of its gradient reaches this fraction of the 99th
  /// percentile over the level (the data pull from where the prior and the views
  /// disagree), or lies within `active_margin` points of one that does; the others stay
  /// frozen at their values from the coarser level. 0: every control point moves.
  double active_threshold = 0.0;
  int active_margin = 1;
  /// Target window (the method's region-of-interest mode): with target_radius_mm > 0,
  /// every level after the first (the only level, where there is one) moves only the
  /// control points whose support reaches the ball of that radius about the target; the
  /// rest of the field stays as the coarser level left it. The ball follows the target:
  /// its centre is the phase point that the field found so far carries onto target_mm.
  /// target_mm: patient LPS mm in the prior (a tumour's centre, say).
  Vec3 target_mm{0, 0, 0};
  double target_radius_mm = 0;
  /// Image refinement after the deformation (prior-image compressed sensing's image
  /// step): the warped prior f_w is the start of a second solve over the voxels
  /// themselves, minimise ||W (P f - y)||^2 / d_w + refine_mu TV_eta(f) / TV_eta(f_w) (the
  /// TV on the change f - f_w in the share refine_prior_tv) +
  /// refine_anchor ||f - f_w||^2 / ||f_w||^2 on the full-resolution views, by the same
  /// nonlinear conjugate gradient, stopped at the data floor, on cost change or after
  /// refine_iterations (with refine_holdout, every 8th view held out to check it: the
  /// refined image is kept only where it predicts those views better than the warped
  /// prior). A warp moves the prior's tissue but keeps its values: this step
  /// lets the views change what the motion-blurred prior got wrong (a tumour's smeared
  /// edge, the density of lung at exhale). 0: off (the restored phase is the warped prior).
  int refine_iterations = 20;
  /// The image step's iterations where the panel is offset (half fan: every view's
  /// detector shifted along u by more than a pixel), in place of refine_iterations: there
  /// the centre of the field is seen by every view but the rest by half of them, and the
  /// step needs more iterations to bring the tumour's edge in (bench/RESULTS.md: 20 leave
  /// its centre 0.5-0.7 mm off on 6 of 10 phases of `small` with the half-fan panel, 40 put
  /// it within 0.43 mm on all). Negative: refine_iterations there too. With
  /// refine_iterations 0 the step is off on every panel.
  int refine_iterations_half_fan = 40;
  double refine_mu = 1.0;
  /// The image step's TV weight where the panel is offset (half fan, as for
  /// refine_iterations_half_fan), in place of refine_mu: there most voxels are seen by half
  /// the views, and the same TV weight takes back more of the tumour's contrast than the
  /// views give (bench/RESULTS.md: on `small` with the half-fan panel, 0.7 puts the
  /// tumour's volume within 5% on every phase at -0.0004 NCC). Negative: refine_mu there too.
  double refine_mu_half_fan = 0.7;
  /// The share alpha (0..1) of the image step's TV taken on the change from the warped
  /// prior, as prior-image compressed sensing does: the TV term is
  /// ((1 - alpha) TV_eta(f) + alpha TV_eta(f - f_w)) / TV_eta(f_w). 0: the TV of the image
  /// alone. With alpha > 0 the step keeps the warped prior's edges where the views agree
  /// with them and pays only for the edges it adds or moves.
  double refine_prior_tv = 0.0;
  double refine_anchor = 0.0;
  /// The image step needs views from enough directions: it runs only where the phase's
  /// views cover at least this arc (degrees: 360 less the largest gap between their
  /// gantry angles). On a short arc the views do not determine the image, and the step
  /// would add the arc's streaks; the warp alone is the model there (the summary says so).
  double refine_min_arc_deg = 120;
  /// Hold every 8th view (from the fifth) out of the image step and keep the refined image
  /// only where it predicts them better than the warped prior. Off by default: with
  /// 10-14 views a phase the held-out views reject every phase's step, also where it puts
  /// the tumour nearer its truth (bench/RESULTS.md); with about 70 it costs nothing.
  bool refine_holdout = false;
  Device device = Device::Auto;
  int device_index = 0;            ///< CUDA device
  /// The field at every voxel in patient axes, interleaved (RestoreResult::displacement).
  /// Off: only along the index axes, planar (RestoreResult::field_index_axes), as the
  /// engine holds it: no conversion of three floats a voxel (stored_field takes either).
  bool patient_field = true;
  /// Called after every iteration: level, iteration, cost, data term (raw).
  std::function<void(int level, int iteration, double cost, double data)> progress;
  void validate() const;
};

/// One accepted iteration.
struct IterationRecord {
  int level = 0, iteration = 0;
  double cost = 0;       ///< normalised total
  double data = 0;       ///< raw weighted squared residual
  double tv = 0;         ///< raw TV_eta(f)
  double bending = 0;    ///< R(phi)
  double gradient_norm = 0;
  double step = 0;       ///< accepted step length t (coefficient units: mm per unit direction)
  int trials = 0;        ///< cost evaluations of its line search
  bool restart = false;  ///< the direction was reset to steepest descent
};

/// What a restore did (shaped like a Ceres summary).
struct RestoreSummary {
  Device device = Device::Cpu;
  Termination termination = Termination::IterationLimit;  ///< of the last level
  std::vector<Termination> level_terminations;
  std::vector<int> level_iterations;
  std::vector<int> level_coefficients;  ///< 3 x control points per level
  std::vector<int> level_active;        ///< coefficients free to move per level (the rest frozen)
  /// Target window: per level, the window's centre in the phase (patient mm; the target
  /// itself on levels without a window).
  std::vector<Vec3> level_target_mm;
  std::vector<Level> levels;            ///< the levels as run (auto resolved)
  int iterations = 0;                    ///< accepted iterations, all levels
  int cost_evaluations = 0;
  int gradient_evaluations = 0;
  std::vector<IterationRecord> history;
  double intensity_scale = 1, intensity_offset = 0;  ///< the map a, b (b in 1/mm)
  double initial_data = 0, final_data = 0;           ///< raw data term at phi = 0 and at the end (the finest level's views)
  double data_floor = 0;                              ///< estimated noise floor of the data term (finest level)
  double noise_sigma = 0;                             ///< estimated per-pixel noise of the views
  std::int64_t rays_used = 0, rays_excluded = 0;      ///< data weights W (finest level)
  double max_displacement_mm = 0;
  /// Image refinement (RestoreOptions::refine_iterations): accepted iterations, why it
  /// stopped, its data term (full-resolution views) at its start (the warped prior) and
  /// end, and its seconds (counted in the parts too).
  int refine_iterations = 0;
  int refine_iteration_limit = 0;  ///< the limit it ran under (refine_iterations, or refine_iterations_half_fan on an offset panel)
  double refine_mu = 0;  ///< the TV weight it ran with (refine_mu, or refine_mu_half_fan on an offset panel)
  double refine_arc_deg = 0;  ///< the arc the phase's views cover (360 less their largest gap), degrees
  bool refine_skipped_arc = false;  ///< the image step did not run: the views cover less than refine_min_arc_deg
  Termination refine_termination = Termination::IterationLimit;
  double refine_initial_data = 0, refine_final_data = 0, refine_data_floor = 0;
  /// With refine_holdout, every 8th view of the phase is held out of the image step; their
  /// data term at the warped prior and at the refined image (0 without the hold-out or
  /// where the phase has fewer than 5 views). The refined image is kept (refine_kept) only
  /// where it fits the views it was solved on better and, with the hold-out, predicts the
  /// held-out ones better.
  double refine_check_start = 0, refine_check_end = 0;
  bool refine_kept = false;
  double seconds_refine = 0;
  // Seconds per part, all levels.
  double seconds_setup = 0, seconds_warp = 0, seconds_forward = 0, seconds_adjoint = 0, seconds_bspline = 0,
         seconds_tv = 0, seconds_solver = 0, seconds_total = 0;
  /// Host-side parts: the coarser levels' problems (downsampled prior, binned views, ray
  /// weights) and their engines; the result (final check, the field and the warp at full
  /// resolution, their download and conversion to patient axes). seconds_setup and
  /// seconds_result leave out the kernels they run (counted in warp .. tv), so that the
  /// parts add up to at most the total.
  double seconds_levels = 0, seconds_result = 0;
  /// When each step of the restore ended (seconds from its start): a label and a time.
  std::vector<std::pair<std::string, double>> timeline;
  std::string notes;
};

/// The result: the restored phase, its field and the coefficients of the finest level.
struct RestoreResult {
  Volume volume;                  ///< a f0(x + D) + b on the prior's grid (1/mm)
  std::vector<float> displacement;  ///< D per voxel, (dx, dy, dz) interleaved, patient LPS mm (RestoreOptions::patient_field)
  /// Without patient_field: D per voxel along the index axes (mm), planar (all dx, then
  /// dy, then dz); empty otherwise.
  FloatBuffer field_index_axes;
  std::vector<float> coefficients;  ///< finest level, component-major (all x, then y, then z), mm
  std::array<int, 3> control_points{0, 0, 0};
  double control_spacing_mm = 0;
  RestoreSummary summary;
};

/// Restores one phase: `prior` (1/mm, orthonormal direction) deformed onto the views of
/// `views` (line integrals with geometry). Throws InvalidArgument on inconsistent input,
/// ConfigError on bad options, DeviceError / DeviceOutOfMemory from the GPU (the caller
/// may fall back to the CPU). Never returns non-finite voxels: a non-finite cost is a
/// rejected step.
RestoreResult restore(const Volume& prior, const ProjectionStack& views, const RestoreOptions& opt = {});

/// The inverse of the map y -> y + D(y) (D: what restore() returns, a phase point to its
/// place in the prior): U with x + U(x) = y where y + D(y) = x, for every voxel x of
/// `grid`. Found by the fixed point y <- x - D(y) with D trilinear (clamped at the grid's
/// edge), `iterations` steps; it converges where the map folds nowhere (|grad D| < 1).
/// D and U: (dx, dy, dz) interleaved per voxel of `grid`, patient mm.
std::vector<float> invert_field(const Volume& grid, const std::vector<float>& D, int iterations = 20);

/// The displacement field of B-spline coefficients (component-major, mm) with control
/// spacing h_mm anchored at `grid`'s voxel 0, evaluated on `grid`: (dx, dy, dz) per voxel
/// along the index axes (mm).
std::vector<float> evaluate_field(const Volume& grid, const std::array<int, 3>& control_points, double h_mm,
                                  const std::vector<float>& coefficients);

/// A restore's field as it is stored (ct4d restore --dvf, the pipeline's dvf_NN.mha and
/// the DICOM deformable registration): the points of a grid over the same extent as the
/// restored volume's (same origin, direction and far corner), spacing at most the one
/// asked and never finer than the volume's, with the B-spline model evaluated exactly at
/// each point; read back trilinearly, as a planning system reads a registration grid.
/// The spacing halves (down to the volume's own grid) until the trilinear read-back is
/// within `tolerance_mm` of the full-resolution field at every voxel of the volume.
struct StoredField {
  Volume grid;               ///< size, spacing, origin, direction (no data)
  std::vector<float> xyz;    ///< (dx, dy, dz) interleaved per point, patient LPS mm
  double max_error_mm = 0;   ///< largest |trilinear read-back - D| over the volume's voxels
  double spacing_asked_mm = 0;
  bool full_grid = false;    ///< the volume's own grid (nothing coarser was within tolerance, or asked)
  /// The coarsest grid tried and its read-back error (0 when none was tried).
  double coarsest_tried_mm = 0, coarsest_tried_error_mm = 0;
};
/// `grid`: the restored volume's grid; r: the restore's result (its displacement on
/// `grid`, interleaved in patient axes or planar along the index axes, and its
/// coefficients). spacing_mm <= 0: the volume's own grid.
StoredField stored_field(const Volume& grid, const RestoreResult& r, double spacing_mm, double tolerance_mm);

/// The grid of a stored field: `grid`'s extent with at most spacing_mm between points on
/// each axis (an axis already that fine keeps its points).
Volume field_grid(const Volume& grid, double spacing_mm);

/// D (interleaved, patient mm, on `field`'s grid) read trilinearly at continuous index c
/// of that grid, clamped at its edges.
Vec3 field_at(const Volume& field, const std::vector<float>& D, const Vec3& c);

/// Average of 2x2x2 (f = 2) or 4^3 voxels; the grid's voxel 0 moves to the block's centre.
Volume downsample(const Volume& v, int f);
/// Average of b x b detector pixels (line integrals); views and geometry kept.
ProjectionStack bin_views(const ProjectionStack& p, int b);

}  // namespace ct4d::restore
