// `ct4d fdk DIR --out FILE [--phases CSV --phase K]`: FDK of an ingested folder
// (projections.mha + geometry.xml written by `ct4d ingest`), the full scan or one bin.
#include <algorithm>
#include <chrono>
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/recon.hpp"
#include "ct4d/restore.hpp"
#include "inputs.hpp"
#include "log.hpp"
#include "outputs.hpp"
#include "volume_label.hpp"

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
void check_memory(const std::array<std::int64_t, 3>& n, const fs::path& projections) {
  const auto nx = static_cast<std::uint64_t>(n[0]), ny = static_cast<std::uint64_t>(n[1]), nz = static_cast<std::uint64_t>(n[2]);
  const std::uint64_t volume = nx * ny * nz * sizeof(float);
  std::error_code ec;
  const std::uint64_t proj = static_cast<std::uint64_t>(fs::file_size(projections, ec));
  const std::uint64_t need = volume + (ec ? 0 : 2 * proj);
  const std::uint64_t have = available_memory_bytes();
  if (have > 0 && need > have) {
    char b[200];
    std::snprintf(b, sizeof b, "%llu x %llu x %llu voxels need %.1f GiB with the projections; %.1f GiB of memory is available",
                  static_cast<unsigned long long>(nx), static_cast<unsigned long long>(ny),
                  static_cast<unsigned long long>(nz), need / 1073741824.0, have / 1073741824.0);
    throw ConfigError("fdk.size_xy, fdk.size_z", std::to_string(nx) + "x" + std::to_string(ny) + ", " + std::to_string(nz), b);
  }
}

/// Everything about the arguments that can be checked before the projections are read
/// and the volume computed.
void check_fdk_args(const FdkArgs& args) {
  const fs::path dir = args.input;
  require_input("input", args.input, true);
  if (!args.phases.empty()) require_input("--phases", args.phases, false);
  if (args.phase_set && args.phases.empty()) throw ConfigError("--phase", std::to_string(args.phase), "needs the phase table (--phases FILE)");
  if (!args.fields.empty() && args.phase_set)
    throw ConfigError("--field", args.fields.front(), "a motion-compensated FDK takes every bin given, not --phase");
  if (!args.fields.empty() && args.phases.empty())
    throw ConfigError("--field", args.fields.front(), "needs the phase table (--phases FILE)");
  if (!args.phases.empty() && !args.phase_set && args.fields.empty())
    throw ConfigError("--phases", args.phases, "needs --phase K, the bin to reconstruct (without both: the full scan)");
  if (args.phase_set && args.phase < 0) throw ConfigError("--phase", std::to_string(args.phase), "a phase bin is >= 0");
  check_output_file("--out", args.out, args.force, {".mha", ".nrrd"},
                    {(dir / "projections.mha").string(), (dir / "geometry.xml").string(), args.phases});
}

/// Whether views at these angles close a full turn: no gap between neighbouring angles
/// wider than 45 degrees, or than 4 median gaps (and 5 degrees): recon's own test,
/// applied here to the whole scan.
bool full_turn(const std::vector<ViewGeometry>& views, double* largest_gap_rad) {
  std::vector<double> a;
  for (const auto& v : views) a.push_back(v.gantry_angle_rad - 2 * kPi * std::floor(v.gantry_angle_rad / (2 * kPi)));
  std::sort(a.begin(), a.end());
  std::vector<double> gaps;
  for (std::size_t i = 0; i < a.size(); ++i) gaps.push_back(i + 1 < a.size() ? a[i + 1] - a[i] : a.front() + 2 * kPi - a[i]);
  const double big = *std::max_element(gaps.begin(), gaps.end());
  std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
  const double median = gaps[gaps.size() / 2];
  *largest_gap_rad = big;
  return big <= std::max(4.0 * median, 5.0 * kPi / 180.0) || big <= kPi / 4;
}

/// The FDK grid: sizes from the fdk.* settings, or, where a size is 0, from the
/// geometry: x and y cover the fully sampled field of view (the circle every view's
/// fan covers: a full fan's nearer detector edge, a half fan's far edge), z the
/// detector's axial coverage at the isocentre. Non-square (size_x, size_y) allowed.
std::array<std::int64_t, 3> fdk_grid(const Settings& s, const ProjectionStack& p, std::string* note) {
  const double sxy = s.get_double("fdk.spacing_xy_mm"), sz = s.get_double("fdk.spacing_z_mm");
  const auto& d = p.geometry.detector;
  const auto& g = p.geometry.views.front();
  const double u0 = d.origin_u_mm + g.projection_offset_x_mm - g.source_offset_x_mm - 0.5 * d.spacing_u_mm;
  const double u1 = u0 + static_cast<double>(d.nu) * d.spacing_u_mm;
  const double centre = 0.5 * (u0 + u1);
  const bool displaced = std::abs(centre) > d.spacing_u_mm;
  const double edge = displaced ? std::max(std::abs(u0), std::abs(u1)) : std::min(std::abs(u0), std::abs(u1));
  const double radius = g.sid_mm * std::sin(std::atan(edge / g.sdd_mm));
  const double axial = static_cast<double>(d.nv) * d.spacing_v_mm * g.sid_mm / g.sdd_mm;
  auto size = [&](const char* key, double extent_mm, double spacing) {
    const long long n = s.get_int(key);
    if (n > 0) return static_cast<std::int64_t>(n);
    return static_cast<std::int64_t>(std::max(8.0, std::ceil(extent_mm / spacing - 1e-9)));
  };
  const auto nxy = s.get_int("fdk.size_xy");
  const std::int64_t nx = s.get_int("fdk.size_x") > 0 ? s.get_int("fdk.size_x") : nxy > 0 ? nxy : size("fdk.size_x", 2 * radius, sxy);
  const std::int64_t ny = s.get_int("fdk.size_y") > 0 ? s.get_int("fdk.size_y") : nxy > 0 ? nxy : size("fdk.size_y", 2 * radius, sxy);
  const std::int64_t nz = size("fdk.size_z", axial, sz);
  char buf[256];
  std::snprintf(buf, sizeof buf,
                "grid %lld x %lld x %lld at %.3g x %.3g mm; the geometry's fully sampled field of view: radius %.1f mm "
                "(%s), axial coverage %.1f mm",
                static_cast<long long>(nx), static_cast<long long>(ny), static_cast<long long>(nz), sxy, sz, radius,
                displaced ? "half fan" : "full fan", axial);
  *note = buf;
  return {nx, ny, nz};
}

}  // namespace

/// The options of every FDK (fdk.* settings and the device).
recon::FdkOptions fdk_options(const Context& ctx) {
  const Settings& s = ctx.settings;
  recon::FdkOptions o;
  o.window = recon::parse_ramp_window(s.get_string("fdk.window"));
  o.cutoff = s.get_double("fdk.cutoff");
  o.pad_factor = static_cast<int>(s.get_int("fdk.pad_factor"));
  o.short_scan = toggle("fdk.short_scan", s.get_string("fdk.short_scan"));
  o.displaced_detector = toggle("fdk.displaced_detector", s.get_string("fdk.displaced_detector"));
  o.device_memory_limit_bytes = static_cast<std::uint64_t>(s.get_double("fdk.gpu_memory_limit_mb") * 1048576.0);
  o.device = ctx.device;
  o.device_index = ctx.device_index;
  o.progress = make_progress("fdk");
  return o;
}

/// ct4d fdk --field: the motion-compensated FDK of the views of the bins given, in the
/// frame of the prior the fields were found against (on their grid).
int run_fdk_motion(const Context& ctx, const FdkArgs& args, ProjectionStack& p, VolumeLabel& label) {
  const double t0 = std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
  std::vector<std::int64_t> views;
  std::vector<int> which;
  std::vector<std::vector<float>> U;
  Volume grid;
  for (const std::string& f : args.fields) {
    const auto eq = f.find('=');
    int k = -1;
    if (eq == std::string::npos || std::sscanf(f.substr(0, eq).c_str(), "%d", &k) != 1 || k < 0)
      throw ConfigError("--field", f, "expected K=DVF, K a phase bin (>= 0)");
    const std::string path = f.substr(eq + 1);
    require_input("--field", path, false);
    Volume g;
    const std::vector<float> D = read_vector_field(path, g);
    if (U.empty()) grid = g;
    else if (!g.same_grid(grid))
      throw InputError(path, "grid", std::to_string(g.size[0]) + "x" + std::to_string(g.size[1]) + "x" + std::to_string(g.size[2]),
                       "differs from the first field's grid (" + args.fields.front() + ")");
    const auto idx = views_of_bin(args.phases, k, p.count());
    if (idx.empty()) throw InputError(args.phases, "bin", std::to_string(k), "holds no views");
    for (auto v : idx) {
      if (std::find(views.begin(), views.end(), v) != views.end())
        throw ConfigError("--field", f, "bin " + std::to_string(k) + " is given twice");
      views.push_back(v);
      which.push_back(static_cast<int>(U.size()));
    }
    U.push_back(restore::invert_field(g, D));
  }
  // The views in scan order (their bins' fields alongside).
  std::vector<std::size_t> order(views.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return views[a] < views[b]; });
  std::vector<std::int64_t> sorted_views;
  std::vector<int> field_of_view;
  for (auto i : order) sorted_views.push_back(views[i]), field_of_view.push_back(which[i]);
  const std::int64_t all = p.count();
  double gap = 0;
  const bool whole_full = full_turn(p.geometry.views, &gap);
  p = p.subset(sorted_views);
  recon::FdkOptions o = fdk_options(ctx);
  if (o.short_scan == recon::Toggle::Auto) o.short_scan = whole_full ? recon::Toggle::Off : recon::Toggle::On;
  std::vector<const std::vector<float>*> fp;
  for (const auto& u : U) fp.push_back(&u);
  grid.data.clear();
  const recon::ReconSummary r = recon::fdk_motion_compensated(p, grid, o, field_of_view, fp);
  label.kind = "prior-mc";
  label.views = p.count();
  write_volume(args.out, grid, to_tags(label));
  const double t1 = std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
  char buf[320];
  std::snprintf(buf, sizeof buf,
                "fdk: motion compensated through %zu fields, %lld of %lld views -> %s on cpu in %.2f s (fields inverted, "
                "filter %.2f s, backprojection %.2f s)",
                U.size(), static_cast<long long>(p.count()), static_cast<long long>(all), args.out.c_str(), t1 - t0,
                r.seconds_weight_filter, r.seconds_backproject);
  log_info(buf);
  if (!r.notes.empty()) log_info("fdk: " + r.notes);
  return 0;
}

int run_fdk(const Context& ctx, const FdkArgs& args) {
  const Settings& s = ctx.settings;
  const fs::path dir = args.input;
  check_fdk_args(args);
  const auto whole = ingested_stack(args.input, s);
  VolumeLabel label = label_of_ingest(args.input, s);
  std::optional<bool> whole_scan_full;
  std::string whole_scan_note;
  ProjectionStack p;  // the views this FDK takes: a bin's, or every view (a copy of the stack)
  label.kind = "prior";
  std::string what = "full scan";
  if (args.phase_set) {
    const auto idx = views_of_bin(args.phases, args.phase, whole->count());  // the table's own errors first
    label.kind = "fdk";
    label_bin(label, args.phases, args.phase);
    if (!label.bin_usable) {
      const std::string msg = "bin " + std::to_string(args.phase) + " is NOT USABLE according to sorting: " + label.bin_problem;
      if (s.get_string("sorting.unusable_bin") == "error")
        throw InputError(fs::path(args.phases).replace_filename("sort.json").string(),
                         "bin_reports[" + std::to_string(args.phase) + "].usable", "false",
                         msg + " (sorting.unusable_bin is error)");
      log_warn("fdk: " + msg + "; the volume records it");
    }
    if (idx.size() < 2)
      throw InputError(args.phases, "bin", std::to_string(args.phase), "holds " + std::to_string(idx.size()) + " views");
    // A bin of a full scan is a sparse full scan whatever gaps its own views leave:
    // the full-turn decision (Parker weights or not) is the whole scan's.
    double gap = 0;
    whole_scan_full = full_turn(whole->geometry.views, &gap);
    whole_scan_note = std::string("whole scan ") + (*whole_scan_full ? "a full turn" : "a short arc") +
                      " (largest gap " + std::to_string(gap * 180 / kPi) + " deg): " +
                      (*whole_scan_full ? "no short-scan weights for the bin" : "short-scan weights");
    p = whole->subset(idx);
    what = "phase bin " + std::to_string(args.phase) + " (" + std::to_string(idx.size()) + " views)";
  } else {
    p = *whole;
  }
  p.geometry.orientation = parse_orientation(label.orientation);

  if (!args.fields.empty()) return run_fdk_motion(ctx, args, p, label);
  std::string grid_note;
  const auto n = fdk_grid(s, p, &grid_note);
  log_info("fdk: " + grid_note);
  check_memory(n, dir / "projections.mha");
  Volume vol = Volume::centred(n[0], n[1], n[2], {s.get_double("fdk.spacing_xy_mm"), s.get_double("fdk.spacing_xy_mm"),
                                                  s.get_double("fdk.spacing_z_mm")});

  recon::FdkOptions o = fdk_options(ctx);
  if (o.short_scan == recon::Toggle::Auto && whole_scan_full) {
    o.short_scan = *whole_scan_full ? recon::Toggle::Off : recon::Toggle::On;
    log_info("fdk: " + whole_scan_note);
  }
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
  label.views = p.count();
  char buf[256];
  std::snprintf(buf, sizeof buf, "fdk: %s, %lld views -> %s on %s (%s kernel) in %.2f s (filter %.2f s, backprojection %.2f s)",
                what.c_str(), static_cast<long long>(p.count()), args.out.c_str(), to_string(r.device).c_str(),
                recon::to_string(r.kernel).c_str(), r.seconds_total, r.seconds_weight_filter, r.seconds_backproject);
  if (args.defer_write) {
    auto v = std::make_shared<Volume>(std::move(vol));
    *args.defer_write = [v, out = args.out, tags = to_tags(label), line = std::string(buf)] {
      write_volume(out, *v, tags);
      log_info(line);
    };
  } else {
    write_volume(args.out, vol, to_tags(label));
    log_info(buf);
  }
  if (!r.notes.empty()) log_info("fdk: " + r.notes);
  // A scan shorter than a half turn and the fan gives no exact FDK: said loudly for the
  // full scan, whose image is every phase's prior.
  if (!args.phase_set && r.arc_rad > 0 && r.arc_rad < kPi + 2 * r.fan_half_angle_rad) {
    std::snprintf(buf, sizeof buf, "%.1f deg", r.arc_rad * 180 / kPi);
    log_warn(std::string("fdk: the scan covers ") + buf + ", less than 180 deg plus the fan: " +
             (r.arc_rad < kPi ? "its FDK is a tomosynthesis (directions are missing), " : "edge rays are incomplete, ") +
             "and every phase restored from this prior inherits it (restore.prior planning-ct gives the restore a complete image)");
  }
  return 0;
}

}  // namespace ct4d::pipeline
