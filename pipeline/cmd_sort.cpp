// `ct4d sort DIR [--out DIR]`: breathing phase and bin per projection of an ingested
// folder (projections.mha, geometry.xml, views.csv, trace.csv when there was a trace):
// phases.csv, sort.png and sort.json.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/geometry.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/ingest.hpp"
#include "ct4d/sorting.hpp"
#include "ct4d/core/file_io.hpp"
#include "log.hpp"
#include "csv.hpp"
#include "outputs.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

constexpr double kDeg = kPi / 180.0;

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
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(path, "file", "", "cannot open");
  std::ostringstream all;
  all << f.rdbuf();
  auto records = parse_csv(all.str(), path);
  if (records.empty()) throw InputError(path, "header", "", "empty file");
  Table t;
  t.header = std::move(records.front());
  for (std::size_t i = 1; i < records.size(); ++i) {
    t.rows.push_back(std::move(records[i]));
    if (t.rows.back().size() != t.header.size())
      throw InputError(path, "record " + std::to_string(i + 1), std::to_string(t.rows.back().size()) + " fields",
                       "the header has " + std::to_string(t.header.size()));
  }
  return t;
}

void write_text_atomic(const fs::path& p, const std::string& s) { write_file_atomic(p.string(), s); }

sorting::Policy policy_of(const std::string& s) {
  if (s == "error") return sorting::Policy::kError;
  if (s == "ignore") return sorting::Policy::kIgnore;
  return sorting::Policy::kWarn;
}

/// Below this |correlation| between the RPM trace and an image signal, the trace is
/// reported as unrelated to the images (noise, or another scan's trace).
constexpr double kUnrelatedCorrelation = 0.3;
/// Below this quality figure (find_extrema's r^2 times the regular-cycle fraction) the
/// sorting signal is reported as noise rather than breathing.
constexpr double kNoiseQuality = 0.3;

/// Warnings a physicist must see before trusting the bins: a sorting signal that looks
/// like noise, an RPM trace that the images do not follow; and an error when no bin holds
/// the two views fdk needs.
void add_trust_warnings(const sorting::BreathingModel& model, const std::vector<std::pair<std::string, double>>& corr,
                        sorting::SortResult& r) {
  if (std::isfinite(model.quality) && model.quality < kNoiseQuality) {
    char b[300];
    std::snprintf(b, sizeof b,
                  "the sorting signal (%s) has quality %.2f (below %.1f): it looks like noise, not breathing; check it "
                  "before trusting the bins",
                  model.source.c_str(), model.quality, kNoiseQuality);
    r.warnings.push_back(b);
  }
  // The best agreement counts: one poor image signal does not make the trace suspect.
  double best = -1;
  std::string with;
  for (const auto& [k, v] : corr)
    if (k.rfind("rpm/", 0) == 0 && std::isfinite(v) && std::fabs(v) > best) {
      best = std::fabs(v);
      with = k.substr(4);
    }
  if (model.source == "rpm" && best >= 0 && best < kUnrelatedCorrelation) {
    char b[300];
    std::snprintf(b, sizeof b,
                  "the RPM trace correlates with no image signal (best |r| %.2f, with %s, below %.1f): it may "
                  "belong to another scan; check it before trusting the bins",
                  best, with.c_str(), kUnrelatedCorrelation);
    r.warnings.push_back(b);
  }
  bool any = false;
  for (const auto& b : r.bin_reports) any = any || b.views >= 2;  // what fdk needs at least
  if (!r.bin_reports.empty() && !any)
    throw InputError("(sort)", "bins", "every one of " + std::to_string(r.bin_reports.size()) + " under 2 views",
                     "no phase bin can be reconstructed from this breathing signal (signal " + model.source + ")");
}

sorting::SortOptions sort_options(const Settings& st, const std::string& signal_arg) {
  sorting::SortOptions o;
  o.signal = signal_arg.empty() ? st.get_string("sorting.signal") : signal_arg;
  o.cross_check = st.get_bool("sorting.cross_check");
  const std::string sign = st.get_string("sorting.rpm_inhale");
  o.rpm_inhale = sign == "up" ? 1 : sign == "down" ? -1 : 0;
  o.rpm_offset_s = st.get_string("ingest.trace_sync") == "offset" ? st.get_double("ingest.trace_offset_s") : NAN;
  o.sync_tolerance_s = st.get_double("sorting.sync_tolerance_s");
  o.phase_method = st.get_string("sorting.phase_method");
  o.body_region = st.get_string("sorting.body_region") == "lung" ? sorting::BodyRegion::kLung : sorting::BodyRegion::kOutline;
  o.angle_harmonics = static_cast<int>(st.get_int("sorting.angle_harmonics"));
  o.extrema.min_period_s = st.get_double("sorting.min_period_s");
  o.extrema.max_period_s = st.get_double("sorting.max_period_s");
  o.extrema.hysteresis_fraction = st.get_double("sorting.hysteresis");
  o.cycles.max_period_deviation = st.get_double("sorting.max_period_deviation");
  o.cycles.min_amplitude_ratio = st.get_double("sorting.min_amplitude_ratio");
  o.cycles.max_amplitude_ratio = st.get_double("sorting.max_amplitude_ratio");
  o.cycles.min_snr = st.get_double("sorting.min_snr");
  o.bins.bins = static_cast<int>(st.get_int("sorting.bins"));
  o.bins.mode = st.get_string("sorting.mode") == "amplitude" ? sorting::BinMode::kAmplitude : sorting::BinMode::kPhase;
  o.bins.exclude_irregular = st.get_bool("sorting.exclude_irregular");
  o.bins.exclude_extrapolated = st.get_bool("sorting.exclude_extrapolated");
  o.bins.min_views_per_bin = static_cast<int>(st.get_int("sorting.min_views_per_bin"));
  o.bins.max_gap_rad = st.get_double("sorting.max_gap_deg") * kDeg;
  o.bins.bin_policy = policy_of(st.get_string("sorting.bin_policy"));
  return o;
}

/// The cine 4D-CT of `cine_dir` sorted into so.bins.bins phase volumes in `out`: its own
/// body-area curve, phased by `method` (the CBCT sorting's; the device's own phase is not
/// the cine's: linear instead) so that its bins are numbered as the CBCT's; one HU volume
/// per bin (cine_phase_NN.mha, labelled kind cine-phase with its bin), cine_phases.csv
/// (the image chosen per bin and slice) and cine_sort.png.
void sort_cine(const std::string& cine_dir, const fs::path& out, const sorting::SortOptions& so,
               sorting::PhaseMethod method) {
  const auto& eo = so.extrema;
  const auto& co = so.cycles;
  const auto& bo = so.bins;
  ingest::CineCt cine = ingest::read_cine_ct_dir(cine_dir);
  for (const auto& k : cine.skipped) log_warn("sort: cine 4D-CT: skipped " + k);
  auto& images = cine.images;
  const auto cine_sig = sorting::cine_body_area_signal(images);
  const auto cine_model = sorting::find_extrema(cine_sig, eo, co);
  std::vector<std::vector<std::int64_t>> chosen_images;
  const sorting::PhaseMethod cine_method =
      method == sorting::PhaseMethod::kDevice ? sorting::PhaseMethod::kLinear : method;
  const auto vols = sorting::cine_phase_volumes(images, cine_model, bo.bins, cine_method, &chosen_images);
  std::ostringstream cs;
  cs << "bin,slice,z_mm,file,acquisition_time_s,phase\n";
  for (std::size_t b = 0; b < vols.size(); ++b) {
    char name[64];
    std::snprintf(name, sizeof name, "cine_phase_%02zu.mha", b);
    write_volume((out / name).string(), vols[b],
                 {{"ct4d_kind", "cine-phase"},
                  {"ct4d_unit", "HU"},
                  {"ct4d_bin", std::to_string(b)},
                  {"ct4d_bins", std::to_string(vols.size())}});
    for (std::size_t k = 0; k < chosen_images[b].size(); ++k) {
      const auto& im = images[static_cast<std::size_t>(chosen_images[b][k])];
      cs << b << ',' << k << ',' << im.slice_location_mm << ',' << fs::path(im.file).filename().string() << ','
         << im.acquisition_time_s << ',' << sorting::phase_at(cine_model, im.acquisition_time_s, cine_method) << '\n';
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

}  // namespace

int run_sort(const Context& ctx, const SortArgs& args) {
  const Settings& st = ctx.settings;
  const fs::path in = args.input;
  const fs::path out = args.out.empty() ? in : fs::path(args.out);
  require_input("input", args.input, true);
  if (!args.cine.empty()) require_input("--cine", args.cine, true);
  std::error_code ec;
  if (args.cine_only) {
    // The cine 4D-CT alone, phased as the sorting already in the output folder.
    if (args.cine.empty()) throw ConfigError("--cine-only", "", "needs --cine (the cine 4D-CT folder)");
    const fs::path sj = out / "sort.json";
    if (fs::exists(out / "cine_phases.csv", ec) && !args.force)
      throw InputError((out / "cine_phases.csv").string(), "--out", out.string(),
                       "holds a cine sorting already: give --force to replace it");
    if (!fs::exists(sj, ec))
      throw InputError(sj.string(), "file", sj.string(),
                       "missing: --cine-only phases the cine 4D-CT as the sorting of "
                       "this folder did (ct4d sort first)");
    std::string method;
    int bins = 0;
    try {
      std::ifstream f(sj);
      const auto j = nlohmann::json::parse(f);
      method = j.at("phase_method").get<std::string>();
      bins = j.at("bins").get<int>();
    } catch (const std::exception& e) {
      throw InputError(sj.string(), "phase_method, bins", "", std::string("not readable: ") + e.what());
    }
    if (method != "device" && method != "linear" && method != "local")
      throw InputError(sj.string(), "phase_method", method, "expected device, linear or local");
    if (bins < 1) throw InputError(sj.string(), "bins", std::to_string(bins), "expected at least 1");
    sorting::SortOptions so = sort_options(st, args.signal);
    so.bins.bins = bins;
    sort_cine(args.cine, out, so, sorting::resolve_phase_method(method, true, sj.string()));
    return 0;
  }
  for (const char* f : {"phases.csv", "sort.json", "sort.png"})
    if (fs::exists(out / f, ec) && !args.force)
      throw InputError((out / f).string(), "--out", out.string(), "holds a sorting already: give --force to replace it");
  fs::create_directories(out, ec);  // before the work: an output that cannot be made fails now
  if (ec || !fs::is_directory(out)) throw ConfigError("--out", out.string(), "cannot be made a folder: " + ec.message());

  // Views: scan time, angle, and the trace time ingest synced.
  sorting::SortInputs si;
  const std::string views_csv = (in / "views.csv").string();
  const Table views = read_csv(views_csv);
  const int c_time = views.col("time_s", views_csv), c_ang = views.col("gantry_angle_deg", views_csv);
  int c_trace = -1;
  for (std::size_t k = 0; k < views.header.size(); ++k)
    if (views.header[k] == "trace_time_s") c_trace = static_cast<int>(k);
  for (std::size_t i = 0; i < views.rows.size(); ++i) {
    const std::string row = " (row " + std::to_string(i + 1) + ")";
    si.view_time_s.push_back(to_num(views.rows[i][c_time], views_csv, "time_s" + row));
    si.view_angle_rad.push_back(to_num(views.rows[i][c_ang], views_csv, "gantry_angle_deg" + row) * kDeg);
    if (c_trace >= 0) si.view_trace_time_s.push_back(to_num(views.rows[i][c_trace], views_csv, "trace_time_s" + row));
    if (!std::isfinite(si.view_time_s.back()) || !std::isfinite(si.view_angle_rad.back()))
      throw InputError(views_csv, "row " + std::to_string(i + 1), views.rows[i][c_time],
                       "every view needs a time and an angle to be sorted");
  }
  const std::size_t P = si.view_time_s.size();

  // The RPM trace, when ingest found one; a fixed offset replaces ingest's sync.
  const fs::path trace_csv = in / "trace.csv";
  if (st.get_string("ingest.trace_sync") == "offset") si.view_trace_time_s.clear();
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
      si.rpm_ttlin.push_back(static_cast<int>(to_num(r[cl], trace_csv.string(), "ttlin")));
    }
    bool has_phase = false;
    for (double p : s.device_phase) has_phase |= std::isfinite(p);
    if (!has_phase) s.device_phase.clear();
    si.rpm = std::move(s);
  } else {
    si.view_trace_time_s.clear();
  }

  // The projections, for the image signals.
  const sorting::SortOptions so = sort_options(st, args.signal);
  std::optional<ProjectionStack> stack;
  const fs::path proj = in / "projections.mha";
  if (fs::exists(proj, ec) && (so.signal != "rpm" || so.cross_check)) {
    stack = read_projections(proj.string());
    stack->geometry.views = read_rtk_geometry((in / "geometry.xml").string());
    if (static_cast<std::size_t>(stack->count()) != P)
      throw InputError(proj.string(), "views", std::to_string(stack->count()), "views.csv lists " + std::to_string(P));
    stack->time_s = si.view_time_s;
    si.projections = &*stack;
  }
  sorting::SortRun run = sorting::sort_acquisition(si, so);
  add_trust_warnings(run.model, run.correlations, run.result);
  for (const auto& n : run.notes) log_info("sort: " + n);

  fs::create_directories(out, ec);
  sorting::write_phase_csv((out / "phases.csv").string(), run.result.table);
  sorting::write_sort_png((out / "sort.png").string(), run.signal, run.model, run.result);
  write_text_atomic(out / "sort.json", sorting::summary_json(run));
  for (const auto& w : run.result.warnings) log_warn("sort: " + w);
  for (const auto& [k, v] : run.correlations) log_info("sort: correlation " + k + " = " + std::to_string(v));
  if (!args.cine.empty())
    sort_cine(args.cine, out, so, sorting::resolve_phase_method(run.phase_method, true, "sorting.phase_method"));
  log_info("sort: " + std::to_string(P) + " views, signal " + run.model.source + " (quality " +
           std::to_string(run.model.quality) + ", median period " + std::to_string(run.model.median_period_s) +
           " s), " + std::to_string(run.result.excluded_views) + " excluded; wrote phases.csv, sort.png, sort.json to " +
           out.string());
  return 0;
}

}  // namespace ct4d::pipeline
