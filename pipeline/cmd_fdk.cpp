// `ct4d fdk DIR --out FILE [--phases CSV --phase K]`: FDK of an ingested folder
// (projections.mha + geometry.xml written by `ct4d ingest`), the full scan or one bin.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/recon.hpp"
#include "inputs.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

recon::Toggle toggle(const std::string& key, const std::string& v) {
  if (v == "auto") return recon::Toggle::Auto;
  if (v == "on") return recon::Toggle::On;
  if (v == "off") return recon::Toggle::Off;
  throw ConfigError(key, v, "expected auto, on or off");
}

/// MemAvailable of /proc/meminfo in bytes; 0 where it cannot be read.
std::uint64_t available_memory_bytes() {
  std::ifstream f("/proc/meminfo");
  std::string key;
  std::uint64_t kib = 0;
  std::string unit;
  while (f >> key >> kib >> unit)
    if (key == "MemAvailable:") return kib * 1024;
  return 0;
}

/// A grid (with the projections and their filtered copy) that cannot fit in memory is
/// refused before anything is allocated, with the size it needs.
void check_memory(const Settings& s, const fs::path& projections) {
  const auto nxy = static_cast<std::uint64_t>(s.get_int("fdk.size_xy")), nz = static_cast<std::uint64_t>(s.get_int("fdk.size_z"));
  const std::uint64_t volume = nxy * nxy * nz * sizeof(float);
  std::error_code ec;
  const std::uint64_t proj = static_cast<std::uint64_t>(fs::file_size(projections, ec));
  const std::uint64_t need = volume + (ec ? 0 : 2 * proj);
  const std::uint64_t have = available_memory_bytes();
  if (have > 0 && need > have) {
    char b[200];
    std::snprintf(b, sizeof b, "%llu x %llu x %llu voxels need %.1f GiB with the projections; %.1f GiB of memory is available",
                  static_cast<unsigned long long>(nxy), static_cast<unsigned long long>(nxy),
                  static_cast<unsigned long long>(nz), need / 1073741824.0, have / 1073741824.0);
    throw ConfigError("fdk.size_xy, fdk.size_z", std::to_string(nxy) + ", " + std::to_string(nz), b);
  }
}

/// Everything about the arguments that can be checked before the projections are read
/// and the volume computed.
void check_fdk_args(const FdkArgs& args) {
  const fs::path dir = args.input;
  require_input("input", args.input, true);
  if (!args.phases.empty()) require_input("--phases", args.phases, false);
  if (args.phase_set && args.phases.empty()) throw ConfigError("--phase", std::to_string(args.phase), "needs the phase table (--phases FILE)");
  if (!args.phases.empty() && !args.phase_set)
    throw ConfigError("--phases", args.phases, "needs --phase K, the bin to reconstruct (without both: the full scan)");
  if (args.phase_set && args.phase < 0) throw ConfigError("--phase", std::to_string(args.phase), "a phase bin is >= 0");
  check_output_file("--out", args.out, args.force, {".mha", ".nrrd"},
                    {(dir / "projections.mha").string(), (dir / "geometry.xml").string(), args.phases});
}

}  // namespace

int run_fdk(const Context& ctx, const FdkArgs& args) {
  const Settings& s = ctx.settings;
  const fs::path dir = args.input;
  check_fdk_args(args);
  check_memory(s, dir / "projections.mha");
  ProjectionStack p = read_ingested(args.input, s);
  std::string what = "full scan";
  if (args.phase_set) {
    const auto idx = views_of_bin(args.phases, args.phase, p.count());
    if (idx.size() < 2)
      throw InputError(args.phases, "bin", std::to_string(args.phase), "holds " + std::to_string(idx.size()) + " views");
    p = p.subset(idx);
    what = "phase bin " + std::to_string(args.phase) + " (" + std::to_string(idx.size()) + " views)";
  }

  const double sxy = s.get_double("fdk.spacing_xy_mm"), sz = s.get_double("fdk.spacing_z_mm");
  const auto nxy = s.get_int("fdk.size_xy"), nz = s.get_int("fdk.size_z");
  Volume vol = Volume::centred(nxy, nxy, nz, {sxy, sxy, sz});

  recon::FdkOptions o;
  o.window = recon::parse_ramp_window(s.get_string("fdk.window"));
  o.cutoff = s.get_double("fdk.cutoff");
  o.pad_factor = static_cast<int>(s.get_int("fdk.pad_factor"));
  o.short_scan = toggle("fdk.short_scan", s.get_string("fdk.short_scan"));
  o.displaced_detector = toggle("fdk.displaced_detector", s.get_string("fdk.displaced_detector"));
  o.device_memory_limit_bytes = static_cast<std::uint64_t>(s.get_double("fdk.gpu_memory_limit_mb") * 1048576.0);
  o.device = ctx.device;
  o.progress = make_progress("fdk");
  recon::ReconSummary r;
  try {
    r = recon::fdk(p, vol, o);
  } catch (const DeviceError& e) {
    // Out of memory always falls back; any other GPU failure falls back only when the
    // backend was chosen automatically (an explicit --device cuda reports it).
    const bool oom = dynamic_cast<const DeviceOutOfMemory*>(&e) != nullptr;
    if (o.device != Device::Cuda || (!oom && s.get_string("device") != "auto")) throw;
    log_warn(std::string("fdk: ") + e.what() + "; running on the CPU");
    o.device = Device::Cpu;
    r = recon::fdk(p, vol, o);
  }
  write_volume(args.out, vol);
  char buf[256];
  std::snprintf(buf, sizeof buf, "fdk: %s, %lld views -> %s on %s in %.2f s (filter %.2f s, backprojection %.2f s)", what.c_str(),
                static_cast<long long>(p.count()), args.out.c_str(), to_string(r.device).c_str(), r.seconds_total,
                r.seconds_weight_filter, r.seconds_backproject);
  log_info(buf);
  if (!r.notes.empty()) log_info("fdk: " + r.notes);
  return 0;
}

}  // namespace ct4d::pipeline
