#pragma once
/// @file model.hpp
/// The analytic 4D breathing thorax phantom: closed-form shapes, exact line integrals,
/// voxelisation, a Lujan-type breathing model and the thorax at a breathing state.
/// Compute only (depends on ct4d_core alone).
///
/// Frame: DICOM patient coordinates (LPS, mm) of a head-first supine patient with the
/// isocentre at the origin: +x patient left, +y posterior, +z superior.
/// Attenuation: linear attenuation coefficient mu in 1/mm, additive: the value at a
/// point is the sum of the `mu_per_mm` of every shape containing it (a lung inside the
/// body carries mu(lung) - mu(body)). HU map as HU = 1000 (mu - mu_water) / mu_water
/// with mu_water = 0.0195 /mm by default (water at about 70 keV effective energy).

#include <cstdint>
#include <string>
#include <vector>

#include "ct4d/core/parallel.hpp"
#include "ct4d/core/projections.hpp"
#include "ct4d/core/volume.hpp"

namespace ct4d::phantom {

/// Default attenuation of water (1/mm), the value every conversion uses unless told.
constexpr double kMuWaterPerMm = 0.0195;

/// mu (1/mm) of a material given in HU.
inline double mu_from_hu(double hu, double mu_water = kMuWaterPerMm) { return mu_water * (1.0 + hu / 1000.0); }
/// HU of an attenuation mu (1/mm).
inline double hu_from_mu(double mu, double mu_water = kMuWaterPerMm) { return 1000.0 * (mu - mu_water) / mu_water; }

/// Closed-form solids, each defined in its own unit frame (local coordinates q):
/// Ellipsoid |q| <= 1; Cylinder q_x^2 + q_y^2 <= 1 and |q_z| <= 1 (axis along local z,
/// flat ends); Box |q_x|, |q_y|, |q_z| <= 1.
enum class ShapeKind { Ellipsoid, Cylinder, Box };

/// One solid with an affine pose: patient point p = centre_mm + rotation * (semi_axes_mm .* q).
/// `rotation` (row-major) has the local axes as columns; identity aligns them with LPS.
struct Shape {
  ShapeKind kind = ShapeKind::Ellipsoid;
  std::string name;
  Vec3 centre_mm{0, 0, 0};
  Vec3 semi_axes_mm{1, 1, 1};  ///< half lengths along the local axes (mm), > 0
  Mat3 rotation = kIdentity3;
  double mu_per_mm = 0.0;      ///< additive attenuation (1/mm), may be negative

  /// Length (mm) of the part of segment [a, b] inside the solid, in closed form.
  double chord_mm(const Vec3& a_mm, const Vec3& b_mm) const;
  /// True when p lies inside or on the surface.
  bool contains(const Vec3& p_mm) const;
  /// Local unit-frame coordinates of a patient point.
  Vec3 to_local(const Vec3& p_mm) const;
  /// Patient point of local unit-frame coordinates.
  Vec3 to_patient(const Vec3& q) const;
  /// Axis-aligned bounding box (patient mm), lo and hi corners.
  void bounds(Vec3& lo_mm, Vec3& hi_mm) const;
  /// Radius (mm) of a sphere about centre_mm enclosing the solid.
  double bounding_radius_mm() const;
};

/// A static analytic phantom: a sum of solids.
class AnalyticPhantom {
 public:
  AnalyticPhantom() = default;
  explicit AnalyticPhantom(std::vector<Shape> shapes) : shapes_(std::move(shapes)) {}
  void add(const Shape& s) { shapes_.push_back(s); }
  const std::vector<Shape>& shapes() const { return shapes_; }
  std::vector<Shape>& shapes() { return shapes_; }

  /// Integral of mu (dimensionless) along the segment a -> b (patient mm), exact.
  double line_integral(const Vec3& a_mm, const Vec3& b_mm) const;
  /// mu (1/mm) at a point: the sum over the solids containing it.
  double mu_at(const Vec3& p_mm) const;

 private:
  std::vector<Shape> shapes_;
};

/// Options for projecting and voxelising.
struct ProjectOptions {
  /// Sub-pixel rays per detector pixel along each axis (1: one ray through the pixel
  /// centre; n: n*n rays on a regular sub-grid, their line integrals averaged).
  int supersample = 1;
  ProgressFn progress;  ///< called per batch of views, may be empty
};

/// Fills `stack.data` (allocating it when empty) with the exact line integrals of `p`
/// along every pixel's ray from the source (ct4d::view_vectors of stack.geometry).
/// Parallel over views.
void project(const AnalyticPhantom& p, ProjectionStack& stack, const ProjectOptions& opt = {});

/// Voxelises `p` onto `vol`'s grid (vol.size, spacing, origin, direction must be set;
/// data is allocated): each voxel is the mean of mu over ss^3 regular sub-samples of
/// the voxel (ss = supersample >= 1). Parallel over slices.
void voxelise(const AnalyticPhantom& p, Volume& vol, int supersample = 3, double mu_scale = 1.0);

// --------------------------------------------------------------------------------------
// Breathing

/// The breathing state of the patient at one instant.
/// s: amplitude in units of the nominal amplitude: 0 at a nominal end exhale, 1 at a
///    nominal end inhale (a deep breath exceeds 1; baseline drift shifts it).
/// h: hysteresis coordinate in [-1, 1]: positive while exhaling, negative while
///    inhaling (sin of the cycle phase), drives motion that differs between the paths.
/// phase: breathing phase in [0, 1), 0 = end inhale (the cycle's peak), 0.5 near end
///    exhale; the truth every phase sorter is measured against.
struct BreathingState {
  double s = 0.0;
  double h = 0.0;
  double phase = 0.0;
  int cycle = -1;           ///< index of the breathing cycle, -1 before the first
  bool irregular = false;   ///< inside a deep breath or a pause
};

/// Parameters of the Lujan-type breathing model
/// s(t) = A_k cos^{2n}(pi u) + drift * t, u the position within cycle k (0 at its peak).
/// Each cycle k has its own period T_k (uniform in [period_min_s, period_max_s]) and peak
/// amplitude A_k (1 +- amplitude_variation, uniform), drawn from `seed`. The exhale half
/// of cycle k uses A_k, its inhale half A_{k+1}, so s is continuous.
struct BreathingParams {
  double period_min_s = 3.5;
  double period_max_s = 4.5;
  double amplitude_variation = 0.1;  ///< relative, +-
  int n = 2;                         ///< Lujan exponent (cos^{2n}); 1 = sinusoid-like
  double drift_per_s = 0.0;          ///< baseline drift of s per second
  double start_phase = 0.0;          ///< phase (0..1) of the first cycle at t = 0
  /// Irregular episodes: times (s) at which the cycle containing them becomes a deep
  /// breath (peak amplitude times deep_breath_factor) or is followed by a pause held at
  /// end exhale for pause_s.
  std::vector<double> deep_breath_at_s;
  double deep_breath_factor = 1.8;
  std::vector<double> pause_at_s;
  double pause_s = 4.0;
  std::uint64_t seed = 1;
};

/// One breathing cycle of the model (times in s).
struct BreathingCycle {
  double t_start_s = 0;    ///< peak inhale that opens the cycle
  double period_s = 4;     ///< peak to peak, without the pause
  double pause_s = 0;      ///< hold at end exhale inserted in the middle of the cycle
  double amplitude = 1;    ///< peak amplitude at the cycle's start
  bool deep = false;
  double duration_s() const { return period_s + pause_s; }
};

/// A breathing trace generated once for [0, duration] (s), evaluated anywhere in it.
class BreathingModel {
 public:
  BreathingModel() = default;
  /// Generates the cycles covering [-period_max, duration_s + period_max].
  BreathingModel(const BreathingParams& p, double duration_s);
  /// The state at time t (s). Exact and deterministic.
  BreathingState at(double t_s) const;
  const std::vector<BreathingCycle>& cycles() const { return cycles_; }
  const BreathingParams& params() const { return params_; }

 private:
  BreathingParams params_;
  std::vector<BreathingCycle> cycles_;
};

// --------------------------------------------------------------------------------------
// The thorax

/// Motion amplitudes (mm) at s = 1 (and h = 1 for the hysteresis term).
struct MotionParams {
  double diaphragm_si_mm = 15.0;      ///< lung base and diaphragm domes move inferior
  double tumour_si_mm = 12.0;         ///< tumour moves inferior
  double tumour_ap_mm = 2.0;          ///< tumour moves anterior with s
  double tumour_hysteresis_mm = 2.0;  ///< tumour AP offset times h (loop width)
  double tumour_lr_mm = 1.0;          ///< tumour moves toward patient right with s
  double chest_wall_ap_mm = 4.0;      ///< anterior body surface moves anterior
  double heart_si_mm = 4.0;           ///< heart moves inferior
};

/// A tumour in the right lung (patient right = -x).
struct TumourParams {
  Vec3 centre_mm{-68, 0, 20};   ///< at s = 0 (the right lung is centred at (-70, -3, 30))
  Vec3 semi_axes_mm{10, 9, 11}; ///< an ellipsoid 18-22 mm across
  double hu = 30.0;
};

/// Parameters of the thorax (geometry at s = 0, end exhale).
struct ThoraxParams {
  double mu_water_per_mm = kMuWaterPerMm;
  double body_semi_lr_mm = 125.0;   ///< body outline, elliptic cylinder along z
  double body_semi_ap_mm = 95.0;
  double body_half_length_mm = 180.0;
  double body_centre_y_mm = 0.0;
  double body_hu = 20.0;
  double lung_hu = -800.0;
  double heart_hu = 50.0;
  double bone_hu = 700.0;
  double liver_hu = 60.0;
  bool ribs = true;
  /// Two bone spheres that make left/right, anterior/posterior and superior/inferior
  /// differ clearly: "marker_las" (r 10 mm at x +45, y -65, z +65: patient left, anterior,
  /// superior) and "marker_rpi" (r 8 mm at x -30, y +35, z -50). Static.
  bool orientation_markers = false;
  std::vector<TumourParams> tumours{TumourParams{}};
  MotionParams motion;
  /// Scales every lateral (x) size and position: > 1 makes a wider patient (truncation).
  double lateral_scale = 1.0;
};

/// The analytic thorax whose structures move affinely with the breathing state.
class Thorax {
 public:
  explicit Thorax(const ThoraxParams& p = {});
  /// The static phantom at breathing state `st` (uses st.s and st.h).
  AnalyticPhantom at(const BreathingState& st) const;
  /// The pose of one named structure at a state; throws InvalidArgument for an unknown name.
  Shape shape_at(const std::string& name, const BreathingState& st) const;
  /// Names of the structures, in the order `at` emits them.
  std::vector<std::string> names() const;
  /// True displacement D at patient point x (in state `to`) such that a point at x in
  /// state `to` sits at x + D in state `from`: f_to(x) = f_from(x + D(x)). Inside a
  /// structure D follows that structure's affine motion (the innermost moving one:
  /// tumour, then lungs, diaphragm domes and heart, then the body); outside the body
  /// and in static structures D = 0. Sliding boundaries make D discontinuous.
  Vec3 displacement(const Vec3& x_mm, const BreathingState& to, const BreathingState& from) const;
  const ThoraxParams& params() const { return params_; }

 private:
  struct Moving {
    Shape base;               ///< pose at s = 0, h = 0
    Vec3 dcentre_ds{0, 0, 0}; ///< centre shift per unit s (mm)
    Vec3 dsemi_ds{0, 0, 0};   ///< semi-axis change per unit s (mm)
    Vec3 dcentre_dh{0, 0, 0}; ///< centre shift per unit h (mm)
    int priority = 0;         ///< for displacement: higher wins; <= 0 = ignored
    bool fixed = false;       ///< a static structure: D = 0 where it wins
  };
  Shape pose(const Moving& m, const BreathingState& st) const;
  ThoraxParams params_;
  std::vector<Moving> parts_;
};

/// Projects each view at its own breathing state: states[p] is view p's state.
/// The thorax is posed once per view. Parallel over views.
void project_4d(const Thorax& t, const std::vector<BreathingState>& states, ProjectionStack& stack,
                const ProjectOptions& opt = {});

}  // namespace ct4d::phantom
