#pragma once
/// @file engine.hpp
/// The restore's compute backend behind one interface: the CPU reference and CUDA. An
/// engine holds one level's problem (the mapped prior, its gradient, the views, the
/// data weights and a control grid) and a few coefficient vectors in slots, on its own
/// device; the solver (solver.cpp) sees only slots and scalars, so on the GPU nothing
/// but scalars crosses the bus during a solve. Free of CUDA types.

#include <array>
#include <cstdint>
#include <memory>
#include <vector>

#include "bspline.hpp"
#include "pointwise.hpp"
#include "ct4d/restore.hpp"

namespace ct4d::restore::detail {

/// A volume's grid as the per-voxel code takes it.
inline Dims dims_of(const Volume& v) {
  return {static_cast<int>(v.size[0]), static_cast<int>(v.size[1]), static_cast<int>(v.size[2]), static_cast<float>(v.spacing_mm[0]),
          static_cast<float>(v.spacing_mm[1]), static_cast<float>(v.spacing_mm[2])};
}

/// The raw terms of the cost at one coefficient vector.
struct Terms {
  double data = 0;     ///< sum W (P f - y)^2
  double tv = 0;       ///< sum sqrt(|grad f|^2 + eta)  (0 when not asked)
  /// The engine's own penalty (0 when not asked): R(phi) for a warp engine, the squared
  /// distance sum (f - f_start)^2 to the starting image for an image engine.
  double bending = 0;
};

/// Weights of the terms in the cost E = wd data + wtv tv + wr bending.
struct Weights {
  double data = 1, tv = 0, bending = 0;
};

/// Seconds per part, accumulated by the engine.
struct PartTimes {
  double warp = 0, forward = 0, adjoint = 0, bspline = 0, tv = 0;
  double total() const { return warp + forward + adjoint + bspline + tv; }
};

/// The problem of one level as the engine receives it (host arrays).
struct LevelProblem {
  Volume prior;                 ///< f0 on this level's grid (1/mm)
  ProjectionStack views;        ///< y with geometry (this level's binning)
  std::vector<float> weights;   ///< W per pixel (0 or 1), views x nv x nu
  ControlGrid control;          ///< anchored in this level's voxel coordinates
  double step_fraction = 1;     ///< projector ray step, fraction of a voxel along each ray's fastest axis
  double tv_eta = 1e-8;
  bool mass_preserving = false;  ///< f = (f0 o phi) det(D phi) instead of f0 o phi
  bool reproducible = true;      ///< CUDA: the adjoint in 32-bit fixed point (RestoreOptions::reproducible)
};

class Engine {
 public:
  virtual ~Engine() = default;
  virtual Device device() const = 0;
  /// Coefficient count (3 x control points).
  virtual std::size_t size() const = 0;
  /// Linear least squares of y on (P f0, P 1) with the weights: returns {a, b} (b = 0
  /// when `offset` is false); {1, 0} when the system is singular.
  virtual std::array<double, 2> fit_intensity(bool offset) = 0;
  /// f0 <- a f0 + b (and its gradient <- a gradient).
  virtual void map_intensity(double a, double b) = 0;

  // Coefficient vectors in slots 0..kSlots-1.
  static constexpr int kSlots = 6;
  virtual void upload(int slot, const std::vector<float>& host) = 0;
  virtual std::vector<float> download(int slot) = 0;
  virtual void zero(int slot) = 0;
  virtual void copy(int dst, int src) = 0;
  virtual double dot(int a, int b) = 0;
  virtual double max_abs(int a) = 0;
  /// y <- y + s x
  virtual void axpy(double s, int x, int y) = 0;
  /// dst <- a + s x  (the line search's trial point)
  virtual void add_scaled(int dst, int a, double s, int x) = 0;
  /// d <- -g + beta d
  virtual void direction_update(int d, int g, double beta) = 0;
  /// a <- a * m, element by element (m: the active coefficients' 0/1 mask)
  virtual void multiply(int a, int m) = 0;

  /// The terms at coefficients `slot`; `tv`, `bending`: compute those terms. Keeps the
  /// warped image, the residual and the field for gradient().
  virtual Terms cost(int slot, bool tv, bool bending) = 0;
  /// dE/dphi of wd data + wtv tv + wr bending at the point of the last cost() call,
  /// into `out`.
  virtual void gradient(const Weights& w, int out) = 0;
  /// The field and the warped prior at coefficients `slot`, without projecting (the final
  /// image at full resolution); warped() and field() then return them.
  virtual void warp(int slot) = 0;
  /// The warped prior and the field (mm along index axes, component-major: the x
  /// component of every voxel, then y, then z) at the last cost() or warp().
  virtual Volume warped() = 0;
  virtual FloatBuffer field() = 0;
  virtual const PartTimes& times() const = 0;
  /// Image engines: sum C (P f - y)^2 at the slot's image over the check pixels C
  /// (ImageProblem::check_weights), views the solve leaves out; it replaces the state of
  /// the last cost() (call cost() again before gradient()). Other engines throw.
  virtual double check_data(int slot);
};

/// An engine whose coefficient slots live in host memory: the slot arithmetic of the CPU
/// backend (and of engines written for tests), sums in double.
class HostSlotEngine : public Engine {
 public:
  explicit HostSlotEngine(std::size_t coefficients);
  std::size_t size() const override { return slots_[0].size(); }
  void upload(int slot, const std::vector<float>& host) override;
  std::vector<float> download(int slot) override { return slots_[slot]; }
  void zero(int slot) override;
  void copy(int dst, int src) override { slots_[dst] = slots_[src]; }
  double dot(int a, int b) override;
  double max_abs(int a) override;
  void axpy(double s, int x, int y) override;
  void add_scaled(int dst, int a, double s, int x) override;
  void direction_update(int d, int g, double beta) override;
  void multiply(int a, int m) override;

 protected:
  std::array<std::vector<float>, kSlots> slots_;
};

/// The intensity map's least squares from the weighted sums of q1 = P f0, q2 = P 1, y:
/// {a, b}; {1, 0} (or b = 0) where the system is singular or a is not positive.
std::array<double, 2> solve_map(double s11, double s12, double s22, double s1y, double s2y, bool offset);

std::unique_ptr<Engine> make_cpu_engine(const LevelProblem& p);

/// The image refinement's problem: the unknowns are the voxels of f themselves, started
/// at (and held near, by the penalty) the warped prior f_start.
struct ImageProblem {
  Volume start;                 ///< f_start (1/mm)
  ProjectionStack views;        ///< y with geometry (full resolution)
  std::vector<float> weights;   ///< W per pixel (0 or 1)
  std::vector<float> check_weights;  ///< C per pixel (0 or 1): the held-out views' rays (empty: none)
  double step_fraction = 1;
  double tv_eta = 1e-8;
  bool reproducible = true;
  double prior_tv = 0;          ///< alpha: the TV term is (1 - alpha) TV(f) + alpha TV(f - f_start)
};
/// An engine over voxels: size() is the voxel count, cost() the terms of f = the slot's
/// voxels (tv: (1 - alpha) TV_eta(f) + alpha TV_eta(f - f_start), alpha =
/// ImageProblem::prior_tv; penalty: sum (f - f_start)^2), gradient() dE/df; warp(slot) makes the slot the
/// image warped() returns (as cost(slot) does); field() is empty; fit_intensity /
/// map_intensity are not offered (they throw). Slot kX (0) starts at f_start, the others
/// at 0.
std::unique_ptr<Engine> make_cpu_image_engine(const ImageProblem& p);
/// Throws DeviceError where CUDA is not compiled in or no device answers.
std::unique_ptr<Engine> make_cuda_image_engine(const ImageProblem& p, int device_index);
/// Throws DeviceError where CUDA is not compiled in or no device answers.
std::unique_ptr<Engine> make_cuda_engine(const LevelProblem& p, int device_index);

/// The data weights W: 1 for rays that enter and leave the volume's box through its
/// lateral faces (x and y index faces), 0 for rays that cross its top or bottom face (the
/// third index axis) or miss it.
std::vector<float> data_weights(const ProjectionStack& views, const Volume& grid, std::int64_t* used);

/// Robust per-pixel noise sigma of the views: the median of squared fourth differences
/// along u of weighted pixels, as a Gaussian's.
double noise_sigma(const ProjectionStack& views, const std::vector<float>& w);
/// sum of TV_eta over the voxels of f (grid d), on the host's threads.
double tv_sum(const float* f, const Dims& d, float eta);

}  // namespace ct4d::restore::detail
