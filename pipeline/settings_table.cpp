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
      {"ingest.orientation", T::String, "HFS", 1, kNoRange, "", "HFS|FFS|HFP|FFP", "patient orientation on the couch"},
      {"ingest.trace_sync", T::String, "xray-window", 1, kNoRange, "", "xray-window|offset",
       "how the RPM clock is aligned with the projections: the ttlin x-ray window, or ingest.trace_offset_s"},
      {"ingest.trace_offset_s", T::Double, "0", -1e9, 1e9, "s",
       "", "trace time of the first projection minus its scan time, used when ingest.trace_sync is offset"},
      {"ingest.require_trace", T::Bool, "false", 1, kNoRange, "", "", "refuse an acquisition without an RPM trace"},
  };
  return specs;
}

}  // namespace ct4d::pipeline
