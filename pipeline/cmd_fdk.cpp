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

/// Views whose `bin` column equals `phase` in a per-projection CSV with a header that
/// names `index` and `bin` columns (the sorting stage's phase table).
std::vector<std::int64_t> views_of_bin(const std::string& path, int phase, std::int64_t nviews) {
  std::ifstream f(path);
  if (!f) throw InputError(path, "file", path, "cannot open");
  std::string line;
  if (!std::getline(f, line)) throw InputError(path, "header", "", "empty file");
  auto split = [](const std::string& s) {
    std::vector<std::string> out;
    std::stringstream ss(s);
    std::string c;
    while (std::getline(ss, c, ',')) out.push_back(c);
    return out;
  };
  const auto head = split(line);
  int ci = -1, cb = -1;
  for (int i = 0; i < static_cast<int>(head.size()); ++i) {
    if (head[i] == "index") ci = i;
    if (head[i] == "bin") cb = i;
  }
  if (ci < 0 || cb < 0) throw InputError(path, "header", line, "needs columns index and bin");
  std::vector<std::int64_t> out;
  std::vector<int> row_of(static_cast<std::size_t>(nviews), 0);  // the row that listed each view
  int row = 0;
  while (std::getline(f, line)) {
    ++row;
    if (line.empty()) continue;
    const auto c = split(line);
    if (static_cast<int>(c.size()) <= std::max(ci, cb)) throw InputError(path, "row " + std::to_string(row), line, "too few columns");
    char* end = nullptr;
    const long long idx = std::strtoll(c[ci].c_str(), &end, 10);
    if (*end || idx < 0 || idx >= nviews)
      throw InputError(path, "row " + std::to_string(row) + ".index", c[ci], "not a view index below " + std::to_string(nviews));
    int& first = row_of[static_cast<std::size_t>(idx)];
    if (first != 0)
      throw InputError(path, "row " + std::to_string(row) + ".index", c[ci],
                       "view listed twice (first in row " + std::to_string(first) + ")");
    first = row;
    const long bin = std::strtol(c[cb].c_str(), &end, 10);
    if (*end) throw InputError(path, "row " + std::to_string(row) + ".bin", c[cb], "not an integer");
    if (bin == phase) out.push_back(idx);
  }
  return out;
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
  ProjectionStack p = read_projections((dir / "projections.mha").string());
  p.geometry.views = read_rtk_geometry((dir / "geometry.xml").string());
  if (p.count() * static_cast<std::int64_t>(p.pixels_per_view()) != static_cast<std::int64_t>(p.data.size()))
    throw InputError((dir / "geometry.xml").string(), "Projection", std::to_string(p.geometry.views.size()),
                     "count differs from the views in projections.mha");
  p.geometry.orientation = parse_orientation(s.get_string("ingest.orientation"));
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
