// `ct4d phantom`: writes the synthetic 4D breathing thorax as an acquisition folder.
#include <cstdio>
#include <filesystem>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/phantom/acquisition.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace ct4d::pipeline {

int run_phantom(const Context& ctx, const PhantomArgs& args) {
  if (args.list) {
    std::printf("presets:");
    for (const auto& n : phantom::preset_names()) std::printf(" %s", n.c_str());
    std::printf("\nsettings (--set key=value; values of preset %s):\n", args.preset.c_str());
    for (const auto& [k, v] : phantom::settings_of(phantom::preset(args.preset))) std::printf("  %s = %s\n", k.c_str(), v.c_str());
    return 0;
  }
  if (args.out.empty()) throw ConfigError("--out", "", "an output folder is required");
  phantom::AcquisitionSpec spec = phantom::preset(args.preset);
  if (args.seed >= 0) spec.seed = static_cast<std::uint64_t>(args.seed);
  spec.mu_water_per_mm = ctx.settings.get_double("physics.mu_water_per_mm");
  for (const auto& a : args.sets) {
    const auto eq = a.find('=');
    if (eq == std::string::npos || eq == 0) throw ConfigError("--set", a, "expected key=value");
    phantom::apply_setting(spec, a.substr(0, eq), a.substr(eq + 1));
  }
  // --force replaces only a folder ct4d wrote; the acquisition is written into an empty
  // staging folder and renamed into place when complete.
  OutputFolder staged("--out", args.out, args.force, {}, "phantom");
  log_info("phantom: preset " + spec.preset + ", seed " + std::to_string(spec.seed) + ", " + std::to_string(spec.views) +
           " views -> " + staged.path());
  const auto rep = phantom::write_acquisition(spec, staged.staging(), make_progress("phantom"));
  staged.commit();
  char b[256];
  std::snprintf(b, sizeof b, "phantom: %lld views, %.1f MB of HND, %lld files; projecting %.2f s, DICOM %.2f s, truth %.2f s, total %.2f s",
                static_cast<long long>(rep.views), rep.hnd_bytes / 1e6, static_cast<long long>(rep.files),
                rep.seconds_projecting, rep.seconds_writing, rep.seconds_truth, rep.seconds_total);
  log_info(b);
  return 0;
}

}  // namespace ct4d::pipeline
