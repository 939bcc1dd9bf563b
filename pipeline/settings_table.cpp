// The table of every ct4d setting. Keep config/default.yaml in step (a test checks).
#include "settings.hpp"

namespace ct4d::pipeline {

namespace {
constexpr double kNoRange = 0;  // min > max disables the range check
}

const std::vector<SettingSpec>& setting_specs() {
  using T = SettingType;
  static const std::vector<SettingSpec> specs = {
      {"device", T::String, "auto", 1, kNoRange, "", "auto|cpu|cuda",
       "compute backend: auto uses CUDA when a device answers"},
      {"threads", T::Int, "0", 0, 1024, "", "", "CPU threads for the CPU kernels; 0 = all hardware threads"},
      {"log.json", T::Bool, "false", 1, kNoRange, "", "", "log JSON lines (for the service) instead of text"},
      {"log.level", T::String, "info", 1, kNoRange, "", "trace|debug|info|warn|error", "least severe level logged"},
      {"physics.mu_water_per_mm", T::Double, "0.0195", 1e-4, 1.0, "1/mm", "",
       "linear attenuation of water at the effective beam energy: HU = 1000 (mu - mu_water) / mu_water"},
      {"ingest.binning", T::Int, "1", 1, 2, "", "", "detector binning at ingest: 1 (none) or 2 (2x2 average of intensities)"},
      {"ingest.dark", T::Double, "0", 0, 1e9, "counts", "", "dark level subtracted from I and I0"},
      {"ingest.i0", T::Double, "0", 0, 1e12, "counts", "",
       "unattenuated intensity I0; 0 = estimate per view from its unattenuated pixels"},
      {"ingest.i0_percentile", T::Double, "99.5", 50, 100, "%", "",
       "percentile of a view's pixels taken as its I0 when I0 is estimated"},
      {"ingest.saturation", T::Double, "0", 0, 1e12, "counts", "",
       "pixels at or above are saturated and repaired; 0 = no saturation check"},
      {"ingest.use_norm_chamber", T::Bool, "true", 1, kNoRange, "", "",
       "scale a configured or flood I0 by each view's norm chamber reading"},
      {"ingest.orientation", T::String, "auto", 1, kNoRange, "", "auto|HFS|FFS|HFP|FFP",
       "patient orientation on the couch; auto: the planning CT's Patient Position (HFS, with a warning, when the "
       "acquisition has none); a value that disagrees with the data is an error"},
      {"ingest.trace_sync", T::String, "xray-window", 1, kNoRange, "", "xray-window|offset",
       "how the RPM clock is aligned with the projections: the ttlin x-ray window, or ingest.trace_offset_s"},
      {"ingest.trace_offset_s", T::Double, "0", -1e9, 1e9, "s",
       "", "trace time of the first projection minus its scan time, used when ingest.trace_sync is offset"},
      {"ingest.require_trace", T::Bool, "false", 1, kNoRange, "", "", "refuse an acquisition without an RPM trace"},
      {"sorting.signal", T::String, "auto", 1, kNoRange, "", "auto|rpm|row-pca|body-area|shroud",
       "breathing signal that sorts: rpm (the trace), row-pca (attenuation per detector row, first principal "
       "component), body-area (the body outline's pixel count per view), shroud (Amsterdam shroud); auto takes the RPM "
       "trace when there is one, else the image signal of best quality"},
      {"sorting.cross_check", T::Bool, "true", 1, kNoRange, "", "",
       "also compute the image signals (row-pca, body-area, Amsterdam shroud) and report their correlations"},
      {"sorting.bins", T::Int, "10", 1, 100, "", "", "number of breathing bins (amplitude mode: even)"},
      {"sorting.mode", T::String, "phase", 1, kNoRange, "", "phase|amplitude",
       "bin by phase, or by amplitude with inhale and exhale kept apart"},
      {"sorting.phase_method", T::String, "auto", 1, kNoRange, "", "auto|device|linear|local",
       "phase from the device's own phase column (RPM), linear between end inhales, or piecewise linear through end "
       "exhale; auto: device when the signal that sorts has one, else linear"},
      {"sorting.rpm_inhale", T::String, "auto", 1, kNoRange, "", "auto|up|down",
       "which way the RPM amplitude goes on inhale; auto reads it from the RPM's own phase column"},
      {"sorting.sync_tolerance_s", T::Double, "0.2", 0, 1e6, "s", "",
       "largest accepted disagreement between the RPM x-ray window and the projections' time span; a larger one is "
       "flagged in the sort result (sort.json sync.ok, warnings)"},
      {"sorting.min_period_s", T::Double, "1.5", 0.1, 60, "s", "", "shortest breathing period searched"},
      {"sorting.max_period_s", T::Double, "12", 0.2, 120, "s", "", "longest breathing period searched"},
      {"sorting.hysteresis", T::Double, "0.3", 0.01, 0.9, "", "",
       "peak search hysteresis as a fraction of the signal's 5-95 percentile range"},
      {"sorting.max_period_deviation", T::Double, "0.35", 0.01, 10, "", "",
       "a cycle whose period differs from the median by more than this fraction is irregular"},
      {"sorting.min_amplitude_ratio", T::Double, "0.5", 0, 1, "", "",
       "a cycle whose amplitude is below this fraction of the median is irregular"},
      {"sorting.max_amplitude_ratio", T::Double, "1.4", 1, 100, "", "",
       "a cycle whose higher peak exceeds the median amplitude by this factor is irregular"},
      {"sorting.exclude_irregular", T::Bool, "true", 1, kNoRange, "", "",
       "views in irregular cycles (and RPM-flagged samples) get no bin"},
      {"sorting.exclude_extrapolated", T::Bool, "true", 1, kNoRange, "", "",
       "views before the first or after the last end inhale of the signal get no bin (their phase is extrapolated)"},
      {"sorting.min_snr", T::Double, "0", 0, 1000, "", "",
       "a cycle whose swing is below this many times its noise (RMS about the smoothed signal) is irregular; 0 = off"},
      {"sorting.min_views_per_bin", T::Int, "10", 1, 100000, "views", "",
       "a bin with fewer views cannot support a reconstruction"},
      {"sorting.max_gap_deg", T::Double, "40", 0, 360, "deg", "",
       "a bin whose largest angular gap exceeds this cannot support a reconstruction"},
      {"sorting.bin_policy", T::String, "warn", 1, kNoRange, "", "warn|error|ignore",
       "what a bin that cannot support a reconstruction is"},
      {"sorting.unusable_bin", T::String, "warn", 1, kNoRange, "", "warn|error",
       "what fdk, restore and export do with a bin that sorting marked not usable: warn, or refuse it"},
      {"sorting.body_region", T::String, "outline", 1, kNoRange, "", "outline|lung",
       "what the body-area signal counts: the pixels inside the body outline (threshold and morphology), or the lung "
       "pixels inside it"},
      {"sorting.angle_harmonics", T::Int, "4", 0, 20, "", "",
       "harmonics of the gantry angle removed from the body-area signal"},
      {"fdk.size_xy", T::Int, "0", 0, 4096, "voxels", "",
       "FDK grid along x and y, centred on the isocentre; 0 = the geometry's fully sampled field of view"},
      {"fdk.size_x", T::Int, "0", 0, 4096, "voxels", "", "FDK grid along x (patient left-right); 0 = fdk.size_xy"},
      {"fdk.size_y", T::Int, "0", 0, 4096, "voxels", "", "FDK grid along y (anterior-posterior); 0 = fdk.size_xy"},
      {"fdk.size_z", T::Int, "0", 0, 4096, "voxels", "",
       "FDK grid along z (the rotation axis); 0 = the detector's axial coverage at the isocentre"},
      {"fdk.spacing_xy_mm", T::Double, "1", 0.05, 20, "mm", "", "FDK grid: voxel spacing along x and y"},
      {"fdk.spacing_z_mm", T::Double, "1", 0.05, 20, "mm", "", "FDK grid: voxel spacing along z"},
      {"fdk.window", T::String, "hann", 1, kNoRange, "", "ram-lak|shepp-logan|cosine|hann", "ramp filter window"},
      {"fdk.cutoff", T::Double, "1", 0.05, 1, "", "", "ramp window cutoff as a fraction of the Nyquist frequency"},
      {"fdk.pad_factor", T::Int, "2", 1, 4, "", "", "rows zero padded to the power of two >= pad_factor x width"},
      {"fdk.short_scan", T::String, "auto", 1, kNoRange, "", "auto|on|off",
       "Parker short-scan weights: auto applies them when the views cover less than a full turn"},
      {"fdk.displaced_detector", T::String, "auto", 1, kNoRange, "", "auto|on|off",
       "half-fan weights: auto applies them when the detector is off-centre by more than a pixel"},
      {"fdk.gpu_memory_limit_mb", T::Double, "0", 0, 1e7, "MiB", "",
       "GPU memory FDK may use; 0 = what the card has free (past it the volume is split into slabs)"},
  };
  return specs;
}

}  // namespace ct4d::pipeline
