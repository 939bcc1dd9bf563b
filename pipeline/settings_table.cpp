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
  };
  return specs;
}

}  // namespace ct4d::pipeline
