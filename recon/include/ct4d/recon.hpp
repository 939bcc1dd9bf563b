#pragma once
/// @file recon.hpp
/// Circular cone-beam reconstruction: FDK (Feldkamp, Davis, Kress, J. Opt. Soc. Am. A 1,
/// 1984) with cosine, displaced-detector and Parker short-scan weights (Parker, Med.
/// Phys. 9, 1982; generalised to overscan by Wesarg et al., Med. Phys. 29, 2002), and a
/// ray-driven trilinear forward projector with its exact adjoint. CPU and CUDA backends
/// behind one interface, chosen by ct4d::Device.
///
/// Frames and units: volumes and projections as in ct4d/core (patient LPS mm, line
/// integrals dimensionless, attenuation 1/mm). The reconstructed values are 1/mm and
/// quantitative: with a full scan, the FDK of exact line integrals of mu is mu.

#include <cstdint>
#include <memory>
#include <string>

#include "ct4d/core/backend.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/core/projections.hpp"
#include "ct4d/core/volume.hpp"

namespace ct4d::recon {

/// Apodisation of the ramp filter. x = f / (cutoff * f_nyquist) in [0, 1]; zero beyond.
enum class RampWindow {
  RamLak,      ///< 1
  SheppLogan,  ///< sinc(x/2) = sin(pi x / 2) / (pi x / 2)
  Cosine,      ///< cos(pi x / 2)
  Hann         ///< (1 + cos(pi x)) / 2
};
RampWindow parse_ramp_window(const std::string& s);  ///< "ram-lak", "shepp-logan", "cosine", "hann"; throws ConfigError
std::string to_string(RampWindow w);

/// Three-way switch: decide from the geometry, force off, force on.
enum class Toggle { Auto, Off, On };

/// FDK settings. validate() throws ConfigError naming the field.
struct FdkOptions {
  RampWindow window = RampWindow::RamLak;
  double cutoff = 1.0;           ///< window cutoff as a fraction of the Nyquist frequency, (0, 1]
  int pad_factor = 2;            ///< rows are zero padded to the power of two >= pad_factor * nu (1..4)
  Toggle short_scan = Toggle::Auto;          ///< Parker weights (auto: arc shorter than a full turn)
  Toggle displaced_detector = Toggle::Auto;  ///< half-fan weights (auto: detector off-centre by > 1 pixel)
  Device device = Device::Auto;
  int device_index = 0;          ///< CUDA: the device that runs it (one worker per GPU passes its own)
  /// Cap on GPU memory used (bytes); 0: what the card reports free. Past it the volume is
  /// split into slabs along its third index axis and views are streamed in batches.
  std::uint64_t device_memory_limit_bytes = 0;
  int views_per_batch = 0;       ///< views uploaded and backprojected together on the GPU; 0: automatic
  /// GPU: pack views k and k + P/2 into one float2 texel (two updates per filtered
  /// fetch) when the scan is an equally spaced full turn with an even view count and the
  /// grid maps onto itself under the half turn; elsewhere the plain kernel runs. The
  /// packed image is within 1e-4 relative L2 of the plain one (measured 2e-5 at 512^3 x
  /// 680 views on an H100, 1.6x the plain kernel's rate).
  bool pack_views = true;
  /// GPU, with pack_views: where the view count is a multiple of 4 and the grid is square
  /// (even side) and maps onto itself under the quarter turn, four views (k + cP/4) go
  /// into one half4 texel, four updates per fetch (2.9 to 3.1 G updates per second at
  /// 512^3 x 680 on an H100, 1.9x pairs). The filtered values are stored in half
  /// precision after a power-of-two scale: measured 3.5e-5 relative L2 from the plain
  /// kernel at 680 views, 1.1e-4 at 68 (the rounding averages over the views), against
  /// 3.8e-4 between the CPU and the GPU. Elsewhere pairs (or the plain kernel) run.
  bool pack_quads = true;
  ProgressFn progress;           ///< may be empty
  void validate() const;
};

/// The FDK backprojection kernel that ran (none: a projection, not an FDK).
enum class BackprojectKernel {
  None,
  Cpu,    ///< the CPU's voxel-driven loop
  Plain,  ///< GPU, one view per texel: any geometry (clinical scans, phase bins)
  Pairs,  ///< GPU, views k and k + P/2 in one float2 texel: equally spaced full turns only
  Quads,  ///< GPU, views k + cP/4 in one half4 texel: equally spaced full turns, square grids
};
std::string to_string(BackprojectKernel k);

/// What a reconstruction or projection did: backend, splitting, weights, timings.
struct ReconSummary {
  Device device = Device::Cpu;   ///< backend that ran
  BackprojectKernel kernel = BackprojectKernel::None;  ///< FDK: the backprojection kernel that ran
  int slabs = 1;                 ///< volume pieces along the third index axis
  int view_batches = 1;          ///< view batches streamed through the GPU
  bool short_scan = false;       ///< Parker weights applied
  bool displaced_detector = false;  ///< half-fan weights applied
  double arc_rad = 0;            ///< angular range covered by the views
  double fan_half_angle_rad = 0; ///< largest |fan angle| of the detector
  double overlap_half_width_mm = 0;  ///< half-fan: half width of the central overlap (detector plane)
  double seconds_weight_filter = 0;
  double seconds_backproject = 0;
  double seconds_total = 0;
  std::string notes;             ///< plain words: what was split or decided, and why
};

/// FDK reconstruction of `proj` onto the grid of `volume` (size, spacing, origin and
/// direction are read; data is overwritten). Throws InvalidArgument on inconsistent
/// sizes or unsupported geometry (short scan with a displaced detector), DeviceError /
/// DeviceOutOfMemory from the GPU (the caller may retry with a memory limit or the CPU).
ReconSummary fdk(const ProjectionStack& proj, Volume& volume, const FdkOptions& opt = {});

/// The weighting and filtering stage of FDK alone, on the CPU: returns the stack with
/// cosine, half-fan, Parker, angular and scale factors applied and each row ramp
/// filtered. Backprojecting it with fdk_backproject gives fdk().
ProjectionStack fdk_weight_and_filter(const ProjectionStack& proj, const FdkOptions& opt,
                                      ReconSummary* summary = nullptr);
/// The FDK backprojection alone: volume = sum over views of q_p(u(x), v(x)) / w_p(x)^2,
/// w_p(x) the depth of x along the source-detector axis relative to the detector
/// (bilinear interpolation, zero outside the detector).
ReconSummary fdk_backproject(const ProjectionStack& filtered, Volume& volume, const FdkOptions& opt = {});

/// Motion-compensated FDK on the CPU: the FDK of `proj` in the frame of `volume` (the
/// reference), view p backprojected where each voxel's tissue was at that view's time:
/// voxel x takes the filtered view p at x + U(x), U = *fields[field_of_view[p]]
/// (dx, dy, dz interleaved per voxel of `volume`, patient mm); field_of_view[p] < 0 or
/// a null field: no motion for that view. Weights and filter are those of fdk() (the
/// scan's own geometry); the distance weight is taken at the displaced point. Throws
/// InvalidArgument on sizes that do not match. opt.device is not read: CPU only.
ReconSummary fdk_motion_compensated(const ProjectionStack& proj, Volume& volume, const FdkOptions& opt,
                                    const std::vector<int>& field_of_view,
                                    const std::vector<const std::vector<float>*>& fields);

/// The CUDA backend keeps device memory, texture arrays, FFT plans and page-locked host
/// buffers between calls for reuse at the same sizes (it frees them itself when an
/// allocation would fail). This frees them now, e.g. when a service goes idle. No-op
/// without CUDA.
void release_gpu_cache();

/// How the forward projector interpolates.
enum class Interpolation {
  Exact,   ///< trilinear in float arithmetic on both backends: forward and back are exact adjoints
  Texture  ///< CUDA: hardware trilinear texture fetch (8-bit fractional weights), faster, not an exact adjoint; CPU treats it as Exact
};

/// Projector settings. validate() throws ConfigError.
struct ProjectorOptions {
  Device device = Device::Auto;
  int device_index = 0;  ///< CUDA: the device that runs it
  /// Sampling step of each ray as a fraction of a voxel along the index axis the ray
  /// crosses fastest, (0, 4]: at 1 a sample a voxel plane, as in Joseph's method, and no
  /// axis advances more than that fraction of a voxel between samples.
  double step_fraction = 1.0;
  Interpolation interpolation = Interpolation::Exact;
  std::uint64_t device_memory_limit_bytes = 0;  ///< as in FdkOptions
  void validate() const;
};

/// The ray-driven forward projector P and its adjoint P^T. Rays go from the source to
/// each detector pixel centre, are clipped to the volume's support and sampled at
/// t = (m + 1/2) * step (mm from the source, m integer; step = step_fraction / max_a |d_a|,
/// d the ray's direction in voxels per mm, so each ray has its own) with trilinear interpolation
/// (zero outside the volume); P x = sum of samples * step (mm), so x in 1/mm gives line
/// integrals. back() applies the exact transpose of that sum.
class Projector {
 public:
  virtual ~Projector() = default;
  /// y = P x. y.geometry gives the views; y.data is resized and overwritten.
  virtual ReconSummary forward(const Volume& x, ProjectionStack& y) const = 0;
  /// x = P^T y. x's grid is read, its data resized and overwritten.
  virtual ReconSummary back(const ProjectionStack& y, Volume& x) const = 0;
  virtual Device device() const = 0;
};

/// The projector for opt.device (Auto resolves to CUDA when a device answers).
std::unique_ptr<Projector> make_projector(const ProjectorOptions& opt = {});

}  // namespace ct4d::recon
