// The whole sort of one acquisition: signals, the sync check, model, phase and bins.

#include <cmath>
#include <cstdio>

#include "ct4d/core/errors.hpp"
#include "ct4d/sorting.hpp"
#include "util.hpp"

namespace ct4d::sorting {

namespace {

std::string fmt(const char* f, double v) {
  char b[64];
  std::snprintf(b, sizeof b, f, v);
  return b;
}

BreathingSignal shifted(BreathingSignal s, double offset_s) {
  for (auto& t : s.time_s) t += offset_s;
  s.clock = "rpm";
  return s;
}

}  // namespace

SortRun sort_acquisition(const SortInputs& in, const SortOptions& opt) {
  const std::size_t P = in.view_time_s.size();
  if (in.view_angle_rad.size() != P) throw InvalidArgument("sort_acquisition: angles and times differ in length");
  if (P < 8) throw InputError("views", "count", std::to_string(P), "at least 8 views needed");
  const std::string& want = opt.signal;
  if (want != "auto" && want != "rpm" && want != "row-pca" && want != "body-area" && want != "shroud")
    throw ConfigError("sorting.signal", want, "expected auto, rpm, row-pca, body-area or shroud");
  SortRun run;

  // The RPM trace, synced: the ingest's per-view trace times when given (checked
  // against the x-ray window), else the ttlin window or the fixed offset.
  std::optional<BreathingSignal> rpm;
  if (in.rpm) {
    rpm = rpm_signal(*in.rpm, opt.rpm_inhale);
    std::vector<double> tags;
    bool have_tags = in.view_trace_time_s.size() == P;
    for (double t : in.view_trace_time_s) have_tags = have_tags && std::isfinite(t);
    if (have_tags) tags = in.view_trace_time_s;
    run.sync = sync_rpm(in.rpm->time_s, in.rpm_ttlin, in.view_time_s, tags, opt.rpm_offset_s, opt.sync_tolerance_s);
    if (have_tags) run.sync->method = "ingest";
    run.notes.push_back("RPM trace synced by " + run.sync->method + ", offset " + fmt("%.3f", run.sync->offset_s) +
                        " s; " + run.sync->note);
    if (!run.sync->ok)
      run.result.warnings.push_back("RPM sync: the x-ray window and the projections disagree by " +
                                    fmt("%.3f", run.sync->disagreement_s) + " s (tolerance " +
                                    fmt("%.3f", opt.sync_tolerance_s) + " s): phases may be shifted; " + run.sync->note);
  }
  const double off = run.sync ? run.sync->offset_s : 0.0;

  // Image signals, when the projections are there and wanted.
  std::optional<BreathingSignal> rows, body, shroud;
  const bool image_auto = want == "auto" && !rpm;
  if (in.projections) {
    const ProjectionStack& st = *in.projections;
    if (static_cast<std::size_t>(st.count()) != P)
      throw InputError("projections", "views", std::to_string(st.count()), "the view table lists " + std::to_string(P));
    auto attempt = [&](const char* name, auto make) -> std::optional<BreathingSignal> {
      try {
        return make();
      } catch (const Error& e) {
        run.notes.push_back(std::string("no ") + name + " signal: " + e.what());
        return std::nullopt;
      }
    };
    if (want == "row-pca" || image_auto || opt.cross_check)
      rows = attempt("row-pca", [&] {
        BodyAreaOptions bo;
        bo.region = BodyRegion::kRows;
        bo.angle_harmonics = opt.angle_harmonics;
        return body_area_signal(st, bo);
      });
    if (want == "body-area" || image_auto || opt.cross_check)
      body = attempt("body-area", [&] {
        BodyAreaOptions bo;
        bo.region = opt.body_region == BodyRegion::kLung ? BodyRegion::kLung : BodyRegion::kOutline;
        bo.angle_harmonics = opt.angle_harmonics;
        return body_area_signal(st, bo);
      });
    if (want == "shroud" || image_auto || opt.cross_check)
      shroud = attempt("shroud", [&] {
        auto s = amsterdam_shroud_signal(st);
        s.quality = find_extrema(s).quality;
        return s;
      });
  }
  for (auto* s : {&rows, &body, &shroud})
    if (*s) **s = shifted(**s, off);

  // The signal that sorts.
  const BreathingSignal* chosen = nullptr;
  if (want == "rpm" || (want == "auto" && rpm)) {
    if (!rpm) throw InputError("trace.csv", "file", "", "sorting.signal is rpm but the acquisition has no RPM trace");
    chosen = &*rpm;
  } else if (want == "row-pca" || want == "body-area" || want == "shroud") {
    const auto& s = want == "row-pca" ? rows : want == "body-area" ? body : shroud;
    if (!s) throw InputError("projections.mha", "file", "", "no " + want + " signal could be made");
    chosen = &*s;
  } else {
    for (const auto* s : {&rows, &body, &shroud})
      if (*s && (!chosen || (*s)->quality > chosen->quality)) chosen = &**s;
    if (!chosen) throw InputError("projections.mha", "file", "", "no trace and no image signal could be made");
  }
  const bool by_rpm = rpm && chosen == &*rpm;
  run.signal = *chosen;
  run.model = find_extrema(run.signal, opt.extrema, opt.cycles);

  BinOptions bo = opt.bins;
  bo.phase_method = resolve_phase_method(opt.phase_method, !run.model.device_phase.empty(), "sorting.phase_method");
  run.phase_method = bo.phase_method == PhaseMethod::kDevice  ? "device"
                     : bo.phase_method == PhaseMethod::kLocal ? "local"
                                                              : "linear";
  std::vector<double> t_view(P);
  for (std::size_t i = 0; i < P; ++i) t_view[i] = in.view_time_s[i] + off;
  const auto view_signal = interpolate(run.signal, t_view);
  // Device flags at each view: the trace's (tracking lost, irregular), or the image
  // signal's own per view.
  const std::vector<std::uint32_t> view_flags =
      by_rpm ? flags_at(run.signal, t_view) : run.signal.flags;
  const auto warnings = run.result.warnings;
  run.result = sort_views(run.model, t_view, in.view_angle_rad, view_signal, view_flags, bo);
  run.result.warnings.insert(run.result.warnings.begin(), warnings.begin(), warnings.end());

  // Qualities and cross-checks.
  if (rpm) run.signal_quality.push_back({"rpm", by_rpm ? run.model.quality : find_extrema(*rpm, opt.extrema, opt.cycles).quality});
  if (rows) run.signal_quality.push_back({"row-pca", rows->quality});
  if (body) run.signal_quality.push_back({"body-area", body->quality});
  if (shroud) run.signal_quality.push_back({"shroud", shroud->quality});
  std::vector<std::pair<std::string, const BreathingSignal*>> all;
  if (rpm) all.push_back({"rpm", &*rpm});
  if (rows) all.push_back({"row-pca", &*rows});
  if (body) all.push_back({"body-area", &*body});
  if (shroud) all.push_back({"shroud", &*shroud});
  for (std::size_t a = 0; a < all.size(); ++a)
    for (std::size_t b = a + 1; b < all.size(); ++b)
      run.correlations.push_back(
          {all[a].first + "/" + all[b].first, signal_correlation(*all[b].second, *all[a].second, 8.0)});
  // Image signals carry no device phase: a negative correlation with another signal
  // means one of them has inhale upside down (phase 0 would sit at end exhale).
  const std::string sorted_by = run.signal.source;
  for (const auto& [k, v] : run.correlations) {
    const auto slash = k.find('/');
    if (v < 0 && (k.substr(0, slash) == sorted_by || k.substr(slash + 1) == sorted_by))
      run.result.warnings.push_back("signals " + k + " correlate negatively (" + fmt("%.4f", v) +
                                    "): one has inhale upside down; check the sorting signal");
  }
  run.notes.push_back("sorted by " + sorted_by + " (" + run.signal.unit + "), phase " + run.phase_method);
  return run;
}

}  // namespace ct4d::sorting
