// `ct4d restore DIR --phases CSV --phase K --prior PRIOR --out FILE [--dvf FILE]`: the
// prior deformed onto one phase bin's views (restore/), with its summary as JSON.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/restore.hpp"
#include "inputs.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

/// "60,30" or "60:2:2,30:1:1" -> levels (a spacing alone: automatic downsampling and
/// binning); throws ConfigError naming the setting.
std::vector<restore::Level> parse_levels(const std::string& text) {
  std::vector<restore::Level> out;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    restore::Level l;
    char c1 = 0, c2 = 0;
    std::istringstream is(item);
    bool ok = static_cast<bool>(is >> l.control_spacing_mm);
    if (ok && !(is >> std::ws).eof()) ok = (is >> c1 >> l.image_downsample >> c2 >> l.detector_binning) && c1 == ':' && c2 == ':';
    if (!ok || !(is >> std::ws).eof())
      throw ConfigError("restore.levels", text, "expected spacing_mm[:downsample:binning][,...], e.g. 60,30 or 60:2:2,30:1:1");
    out.push_back(l);
  }
  if (out.empty()) throw ConfigError("restore.levels", text, "names no level");
  return out;
}

/// restore.intensity_map auto for a prior of `kind` (its ct4d_kind) and the phase's views
/// (bench/RESULTS.md, issue 16, on `small` with both panels): a scale alone from a planning
/// CT, which its alignment has already mapped onto the scan's FDK (the offset only takes up
/// motion there); from the scan's own reconstruction (prior, prior-mc) scale and offset on a
/// centred panel, none on an offset one (half fan: there the map squeezes the contrast, and
/// the tumour's volume with it); scale and offset from a volume of any other origin.
restore::IntensityMap auto_intensity_map(const std::string& kind, const ProjectionStack& views) {
  if (kind == "planning-ct" || kind == "planning-4dct") return restore::IntensityMap::Scale;
  if ((kind == "prior" || kind == "prior-mc") && restore::offset_panel(views)) return restore::IntensityMap::Off;
  return restore::IntensityMap::ScaleOffset;
}

/// restore.refine_prior_tv -1 (by the prior): the whole of the image step's TV on the change
/// from the warped prior where that prior is a planning CT or a planning 4D-CT's phase
/// (sharp and free of the CBCT's noise: bench/RESULTS.md), none from the scan's own
/// reconstruction or a volume of another origin (a motion-blurred prior the step must
/// sharpen).
double auto_prior_tv(const std::string& kind) { return kind == "planning-ct" || kind == "planning-4dct" ? 1.0 : 0.0; }

restore::RestoreOptions options_from(const Settings& s, Device device, int device_index) {
  restore::RestoreOptions o;
  o.levels = parse_levels(s.get_string("restore.levels"));
  o.mu = s.get_double("restore.mu");
  o.tv_eta = s.get_double("restore.tv_eta");
  o.lambda = s.get_double("restore.lambda");
  // o.intensity: run_restore, from restore.intensity_map and (auto) the prior and the views.
  o.direction = restore::parse_direction(s.get_string("restore.direction"));
  o.max_iterations = static_cast<int>(s.get_int("restore.max_iterations"));
  o.restart_every = static_cast<int>(s.get_int("restore.restart_every"));
  o.gradient_tolerance = s.get_double("restore.gradient_tolerance");
  o.cost_tolerance = s.get_double("restore.cost_tolerance");
  o.data_floor_margin = s.get_double("restore.data_floor_margin");
  o.initial_step_mm = s.get_double("restore.initial_step_mm");
  o.armijo_alpha = s.get_double("restore.armijo_alpha");
  o.armijo_beta = s.get_double("restore.armijo_beta");
  o.step_growth = s.get_double("restore.step_growth");
  o.max_trials = static_cast<int>(s.get_int("restore.max_trials"));
  o.step_fraction = s.get_double("restore.step_fraction");
  o.mass_preserving = s.get_bool("restore.mass_preserving");
  o.reproducible = s.get_bool("restore.reproducible");
  o.active_threshold = s.get_double("restore.active_threshold");
  o.active_margin = static_cast<int>(s.get_int("restore.active_margin"));
  o.target_radius_mm = s.get_double("restore.target_radius_mm");
  o.refine_iterations = static_cast<int>(s.get_int("restore.refine_iterations"));
  o.refine_iterations_half_fan = static_cast<int>(s.get_int("restore.refine_iterations_half_fan"));
  o.refine_mu = s.get_double("restore.refine_mu");
  o.refine_mu_half_fan = s.get_double("restore.refine_mu_half_fan");
  // o.refine_prior_tv: run_restore, from restore.refine_prior_tv and (-1) the prior.
  o.refine_anchor = s.get_double("restore.refine_anchor");
  o.refine_min_arc_deg = s.get_double("restore.refine_min_arc_deg");
  o.refine_holdout = s.get_bool("restore.refine_holdout");
  const std::string target = s.get_string("restore.target_mm");
  if (!target.empty()) {
    std::stringstream in(target);
    std::string item;
    int a = 0;
    while (std::getline(in, item, ',')) {
      double v = 0;
      std::size_t used = 0;
      try {
        v = std::stod(item, &used);
      } catch (const std::exception&) {
        used = 0;
      }
      if (a >= 3 || used == 0 || used != item.size() || !std::isfinite(v))
        throw ConfigError("restore.target_mm", target, "expected x,y,z in mm (patient LPS)");
      o.target_mm[a++] = v;
    }
    if (a != 3) throw ConfigError("restore.target_mm", target, "expected x,y,z in mm (patient LPS)");
  }
  if (o.target_radius_mm > 0 && target.empty())
    throw ConfigError("restore.target_radius_mm", std::to_string(o.target_radius_mm), "a target window needs restore.target_mm");
  o.device = device;
  o.device_index = device_index;
  o.validate();
  return o;
}

nlohmann::json summary_json(const restore::RestoreResult& r, const restore::RestoreOptions& o, int phase, std::size_t views,
                            const std::string& prior, const std::string& prior_kind, const VolumeLabel& label) {
  const restore::RestoreSummary& s = r.summary;
  nlohmann::json j;
  j["kind"] = "restored";
  j["bin_usable"] = label.bin_usable;
  j["phase_bin"] = phase;
  j["views"] = views;
  j["prior"] = prior;
  j["prior_kind"] = prior_kind;
  j["device"] = to_string(s.device);
  j["termination"] = to_string(s.termination);
  j["iterations"] = s.iterations;
  j["cost_evaluations"] = s.cost_evaluations;
  j["gradient_evaluations"] = s.gradient_evaluations;
  nlohmann::json levels = nlohmann::json::array();
  for (std::size_t l = 0; l < s.level_iterations.size(); ++l) {
    levels.push_back({{"control_spacing_mm", s.levels[l].control_spacing_mm},
                      {"image_downsample", s.levels[l].image_downsample},
                      {"detector_binning", s.levels[l].detector_binning},
                      {"iterations", s.level_iterations[l]},
                      {"coefficients", s.level_coefficients[l]},
                      {"active_coefficients", s.level_active[l]},
                      {"target_window_centre_mm", o.target_radius_mm > 0 && l < s.level_target_mm.size()
                                                      ? nlohmann::json::array({s.level_target_mm[l][0], s.level_target_mm[l][1],
                                                                               s.level_target_mm[l][2]})
                                                      : nlohmann::json()},
                      {"termination", to_string(s.level_terminations[l])}});
  }
  j["levels"] = levels;
  j["intensity_map"] = {{"mode", restore::to_string(o.intensity)}, {"scale", s.intensity_scale}, {"offset_per_mm", s.intensity_offset}};
  j["data"] = {{"initial", s.initial_data}, {"final", s.final_data}, {"floor", s.data_floor}, {"noise_sigma", s.noise_sigma},
               {"rays_used", s.rays_used}, {"rays_excluded", s.rays_excluded}};
  j["max_displacement_mm"] = s.max_displacement_mm;
  if (s.refine_iteration_limit > 0)
    j["refine"] = {{"iterations", s.refine_iterations}, {"iteration_limit", s.refine_iteration_limit}, {"mu", s.refine_mu},
                   {"termination", to_string(s.refine_termination)},
                   {"initial_data", s.refine_initial_data}, {"final_data", s.refine_final_data},
                   {"floor", s.refine_data_floor}, {"seconds", s.seconds_refine}, {"arc_deg", s.refine_arc_deg},
                   {"skipped_short_arc", s.refine_skipped_arc}, {"kept", s.refine_kept},
                   {"held_out_data_start", s.refine_check_start}, {"held_out_data_end", s.refine_check_end}};
  j["settings"] = {{"mu", o.mu}, {"lambda", o.lambda}, {"tv_eta", o.tv_eta}, {"direction", restore::to_string(o.direction)},
                   {"target_radius_mm", o.target_radius_mm}, {"mass_preserving", o.mass_preserving},
                   {"reproducible", o.reproducible}, {"refine_iterations", o.refine_iterations},
                   {"refine_iterations_half_fan", o.refine_iterations_half_fan},
                   {"refine_mu", o.refine_mu}, {"refine_mu_half_fan", o.refine_mu_half_fan},
                   {"refine_prior_tv", o.refine_prior_tv}, {"refine_anchor", o.refine_anchor}, {"refine_holdout", o.refine_holdout}};
  if (o.target_radius_mm > 0) j["settings"]["target_mm"] = {o.target_mm[0], o.target_mm[1], o.target_mm[2]};
  j["seconds"] = {{"total", s.seconds_total}, {"setup", s.seconds_setup}, {"warp", s.seconds_warp}, {"forward", s.seconds_forward},
                  {"adjoint", s.seconds_adjoint}, {"bspline", s.seconds_bspline}, {"tv", s.seconds_tv},
                  {"levels", s.seconds_levels}, {"result", s.seconds_result}};
  j["timeline"] = nlohmann::json::array();
  for (const auto& [what, t] : s.timeline) j["timeline"].push_back({{"step", what}, {"seconds", t}});
  nlohmann::json hist = nlohmann::json::array();
  for (const auto& h : s.history)
    hist.push_back({{"level", h.level}, {"iteration", h.iteration}, {"cost", h.cost}, {"data", h.data}, {"tv", h.tv},
                    {"bending", h.bending}, {"gradient_norm", h.gradient_norm}, {"step", h.step}, {"trials", h.trials}});
  j["history"] = hist;
  j["notes"] = s.notes;
  return j;
}

}  // namespace

int run_restore(const Context& ctx, const RestoreArgs& args) {
  const Settings& s = ctx.settings;
  restore::RestoreOptions o = options_from(s, ctx.device, ctx.device_index);
  o.patient_field = false;  // the stored field comes from the planar one (restore::stored_field)
  if (args.phase < 0) throw ConfigError("--phase", std::to_string(args.phase), "must be a phase bin (>= 0)");
  // Inputs and outputs checked before any work.
  const fs::path dir = args.input;
  require_input("input", args.input, true);
  require_input("--phases", args.phases, false);
  require_input("--prior", args.prior, false);
  const std::vector<std::string> inputs{(dir / "projections.mha").string(), (dir / "geometry.xml").string(), args.phases, args.prior};
  const fs::path out = check_output_file("--out", args.out, args.force, {".mha", ".nrrd"}, inputs);
  const fs::path json_path = fs::path(out).replace_extension(".json");
  check_output_file("--out (its summary)", json_path.string(), args.force, {".json"}, inputs);
  if (!args.dvf.empty()) check_output_file("--dvf", args.dvf, args.force, {".mha", ".nrrd"}, inputs);
  const auto whole = ingested_stack(args.input, s);
  // What the volume is: the ingest's orientation and patient, the bin and sorting's verdict.
  VolumeLabel label = label_of_ingest(args.input, s);
  label.kind = "restored";
  const auto idx = views_of_bin(args.phases, args.phase, whole->count());  // the table's own errors first
  label_bin(label, args.phases, args.phase);
  if (!label.bin_usable) {
    const std::string msg = "bin " + std::to_string(args.phase) + " is NOT USABLE for an FDK according to sorting: " +
                            label.bin_problem + "; where its views leave gaps the restored phase rests on the prior";
    if (s.get_string("sorting.unusable_bin") == "error")
      throw InputError(fs::path(args.phases).replace_filename("sort.json").string(),
                       "bin_reports[" + std::to_string(args.phase) + "].usable", "false", msg + " (sorting.unusable_bin is error)");
    log_warn("restore: " + msg + "; the volume records it");
  }
  if (idx.size() < 2) throw InputError(args.phases, "bin", std::to_string(args.phase), "holds " + std::to_string(idx.size()) + " views");
  ProjectionStack p = whole->subset(idx);
  p.geometry.orientation = parse_orientation(label.orientation);
  const auto prior_read = shared_volume(args.prior);  // one read a run for every phase
  const Volume& prior = *prior_read;
  // What the prior is, from its label: "prior" (the full-scan FDK, ct4d fdk), "planning-ct"
  // or "planning-4dct" with the 4D-CT's bin (ct4d align), empty for a volume of another origin.
  const PriorKind prior_label = prior_kind_from_tags(read_image_tags(args.prior), args.prior);
  const std::string map = s.get_string("restore.intensity_map");
  o.intensity = map == "auto" ? auto_intensity_map(prior_label.kind, p) : restore::parse_intensity_map(map);
  const double prior_tv = s.get_double("restore.refine_prior_tv");
  o.refine_prior_tv = prior_tv < 0 ? auto_prior_tv(prior_label.kind) : prior_tv;
  o.progress = [&](int level, int it, double cost, double data) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "restore: phase %d level %d iteration %d cost %.6g data %.6g", args.phase, level, it, cost, data);
    log_info(buf);
  };
  restore::RestoreResult r;
  try {
    try {
      r = restore::restore(prior, p, o);
    } catch (const DeviceOutOfMemory& e) {
      // The reproducible sums take 8 bytes a voxel more: without them the card may suffice.
      if (o.device != Device::Cuda || !o.reproducible) throw;
      log_warn(std::string("restore: ") + e.what() + "; again on the GPU without reproducible sums (restore.reproducible)");
      o.reproducible = false;
      r = restore::restore(prior, p, o);
    }
  } catch (const DeviceError& e) {
    // Out of memory always falls back; any other GPU failure only when the backend was
    // chosen automatically (an explicit --device cuda reports it).
    const bool oom = dynamic_cast<const DeviceOutOfMemory*>(&e) != nullptr;
    if (o.device != Device::Cuda || (!oom && s.get_string("device") != "auto")) throw;
    log_warn(std::string("restore: ") + e.what() + "; running on the CPU");
    o.device = Device::Cpu;
    r = restore::restore(prior, p, o);
  }
  label.views = static_cast<std::int64_t>(idx.size());
  auto summary = summary_json(r, o, args.phase, idx.size(), args.prior, prior_label.kind, label);
  summary["prior_description"] = prior_description(prior_label.kind, prior_label.phase);
  if (prior_label.kind == "planning-4dct") {
    summary["prior_4dct_bin"] = prior_label.phase.bin;
    summary["prior_4dct_bins"] = prior_label.phase.bins;
  }
  // The outputs: written here, or by the caller's step (args.defer_write) from what the
  // restore found (moved into it), e.g. while the card restores the next phase.
  auto res = std::make_shared<restore::RestoreResult>(std::move(r));
  const double spacing = args.field_spacing_mm >= 0 ? args.field_spacing_mm : s.get_double("restore.field_spacing_mm");
  const double tolerance = s.get_double("restore.field_tolerance_mm");
  auto write = [res, summary, out, json_path, dvf = args.dvf, tags = to_tags(label), spacing, tolerance, phase = args.phase,
                views = idx.size()]() mutable {
    const restore::RestoreResult& r = *res;
    write_volume(out.string(), r.volume, tags);
    if (!dvf.empty()) {
      const restore::StoredField f = restore::stored_field(r.volume, r, spacing, tolerance);
      write_vector_field(dvf, f.grid, f.xyz);
      summary["field"] = {{"file", dvf},
                          {"size", {f.grid.size[0], f.grid.size[1], f.grid.size[2]}},
                          {"spacing_mm", {f.grid.spacing_mm[0], f.grid.spacing_mm[1], f.grid.spacing_mm[2]}},
                          {"spacing_asked_mm", f.spacing_asked_mm},
                          {"max_readback_error_mm", f.max_error_mm},
                          {"volume_grid", f.full_grid}};
      char fb[200];
      std::snprintf(fb, sizeof fb, "restore: field stored on %lldx%lldx%lld points (%.2f x %.2f x %.2f mm), read back within %.3f mm",
                    static_cast<long long>(f.grid.size[0]), static_cast<long long>(f.grid.size[1]), static_cast<long long>(f.grid.size[2]),
                    f.grid.spacing_mm[0], f.grid.spacing_mm[1], f.grid.spacing_mm[2], f.max_error_mm);
      log_info(fb);
      if (f.full_grid && f.coarsest_tried_mm > 0) {
        std::snprintf(fb, sizeof fb, "restore: the field keeps every voxel: on %.2f mm it reads back within %.3f mm only "
                      "(restore.field_tolerance_mm %.3g)", f.coarsest_tried_mm, f.coarsest_tried_error_mm, tolerance);
        log_info(fb);
      }
    }
    write_file_atomic(json_path.string(), summary.dump(1) + "\n");
    const auto& sm = r.summary;
    char buf[320];
    std::snprintf(buf, sizeof buf,
                  "restore: phase bin %d, %zu views -> %s on %s in %.1f s: %s after %d iterations, data %.4g -> %.4g (floor %.4g), "
                  "max |D| %.1f mm, intensity %.3f x + %.2g",
                  phase, views, out.string().c_str(), to_string(sm.device).c_str(), sm.seconds_total,
                  restore::to_string(sm.termination).c_str(), sm.iterations, sm.initial_data, sm.final_data, sm.data_floor,
                  sm.max_displacement_mm, sm.intensity_scale, sm.intensity_offset);
    log_info(buf);
    if (!sm.notes.empty()) log_info("restore: " + sm.notes);
  };
  if (args.defer_write)
    *args.defer_write = std::move(write);
  else
    write();
  return 0;
}

}  // namespace ct4d::pipeline
