// `ct4d sort DIR [--out DIR]`: breathing phase and bin per projection of an ingested
// folder (projections.mha, geometry.xml, views.csv, trace.csv when there was a trace):
// phases.csv, sort.png and sort.json.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/geometry.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/sorting.hpp"
#include "log.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;

std::vector<std::string> split_csv(const std::string& line) {
  std::vector<std::string> out;
  std::string cur;
  std::stringstream ss(line);
  while (std::getline(ss, cur, ',')) {
    if (!cur.empty() && cur.back() == '\r') cur.pop_back();
    out.push_back(cur);
  }
  if (!line.empty() && line.back() == ',') out.emplace_back();
  return out;
}

double to_num(const std::string& s, const std::string& file, const std::string& field) {
  if (s.empty() || s == "nan" || s == "NaN" || s == "-nan") return NAN;
  try {
    return std::stod(s);
  } catch (const std::exception&) {
    throw InputError(file, field, s, "not a number");
  }
}

struct Table {
  std::vector<std::string> header;
  std::vector<std::vector<std::string>> rows;
  int col(const std::string& name, const std::string& file) const {
    for (std::size_t i = 0; i < header.size(); ++i)
      if (header[i] == name) return static_cast<int>(i);
    throw InputError(file, "header", name, "column missing");
  }
};

Table read_csv(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw InputError(path, "file", "", "cannot open");
  Table t;
  std::string line;
  if (!std::getline(f, line)) throw InputError(path, "header", "", "empty file");
  t.header = split_csv(line);
  std::size_t ln = 1;
  while (std::getline(f, line)) {
    ++ln;
    if (line.empty() || line == "\r") continue;
    t.rows.push_back(split_csv(line));
    if (t.rows.back().size() < t.header.size()) t.rows.back().resize(t.header.size());
  }
  return t;
}

void write_text_atomic(const fs::path& p, const std::string& s) {
  const fs::path tmp = p.string() + ".tmp";
  {
    std::ofstream f(tmp, std::ios::binary | std::ios::trunc);
    f << s;
    if (!f) throw InputError(p.string(), "output", p.string(), "write failed");
  }
  fs::rename(tmp, p);
}

sorting::Policy policy_of(const std::string& s) {
  if (s == "error") return sorting::Policy::kError;
  if (s == "ignore") return sorting::Policy::kIgnore;
  return sorting::Policy::kWarn;
}

}  // namespace

int run_sort(const Context& ctx, const SortArgs& args) {
  const Settings& st = ctx.settings;
  const fs::path in = args.input;
  const fs::path out = args.out.empty() ? in : fs::path(args.out);
  std::error_code ec;
  fs::create_directories(out, ec);

  // Views: scan time and angle.
  const std::string views_csv = (in / "views.csv").string();
  const Table views = read_csv(views_csv);
  const int c_time = views.col("time_s", views_csv), c_ang = views.col("gantry_angle_deg", views_csv);
  std::vector<double> t_scan, angle;
  for (std::size_t i = 0; i < views.rows.size(); ++i) {
    t_scan.push_back(to_num(views.rows[i][c_time], views_csv, "time_s (row " + std::to_string(i + 1) + ")"));
    angle.push_back(to_num(views.rows[i][c_ang], views_csv, "gantry_angle_deg (row " + std::to_string(i + 1) + ")") *
                    kDeg);
  }
  for (std::size_t i = 0; i < t_scan.size(); ++i)
    if (!std::isfinite(t_scan[i]) || !std::isfinite(angle[i]))
      throw InputError(views_csv, "row " + std::to_string(i + 1), views.rows[i][c_time],
                       "every view needs a time and an angle to be sorted");
  const std::size_t P = t_scan.size();
  if (P < 8) throw InputError(views_csv, "rows", std::to_string(P), "at least 8 views needed");

  // The RPM trace, when ingest found one.
  std::optional<BreathingSignal> rpm;
  std::optional<sorting::SyncReport> sync;
  std::vector<int> ttlin;
  const fs::path trace_csv = in / "trace.csv";
  if (fs::exists(trace_csv, ec)) {
    const Table tr = read_csv(trace_csv.string());
    const int ct = tr.col("time_s", trace_csv.string()), ca = tr.col("amplitude_mm", trace_csv.string()),
              cp = tr.col("phase_rad", trace_csv.string()), cv = tr.col("validflag", trace_csv.string()),
              cl = tr.col("ttlin", trace_csv.string());
    BreathingSignal s;
    s.source = "rpm";
    s.unit = "mm";
    s.clock = "rpm";
    for (const auto& r : tr.rows) {
      s.time_s.push_back(to_num(r[ct], trace_csv.string(), "time_s"));
      s.value.push_back(to_num(r[ca], trace_csv.string(), "amplitude_mm"));
      s.device_phase.push_back(to_num(r[cp], trace_csv.string(), "phase_rad"));
      const double vf = to_num(r[cv], trace_csv.string(), "validflag");
      s.flags.push_back(vf >= 0 ? 0u : (vf == -1 ? kSignalTrackingLost : kSignalIrregular));
      ttlin.push_back(static_cast<int>(to_num(r[cl], trace_csv.string(), "ttlin")));
    }
    bool has_phase = false;
    for (double p : s.device_phase) has_phase |= std::isfinite(p);
    if (!has_phase) s.device_phase.clear();
    const std::string sign = st.get_string("sorting.rpm_inhale");
    rpm = sorting::rpm_signal(s, sign == "up" ? 1 : sign == "down" ? -1 : 0);
    const double fixed = st.get_string("ingest.trace_sync") == "offset" ? st.get_double("ingest.trace_offset_s") : NAN;
    sync = sorting::sync_rpm(s.time_s, ttlin, t_scan, {}, fixed, st.get_double("sorting.sync_tolerance_s"));
    log_info("sort: RPM trace synced by " + sync->method + ", offset " + std::to_string(sync->offset_s) + " s; " +
             sync->note);
    if (!sync->ok)
      log_warn("sort: the RPM x-ray window and the projections disagree by " + std::to_string(sync->disagreement_s) +
               " s (tolerance " + std::to_string(st.get_double("sorting.sync_tolerance_s")) + " s)");
  }

  // Image-based signals, when the projections are there.
  std::optional<BreathingSignal> body, shroud;
  const fs::path proj = in / "projections.mha";
  const std::string want = args.signal.empty() ? st.get_string("sorting.signal") : args.signal;
  if (fs::exists(proj, ec) && (want != "rpm" || st.get_bool("sorting.cross_check"))) {
    ProjectionStack stack = read_projections(proj.string());
    stack.geometry.views = read_rtk_geometry((in / "geometry.xml").string());
    if (static_cast<std::size_t>(stack.count()) != P)
      throw InputError(proj.string(), "views", std::to_string(stack.count()), "views.csv lists " + std::to_string(P));
    stack.time_s = t_scan;
    sorting::BodyAreaOptions bo;
    const std::string region = st.get_string("sorting.body_region");
    bo.region = region == "lung"      ? sorting::BodyRegion::kLung
                : region == "auto"    ? sorting::BodyRegion::kAuto
                : region == "outline" ? sorting::BodyRegion::kOutline
                                      : sorting::BodyRegion::kRows;
    bo.angle_harmonics = static_cast<int>(st.get_int("sorting.angle_harmonics"));
    try {
      body = sorting::body_area_signal(stack, bo);
    } catch (const Error& e) {
      log_warn(std::string("sort: no body-area signal: ") + e.what());
    }
    try {
      shroud = sorting::amsterdam_shroud_signal(stack);
      shroud->quality = sorting::find_extrema(*shroud).quality;
    } catch (const Error& e) {
      log_warn(std::string("sort: no Amsterdam shroud signal: ") + e.what());
    }
  }
  // Put everything on the clock of the signal that sorts.
  const double off = sync ? sync->offset_s : 0.0;
  auto on_rpm_clock = [off](BreathingSignal s) {
    for (auto& t : s.time_s) t += off;
    s.clock = "rpm";
    return s;
  };
  const BreathingSignal* chosen = nullptr;
  BreathingSignal body_rpm, shroud_rpm;
  if (body) body_rpm = on_rpm_clock(*body);
  if (shroud) shroud_rpm = on_rpm_clock(*shroud);
  if (want == "rpm" || (want == "auto" && rpm)) {
    if (!rpm) throw InputError(trace_csv.string(), "file", "", "sorting.signal is rpm but the folder has no trace");
    chosen = &*rpm;
  } else if (want == "body-area" || (want == "auto" && body && (!shroud || body->quality >= shroud->quality))) {
    if (!body) throw InputError(proj.string(), "file", "", "no body-area signal could be made");
    chosen = &body_rpm;
  } else {
    if (!shroud) throw InputError(proj.string(), "file", "", "no image-based signal could be made");
    chosen = &shroud_rpm;
  }
  sorting::ExtremaOptions eo;
  eo.min_period_s = st.get_double("sorting.min_period_s");
  eo.max_period_s = st.get_double("sorting.max_period_s");
  eo.hysteresis_fraction = st.get_double("sorting.hysteresis");
  sorting::CycleOptions co;
  co.max_period_deviation = st.get_double("sorting.max_period_deviation");
  co.min_amplitude_ratio = st.get_double("sorting.min_amplitude_ratio");
  co.max_amplitude_ratio = st.get_double("sorting.max_amplitude_ratio");
  co.min_snr = st.get_double("sorting.min_snr");
  const auto model = sorting::find_extrema(*chosen, eo, co);
  sorting::BinOptions bo;
  bo.bins = static_cast<int>(st.get_int("sorting.bins"));
  bo.mode = st.get_string("sorting.mode") == "amplitude" ? sorting::BinMode::kAmplitude : sorting::BinMode::kPhase;
  bo.phase_method = sorting::resolve_phase_method(st.get_string("sorting.phase_method"), !model.device_phase.empty(),
                                                 "sorting.phase_method");
  bo.exclude_irregular = st.get_bool("sorting.exclude_irregular");
  bo.exclude_extrapolated = st.get_bool("sorting.exclude_extrapolated");
  bo.min_views_per_bin = static_cast<int>(st.get_int("sorting.min_views_per_bin"));
  bo.max_gap_rad = st.get_double("sorting.max_gap_deg") * kDeg;
  bo.bin_policy = policy_of(st.get_string("sorting.bin_policy"));
  std::vector<double> t_view(P);
  for (std::size_t i = 0; i < P; ++i) t_view[i] = t_scan[i] + off;
  const auto view_signal = sorting::interpolate(*chosen, t_view);
  // Device flags at each view (RPM tracking lost / irregular; image-signal failures).
  std::vector<std::uint32_t> view_flags =
      (chosen == &body_rpm || chosen == &shroud_rpm) ? chosen->flags : sorting::flags_at(*chosen, t_view);
  const auto result = sorting::sort_views(model, t_view, angle, view_signal, view_flags, bo);

  std::vector<std::pair<std::string, double>> corr;
  if (rpm && body) corr.push_back({"rpm/body-area", sorting::signal_correlation(body_rpm, *rpm, 8.0)});
  if (rpm && shroud) corr.push_back({"rpm/shroud", sorting::signal_correlation(shroud_rpm, *rpm, 8.0)});
  if (body && shroud) corr.push_back({"body-area/shroud", sorting::signal_correlation(*body, *shroud, 8.0)});
  // Image signals carry no device phase: a negative correlation with the other signal
  // means one of them has inhale upside down (phase 0 would sit at end exhale).
  auto result_w = result;
  for (const auto& [k, v] : corr)
    if (v < 0 && k.find(model.source) != std::string::npos)
      result_w.warnings.push_back("signals " + k + " correlate negatively (" + std::to_string(v) +
                                  "): one has inhale upside down; check the sorting signal");
  std::string json = sorting::summary_json(model, result_w, sync ? &*sync : nullptr, corr);
  {
    // Per-signal quality figures beside the summary.
    std::ostringstream q;
    q << "  \"signal_quality\": {";
    bool first = true;
    auto add = [&](const char* n, const std::optional<BreathingSignal>& s, double qv) {
      if (!s) return;
      q << (first ? "" : ", ") << '"' << n << "\": " << qv;
      first = false;
    };
    add("rpm", rpm, rpm ? sorting::find_extrema(*rpm, eo, co).quality : 0);
    add("body-area", body, body ? body->quality : 0);
    add("shroud", shroud, shroud ? shroud->quality : 0);
    q << "},\n";
    json.insert(json.find('\n') + 1, q.str());
  }
  sorting::write_phase_csv((out / "phases.csv").string(), result.table);
  sorting::write_sort_png((out / "sort.png").string(), *chosen, model, result);
  write_text_atomic(out / "sort.json", json);
  for (const auto& w : result_w.warnings) log_warn("sort: " + w);
  for (const auto& [k, v] : corr) log_info("sort: correlation " + k + " = " + std::to_string(v));
  if (!args.cine.empty()) {
    // Cine 4D-CT: its own body-area curve, one HU volume per phase bin (per-phase priors).
    auto images = sorting::read_cine_folder(args.cine);
    const auto cine_sig = sorting::cine_body_area_signal(images);
    const auto cine_model = sorting::find_extrema(cine_sig, eo, co);
    std::vector<std::vector<std::int64_t>> chosen_images;
    const sorting::PhaseMethod cine_method =
        bo.phase_method == sorting::PhaseMethod::kDevice ? sorting::PhaseMethod::kLinear : bo.phase_method;
    const auto vols = sorting::cine_phase_volumes(images, cine_model, bo.bins, cine_method, &chosen_images);
    std::ostringstream cs;
    cs << "bin,slice,z_mm,file,acquisition_time_s,phase\n";
    for (std::size_t b = 0; b < vols.size(); ++b) {
      char name[64];
      std::snprintf(name, sizeof name, "cine_phase_%02zu.mha", b);
      write_volume((out / name).string(), vols[b]);
      for (std::size_t k = 0; k < chosen_images[b].size(); ++k) {
        const auto& im = images[static_cast<std::size_t>(chosen_images[b][k])];
        cs << b << ',' << k << ',' << im.slice_location_mm << ',' << fs::path(im.file).filename().string() << ','
           << im.acquisition_time_s << ',' << sorting::phase_at(cine_model, im.acquisition_time_s, cine_method)
           << '\n';
      }
    }
    write_text_atomic(out / "cine_phases.csv", cs.str());
    // The curve's samples as rows, so the plot shows their bins.
    sorting::BinOptions cbo = bo;
    cbo.phase_method = cine_method;
    cbo.bin_policy = sorting::Policy::kIgnore;
    cbo.exclude_irregular = false;
    const auto cine_r = sorting::sort_views(cine_model, cine_sig.time_s, std::vector<double>(cine_sig.size(), 0.0),
                                            cine_sig.value, {}, cbo);
    sorting::write_sort_png((out / "cine_sort.png").string(), cine_sig, cine_model, cine_r);
    log_info("sort: cine 4D-CT: " + std::to_string(images.size()) + " images, body-area quality " +
             std::to_string(cine_model.quality) + ", " + std::to_string(vols.size()) +
             " phase volumes written (cine_phase_NN.mha, cine_phases.csv, cine_sort.png)");
  }
  log_info("sort: " + std::to_string(P) + " views, signal " + model.source + " (quality " +
           std::to_string(model.quality) + ", median period " + std::to_string(model.median_period_s) + " s), " +
           std::to_string(result.excluded_views) + " excluded; wrote phases.csv, sort.png, sort.json to " +
           out.string());
  return 0;
}

}  // namespace ct4d::pipeline
