// `ct4d fdk DIR --out FILE [--phases CSV --phase K]`: FDK of an ingested folder
// (projections.mha + geometry.xml written by `ct4d ingest`), the full scan or one bin.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/recon.hpp"
#include "log.hpp"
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
    const long bin = std::strtol(c[cb].c_str(), &end, 10);
    if (*end) throw InputError(path, "row " + std::to_string(row) + ".bin", c[cb], "not an integer");
    if (bin == phase) out.push_back(idx);
  }
  return out;
}

nlohmann::json read_json(const fs::path& p) {
  std::ifstream f(p);
  if (!f) throw InputError(p.string(), "file", p.string(), "cannot open");
  try {
    return nlohmann::json::parse(f);
  } catch (const nlohmann::json::exception& e) {
    throw InputError(p.string(), "JSON", "", e.what());
  }
}

/// Orientation and identity of an ingested folder, from its manifest; the setting
/// ingest.orientation (unless auto) must agree.
VolumeLabel label_of_ingest(const fs::path& dir, const Settings& s) {
  VolumeLabel l;
  const std::string want = s.get_string("ingest.orientation");
  const fs::path mf = dir / "manifest.json";
  std::error_code ec;
  if (!fs::exists(mf, ec)) {
    l.orientation = want == "auto" ? "HFS" : want;
    l.orientation_source = want == "auto" ? "assumed" : "setting ingest.orientation";
    log_warn("fdk: " + mf.string() + " is missing: orientation " + l.orientation + " (" + l.orientation_source +
             "), no patient identity");
    return l;
  }
  const auto m = read_json(mf);
  if (!m.contains("ingest") || !m["ingest"].is_object() || !m["ingest"].contains("orientation"))
    throw InputError(mf.string(), "ingest.orientation", "", "missing: ingest the acquisition again");
  const auto& in = m["ingest"];
  l.orientation = in["orientation"].get<std::string>();
  parse_orientation(l.orientation);
  l.orientation_source = in.value("orientation_source", std::string("ingest"));
  if (want != "auto" && want != l.orientation)
    throw ConfigError("ingest.orientation", want,
                      "disagrees with the ingested acquisition's orientation " + l.orientation + " (" +
                          l.orientation_source + ", " + mf.string() + ")");
  l.identity = identity_from_manifest_json(in.dump());
  return l;
}

/// Sorting's verdict on one bin, from the sort.json beside the phase table.
void label_bin(VolumeLabel& l, const std::string& phases_csv, int bin) {
  const fs::path sj = fs::path(phases_csv).parent_path() / "sort.json";
  const auto j = read_json(sj);
  if (!j.contains("bins") || !j.contains("bin_reports"))
    throw InputError(sj.string(), "bins", "", "not a ct4d sort summary (bins, bin_reports)");
  l.bins = j["bins"].get<int>();
  if (bin < 0 || bin >= l.bins)
    throw ConfigError("--phase", std::to_string(bin), "the sorting has bins 0.." + std::to_string(l.bins - 1));
  l.bin = bin;
  l.mode = j.value("mode", std::string("phase"));
  l.signal = j.value("signal", std::string());
  for (const auto& b : j["bin_reports"])
    if (b.value("bin", -1) == bin) {
      l.bin_usable = b.value("usable", true);
      l.bin_problem = b.value("problem", std::string());
    }
}

/// Whether views at these angles close a full turn: no gap between neighbouring angles
/// wider than 45 degrees, or than 4 median gaps (and 5 degrees): recon's own test,
/// applied here to the whole scan.
bool full_turn(const std::vector<ViewGeometry>& views, double* largest_gap_rad) {
  std::vector<double> a;
  for (const auto& v : views) a.push_back(v.gantry_angle_rad - 2 * M_PI * std::floor(v.gantry_angle_rad / (2 * M_PI)));
  std::sort(a.begin(), a.end());
  std::vector<double> gaps;
  for (std::size_t i = 0; i < a.size(); ++i) gaps.push_back(i + 1 < a.size() ? a[i + 1] - a[i] : a.front() + 2 * M_PI - a[i]);
  const double big = *std::max_element(gaps.begin(), gaps.end());
  std::nth_element(gaps.begin(), gaps.begin() + gaps.size() / 2, gaps.end());
  const double median = gaps[gaps.size() / 2];
  *largest_gap_rad = big;
  return big <= std::max(4.0 * median, 5.0 * M_PI / 180.0) || big <= M_PI / 4;
}

/// The FDK grid: sizes from the fdk.* settings, or, where a size is 0, from the
/// geometry: x and y cover the fully sampled field of view (the circle every view's
/// fan covers: a full fan's nearer detector edge, a half fan's far edge), z the
/// detector's axial coverage at the isocentre. Non-square (size_x, size_y) allowed.
Volume fdk_grid(const Settings& s, const ProjectionStack& p, std::string* note) {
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
  return Volume::centred(nx, ny, nz, {sxy, sxy, sz});
}

}  // namespace

int run_fdk(const Context& ctx, const FdkArgs& args) {
  const Settings& s = ctx.settings;
  const fs::path dir = args.input;
  ProjectionStack p = read_projections((dir / "projections.mha").string());
  p.geometry.views = read_rtk_geometry((dir / "geometry.xml").string());
  if (p.count() * static_cast<std::int64_t>(p.pixels_per_view()) != static_cast<std::int64_t>(p.data.size()))
    throw InputError((dir / "geometry.xml").string(), "Projection", std::to_string(p.geometry.views.size()),
                     "count differs from the views in projections.mha");
  VolumeLabel label = label_of_ingest(dir, s);
  std::optional<bool> whole_scan_full;
  std::string whole_scan_note;
  p.geometry.orientation = parse_orientation(label.orientation);
  label.kind = "prior";
  std::string what = "full scan";
  if (args.phase >= 0) {
    if (args.phases.empty()) throw ConfigError("--phases", "", "--phase needs the phase table (--phases FILE)");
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
    const auto idx = views_of_bin(args.phases, args.phase, p.count());
    if (idx.size() < 2)
      throw InputError(args.phases, "bin", std::to_string(args.phase), "holds " + std::to_string(idx.size()) + " views");
    // A bin of a full scan is a sparse full scan whatever gaps its own views leave:
    // the full-turn decision (Parker weights or not) is the whole scan's.
    double gap = 0;
    whole_scan_full = full_turn(p.geometry.views, &gap);
    whole_scan_note = std::string("whole scan ") + (whole_scan_full ? "a full turn" : "a short arc") +
                      " (largest gap " + std::to_string(gap * 180 / M_PI) + " deg): " +
                      (whole_scan_full ? "no short-scan weights for the bin" : "short-scan weights");
    p = p.subset(idx);
    what = "phase bin " + std::to_string(args.phase) + " (" + std::to_string(idx.size()) + " views)";
  }

  std::string grid_note;
  Volume vol = fdk_grid(s, p, &grid_note);
  log_info("fdk: " + grid_note);

  recon::FdkOptions o;
  o.window = recon::parse_ramp_window(s.get_string("fdk.window"));
  o.cutoff = s.get_double("fdk.cutoff");
  o.pad_factor = static_cast<int>(s.get_int("fdk.pad_factor"));
  o.short_scan = toggle("fdk.short_scan", s.get_string("fdk.short_scan"));
  if (o.short_scan == recon::Toggle::Auto && whole_scan_full) {
    o.short_scan = *whole_scan_full ? recon::Toggle::Off : recon::Toggle::On;
    log_info("fdk: " + whole_scan_note);
  }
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
  label.views = p.count();
  write_volume(args.out, vol, to_tags(label));
  char buf[256];
  std::snprintf(buf, sizeof buf, "fdk: %s, %lld views -> %s on %s in %.2f s (filter %.2f s, backprojection %.2f s)", what.c_str(),
                static_cast<long long>(p.count()), args.out.c_str(), to_string(r.device).c_str(), r.seconds_total,
                r.seconds_weight_filter, r.seconds_backproject);
  log_info(buf);
  if (!r.notes.empty()) log_info("fdk: " + r.notes);
  return 0;
}

}  // namespace ct4d::pipeline
