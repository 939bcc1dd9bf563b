// `ct4d ingest ACQ --out DIR`: projections (MHA), geometry (RTK XML), trace (CSV), the
// per-view table (CSV) and the manifest (JSON), written to a temporary folder that is
// renamed into place.
#include <chrono>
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
#include "ct4d/ingest.hpp"
#include "ct4d/core/file_io.hpp"
#include "log.hpp"
#include "csv.hpp"
#include "outputs.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

void write_text(const fs::path& p, const std::string& s) { write_file_atomic(p.string(), s); }

/// The patient's orientation: from the planning CT's Patient Position when it has one
/// (a setting other than auto must agree), else the setting (auto: HFS, with a warning).
struct Orientation {
  PatientOrientation value = PatientOrientation::HFS;
  std::string source, warning;
};

Orientation resolve_orientation(const std::string& setting, const std::optional<ingest::PlanningCt>& ct,
                                const std::string& ct_file) {
  Orientation o;
  const std::string data = ct ? ct->report.identity.patient_position : std::string();
  if (!data.empty()) {
    if (data != "HFS" && data != "FFS" && data != "HFP" && data != "FFP")
      throw InputError(ct_file, "Patient Position (0018,5100)", data, "ct4d reconstructs HFS, FFS, HFP and FFP only");
    o.value = parse_orientation(data);
    o.source = "planning CT Patient Position (0018,5100)";
    if (setting != "auto" && setting != data)
      throw ConfigError("ingest.orientation", setting,
                        "disagrees with the planning CT's Patient Position (0018,5100) " + data + " (" + ct_file +
                            "); set auto or " + data);
  } else if (setting != "auto") {
    o.value = parse_orientation(setting);
    o.source = "setting ingest.orientation";
  } else {
    o.source = "assumed";
    o.warning = "the acquisition records no patient orientation (no planning CT Patient Position): HFS assumed; set "
                "ingest.orientation to state it";
  }
  return o;
}

}  // namespace

static ingest::IngestOptions ingest_options_from(const Settings& s) {
  ingest::IngestOptions o;
  o.intensity.binning = static_cast<int>(s.get_int("ingest.binning"));
  o.intensity.dark = s.get_double("ingest.dark");
  const double i0 = s.get_double("ingest.i0");
  o.intensity.i0 = i0 > 0 ? i0 : NAN;
  o.intensity.i0_percentile = s.get_double("ingest.i0_percentile");
  const double sat = s.get_double("ingest.saturation");
  o.intensity.saturation = sat > 0 ? sat : NAN;
  o.intensity.use_norm_chamber = s.get_bool("ingest.use_norm_chamber");
  if (s.get_string("ingest.orientation") != "auto") o.orientation = parse_orientation(s.get_string("ingest.orientation"));
  if (s.get_string("ingest.trace_sync") == "offset") o.trace_offset_s = s.get_double("ingest.trace_offset_s");
  o.require_trace = s.get_bool("ingest.require_trace");
  o.dicom_angle_offset_deg = s.get_double("ingest.dicom_angle_offset_deg");
  return o;
}

int run_ingest(const Context& ctx, const IngestArgs& args) {
  const auto t0 = std::chrono::steady_clock::now();
  ingest::IngestOptions opt = ingest_options_from(ctx.settings);
  opt.progress = make_progress("ingest");
  require_input("acquisition", args.acquisition, true);
  // The output is checked and its staging folder made before the acquisition is read.
  OutputFolder staged("--out", args.out, args.force, {args.acquisition}, "ingest");
  const fs::path out = staged.path();
  ingest::IngestResult r = ingest::ingest_acquisition(args.acquisition, opt);
  std::optional<ingest::PlanningCt> ct;
  std::vector<std::string> ct_files;
  std::string ct_dir;
  for (const auto& e : r.manifest.files) {
    if (e.role != "planning-ct") continue;
    const std::string dir = fs::path(e.path).parent_path().generic_string();
    if (ct_files.empty()) ct_dir = dir;
    if (dir != ct_dir) {
      log_warn("ingest: CT images in several folders; the planning CT is taken from '" + ct_dir + "'");
      continue;
    }
    ct_files.push_back((fs::path(args.acquisition) / e.path).string());
  }
  if (!ct_files.empty()) {
    ingest::CtOptions co;
    co.mu_water_per_mm = ctx.settings.get_double("physics.mu_water_per_mm");
    ct = ingest::read_planning_ct(ct_files, co);
  }
  const Orientation orient =
      resolve_orientation(ctx.settings.get_string("ingest.orientation"), ct, ct_files.empty() ? "" : ct_files.front());
  r.stack.geometry.orientation = orient.value;
  if (!orient.warning.empty()) r.manifest.warnings.push_back(orient.warning);
  if (ct && !ct->report.identity.complete())
    r.manifest.warnings.push_back("the planning CT lacks Patient ID, Study Instance UID or Frame of Reference UID: "
                                  "export needs them given");

  const fs::path tmp = staged.staging();
  {
    write_projections((tmp / "projections.mha").string(), r.stack);
    write_rtk_geometry((tmp / "geometry.xml").string(), r.stack.geometry.views);
    if (r.trace) ingest::write_trace_csv((tmp / "trace.csv").string(), *r.trace);
    if (ct) write_volume((tmp / "planning_ct.mha").string(), ct->volume);
    std::ostringstream v;
    v.precision(12);
    v << "index,file,gantry_angle_deg,time_s,gating_time_tag_s,trace_time_s,i0,norm_factor,repaired,dead,"
         "saturated,non_finite,below_dark\n";
    for (std::int64_t k = 0; k < r.stack.count(); ++k) {
      const auto& c = r.corrections[static_cast<std::size_t>(k)];
      v << k << ',' << csv_field(fs::path(r.view_files[static_cast<std::size_t>(k)]).filename().string()) << ','
        << r.stack.geometry.views[static_cast<std::size_t>(k)].gantry_angle_rad * 180.0 / kPi << ','
        << (r.stack.time_s.empty() ? NAN : r.stack.time_s[static_cast<std::size_t>(k)]) << ','
        << r.gating_time_tag_s[static_cast<std::size_t>(k)] << ','
        << (r.sync ? r.sync->view_trace_time_s[static_cast<std::size_t>(k)] : NAN) << ',' << c.i0 << ','
        << c.norm_factor << ',' << c.repaired << ',' << c.dead << ',' << c.saturated << ',' << c.non_finite << ','
        << c.below_dark << '\n';
    }
    write_text(tmp / "views.csv", v.str());
    nlohmann::ordered_json m = nlohmann::ordered_json::parse(r.manifest.to_json());
    nlohmann::ordered_json s;
    s["views"] = r.stack.count();
    s["detector"] = {{"nu", r.stack.nu()},
                     {"nv", r.stack.nv()},
                     {"spacing_u_mm", r.stack.geometry.detector.spacing_u_mm},
                     {"spacing_v_mm", r.stack.geometry.detector.spacing_v_mm}};
    s["binning"] = opt.intensity.binning;
    s["orientation"] = to_string(orient.value);
    s["orientation_source"] = orient.source;
    s["skipped_empty_frames"] = r.skipped_empty_frames;
    std::int64_t repaired = 0;
    for (const auto& c : r.corrections) repaired += c.repaired;
    s["repaired_pixels"] = repaired;
    if (r.acquisition)
      s["acquisition_xml"] = {{"file", r.acquisition->file},     {"kind", r.acquisition->kind},
                              {"sad_mm", r.acquisition->sad_mm}, {"sdd_mm", r.acquisition->sdd_mm},
                              {"half_fan", r.acquisition->half_fan}, {"offset_x_mm", r.acquisition->offset_x_mm}};
    if (r.sync) s["trace_sync"] = {{"method", r.sync->method}, {"offset_s", r.sync->offset_s}, {"trace", r.trace->file}};
    if (ct)
      s["planning_ct"] = {{"slices", ct->report.slices},
                          {"slice_spacing_mm", ct->report.slice_spacing_mm},
                          {"uneven_spacing", ct->report.uneven_spacing},
                          {"tilt_rad", ct->report.tilt_rad},
                          {"warnings", ct->report.warnings},
                          {"unit", ct->unit}};
    if (ct) {
      const auto& id = ct->report.identity;
      s["identity"] = {{"source", "planning CT series " + ct->report.series_uid},
                       {"patient_name", id.patient_name},
                       {"patient_id", id.patient_id},
                       {"patient_birth_date", id.patient_birth_date},
                       {"patient_sex", id.patient_sex},
                       {"study_instance_uid", id.study_instance_uid},
                       {"study_id", id.study_id},
                       {"study_date", id.study_date},
                       {"study_time", id.study_time},
                       {"accession_number", id.accession_number},
                       {"study_description", id.study_description},
                       {"frame_of_reference_uid", id.frame_of_reference_uid},
                       {"patient_position", id.patient_position}};
    }
    s["outputs"] = {"projections.mha", "geometry.xml", "views.csv"};
    if (r.trace) s["outputs"].push_back("trace.csv");
    if (ct) s["outputs"].push_back("planning_ct.mha");
    m["ingest"] = s;
    // Names from other systems may hold Latin-1 bytes: never a failure after the work.
    write_text(tmp / "manifest.json", m.dump(2, ' ', false, nlohmann::ordered_json::error_handler_t::replace) + "\n");
    staged.commit();
  }
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  log_info("ingest: " + std::to_string(r.stack.count()) + " views " + std::to_string(r.stack.nu()) + "x" +
           std::to_string(r.stack.nv()) + " written to " + out.string() + " in " + std::to_string(secs) + " s");
  for (const auto& w : r.manifest.warnings) log_warn("ingest: " + w);
  for (const auto& w : r.manifest.missing) log_info("ingest: not found: " + w);
  return 0;
}

}  // namespace ct4d::pipeline
