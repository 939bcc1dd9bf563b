// `ct4d export`: phase volumes as DICOM CT series, staged then renamed into place.
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <mutex>
#include <optional>
#include <nlohmann/json.hpp>
#include <fstream>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"
#include "ct4d/hu_calibration.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/core/file_io.hpp"
#include "inputs.hpp"
#include "log.hpp"
#include "outputs.hpp"
#include "volume_label.hpp"

namespace ct4d::pipeline {

namespace fs = std::filesystem;

namespace {

/// A volume with NaN or infinite voxels is not a CT: refused before anything is written,
/// naming how many and the first (voxel index and patient position).
void refuse_non_finite(const Volume& v, const std::string& file) {
  const exporter::NonFinite nf = exporter::find_non_finite(v);
  if (nf.count == 0) return;
  const auto& f = nf.first;
  const Vec3 p = v.world(static_cast<double>(f[0]), static_cast<double>(f[1]), static_cast<double>(f[2]));
  char where[160];
  std::snprintf(where, sizeof where, "the first at voxel (%lld, %lld, %lld), (%.1f, %.1f, %.1f) mm",
                static_cast<long long>(f[0]), static_cast<long long>(f[1]), static_cast<long long>(f[2]), p[0], p[1],
                p[2]);
  throw InputError(file, "voxels", std::to_string(nf.count) + " of " + std::to_string(v.voxel_count()) + " NaN or infinite",
                   std::string(where) + "; nothing exported");
}

/// The one identity every exported series carries: from the volumes' labels (the
/// ingested planning CT), which must agree; else from the options, all given; else the
/// phantom's with --phantom. Options that contradict the data are an error.
exporter::CtSeriesOptions identity_options(const std::vector<VolumeLabel>& labels, const std::vector<std::string>& files,
                                           const ExportArgs& a, const std::string& uid_root,
                                           std::vector<std::string>& notes) {
  exporter::CtSeriesOptions o;
  o.uid_root = uid_root;
  const PatientIdentity& id = labels.front().identity;
  for (std::size_t k = 1; k < labels.size(); ++k) {
    const PatientIdentity& b = labels[k].identity;
    const std::pair<const char*, std::string PatientIdentity::*> keys[] = {
        {"ct4d_patient_id", &PatientIdentity::patient_id},
        {"ct4d_study_instance_uid", &PatientIdentity::study_instance_uid},
        {"ct4d_frame_of_reference_uid", &PatientIdentity::frame_of_reference_uid}};
    for (const auto& [name, f] : keys)
      if (b.*f != id.*f)
        throw InputError(files[k], name, b.*f, "differs from " + files.front() + "'s '" + id.*f + "': one export, one patient");
    if (labels[k].orientation != labels.front().orientation)
      throw InputError(files[k], "ct4d_orientation", labels[k].orientation,
                       "differs from " + files.front() + "'s " + labels.front().orientation);
  }
  auto agree = [&](const char* option, const std::string& given, const std::string& data) {
    if (!given.empty() && given != data)
      throw ConfigError(option, given, "disagrees with the ingested planning CT's '" + data + "' (" + files.front() + ")");
  };
  if (id.complete()) {
    agree("--patient-id", a.patient_id, id.patient_id);
    agree("--patient-name", a.patient_name, id.patient_name);
    agree("--study-uid", a.study_uid, id.study_instance_uid);
    agree("--frame-of-reference-uid", a.frame_of_reference_uid, id.frame_of_reference_uid);
    o.patient_name = id.patient_name;
    o.patient_id = id.patient_id;
    o.patient_birth_date = id.patient_birth_date;
    o.patient_sex = id.patient_sex;
    o.accession_number = id.accession_number;
    o.study_description = id.study_description;
    o.study_instance_uid = id.study_instance_uid;
    o.study_id = id.study_id.empty() ? o.study_id : id.study_id;
    o.study_date = id.study_date;
    o.study_time = id.study_time;
    o.frame_of_reference_uid = id.frame_of_reference_uid;
    notes.push_back("patient, study and frame of reference from the ingested planning CT");
    if (a.phantom) notes.push_back("--phantom ignored: the volumes carry a patient identity");
  } else if (!a.patient_id.empty() && !a.patient_name.empty() && !a.study_uid.empty() &&
             !a.frame_of_reference_uid.empty()) {
    o.patient_id = a.patient_id;
    o.patient_name = a.patient_name;
    o.study_instance_uid = a.study_uid;
    o.frame_of_reference_uid = a.frame_of_reference_uid;
    notes.push_back("patient, study and frame of reference from the command line (the acquisition had no planning CT)");
  } else if (a.phantom) {
    o.study_instance_uid = exporter::new_uid(uid_root);
    o.frame_of_reference_uid = exporter::new_uid(uid_root);
    notes.push_back("phantom mode: patient " + o.patient_id + ", a new study and frame of reference");
  } else {
    throw InputError(files.front(), "ct4d_patient_id", "",
                     "no patient identity: the ingested acquisition had no planning CT with Patient ID, Study Instance "
                     "UID and Frame of Reference UID; give --patient-id, --patient-name, --study-uid and "
                     "--frame-of-reference-uid, or --phantom for a phantom");
  }
  const std::string date = o.study_date;
  if (date.empty() || o.study_time.empty()) {
    const std::time_t t = std::time(nullptr);
    std::tm tm{};
    gmtime_r(&t, &tm);
    char d[16], h[16];
    std::strftime(d, sizeof d, "%Y%m%d", &tm);
    std::strftime(h, sizeof h, "%H%M%S", &tm);
    if (o.study_date.empty()) o.study_date = d;
    if (o.study_time.empty()) o.study_time = h;
  }
  return o;
}

/// Derivation Description: what made the volume and with which settings, from its label
/// and, for a restored phase, the restore's summary beside it (FILE.json) when present.
std::string derivation(const VolumeLabel& l, const std::string& file) {
  std::string sorting = l.bins > 0 ? "breathing bin " + std::to_string(l.bin) + " of " + std::to_string(l.bins) + " (" +
                                         l.mode + " sorting, " + (l.signal.empty() ? "?" : l.signal) + " signal)"
                                   : "";
  const std::string views = l.views > 0 ? std::to_string(l.views) + " " : "";
  std::string d;
  if (l.kind == "prior") d = "FDK of all " + views + "views of the scan (the full-scan prior)";
  else if (l.kind == "fdk") d = "FDK of the " + views + "views of " + sorting;
  else {
    const fs::path sidecar = fs::path(file).replace_extension(".json");
    nlohmann::json j;
    std::string unreadable;
    try {
      std::ifstream in(sidecar);
      if (in) in >> j;
    } catch (const nlohmann::json::exception&) {
      unreadable = " (its summary " + sidecar.filename().string() + " is unreadable)";
      j = nlohmann::json();
    }
    const bool summary = j.is_object() && j.value("kind", "") == "restored" && j.value("phase_bin", -1) == l.bin;
    // The prior the restore started from, as its summary records it.
    const std::string prior_kind = summary ? j.value("prior_kind", std::string()) : std::string();
    CtPhase ct_phase;
    if (summary && j.value("prior_4dct_bin", nlohmann::json()).is_number_integer() &&
        j.value("prior_4dct_bins", nlohmann::json()).is_number_integer()) {
      ct_phase.bin = j["prior_4dct_bin"].get<int>();
      ct_phase.bins = j["prior_4dct_bins"].get<int>();
    }
    const std::string prior = prior_description(prior_kind, ct_phase);
    d = prior + " deformed onto the " + views + "views of " + sorting + " by a cubic B-spline field (nonlinear conjugate gradient)" +
        unreadable;
    try {
      if (summary) {
        std::string lv;
        for (const auto& x : j.value("levels", nlohmann::json::array()))
          lv += (lv.empty() ? "" : "/") + std::to_string(static_cast<int>(x.value("control_spacing_mm", 0.0)));
        const auto st = j.value("settings", nlohmann::json::object());
        char b[400];
        std::snprintf(b, sizeof b, "; levels %s mm, direction %s, mu %g, lambda %g, intensity map %s; %s after %d iterations",
                      lv.c_str(), st.value("direction", std::string("?")).c_str(), st.value("mu", 0.0),
                      st.value("lambda", 0.0),
                      j.value("intensity_map", nlohmann::json::object()).value("mode", std::string("?")).c_str(),
                      j.value("termination", std::string("?")).c_str(), j.value("iterations", 0));
        d += b;
      }
    } catch (const nlohmann::json::exception&) {
      d += " (its summary " + sidecar.filename().string() + " is unreadable)";
    }
  }
  d = std::string("ct4d ") + CT4D_VERSION + ": " + d;
  if (d.size() > 1024) d.resize(1024);
  return d;
}

/// The last data HU map of an --hu-reference file, by its stamp and the settings.
struct HuMapCache {
  std::mutex m;
  std::string key;
  exporter::HuMap map;
};
HuMapCache& hu_map_cache() {
  static HuMapCache c;
  return c;
}

/// The volume's own grid or a stored field's (restore::field_grid): the volume's origin, direction and far
/// corner (within 1e-3 mm), its points at most as many as the volume's voxels.
bool spans_the_same_box(const Volume& field, const Volume& vol) {
  for (int a = 0; a < 9; ++a)
    if (std::abs(field.direction[a] - vol.direction[a]) > 1e-6) return false;
  for (int a = 0; a < 3; ++a) {
    if (field.size[a] < 1 || field.size[a] > vol.size[a] || std::abs(field.origin_mm[a] - vol.origin_mm[a]) > 1e-3) return false;
    const double far_f = static_cast<double>(field.size[a] - 1) * field.spacing_mm[a];
    const double far_v = static_cast<double>(vol.size[a] - 1) * vol.spacing_mm[a];
    if (std::abs(far_f - far_v) > 1e-3) return false;
  }
  return true;
}

/// --dvf BIN=FILE.
std::pair<int, std::string> parse_dvf_option(const std::string& v) {
  const auto eq = v.find('=');
  int bin = -1;
  if (eq != std::string::npos && eq > 0 && v.substr(0, eq).find_first_not_of("0123456789") == std::string::npos &&
      eq < 3)
    bin = std::stoi(v.substr(0, eq));
  if (bin < 0 || eq + 1 >= v.size()) throw ConfigError("--dvf", v, "expected BIN=FILE (the phase bin of the field, 0..99)");
  return {bin, v.substr(eq + 1)};
}

}  // namespace

int run_export(const Context& ctx, const ExportArgs& a) {
  if (fs::exists(a.out)) throw ConfigError("--out", a.out, "exists already; export never overwrites a series");
  std::vector<std::string> inputs = a.phases;
  inputs.push_back(a.prior);
  for (const auto& p : inputs)
    if (!p.empty()) require_input(p == a.prior ? "--prior" : "phases", p, false);
  std::vector<std::pair<int, std::string>> dvfs;
  for (const auto& d : a.dvfs) {
    dvfs.push_back(parse_dvf_option(d));
    require_input("--dvf", dvfs.back().second, false);
    for (std::size_t k = 0; k + 1 < dvfs.size(); ++k)
      if (dvfs[k].first == dvfs.back().first) throw ConfigError("--dvf", d, "a second field for bin " + std::to_string(dvfs[k].first));
    inputs.push_back(dvfs.back().second);
  }
  const std::string uid_root = ctx.settings.get_string("export.uid_root");
  try {
    exporter::check_uid_root(uid_root);
  } catch (const InvalidArgument& e) {
    throw ConfigError("export.uid_root", uid_root, e.what());
  }
  // Nodes are checked before anything is written.
  std::vector<exporter::DicomNode> send_to = select_nodes(ctx, a.send);
  // The output folder is created (staged) before the volumes are read and converted.
  OutputFolder staged("--out", a.out, false, inputs, "export");
  const double mu_water = ctx.settings.get_double("physics.mu_water_per_mm");
  // Read and check every input before anything is written.
  std::vector<Volume> vols;
  std::vector<VolumeLabel> labels;
  std::vector<std::string> files = a.phases;
  std::vector<std::string> warnings, notes;
  for (const auto& p : a.phases) {
    labels.push_back(label_from_tags(read_image_tags(p), p));
    const VolumeLabel& l = labels.back();
    if (l.kind == "prior")
      throw InputError(p, "ct4d_kind", l.kind, "a full-scan prior is not a phase: give it with --prior");
    vols.push_back(read_volume(p));
    refuse_non_finite(vols.back(), p);
  }
  for (std::size_t k = 1; k < vols.size(); ++k) {
    if (!vols[k].same_grid(vols[0]))
      throw InputError(a.phases[k], "grid", "size/spacing/origin", "differs from " + a.phases[0] + "'s: phases must share one grid");
    if (labels[k].bins != labels[0].bins || labels[k].mode != labels[0].mode)
      throw InputError(a.phases[k], "ct4d_bins", std::to_string(labels[k].bins) + " " + labels[k].mode,
                       "differs from " + a.phases[0] + "'s " + std::to_string(labels[0].bins) + " " + labels[0].mode +
                           ": phases of one sorting only");
    for (std::size_t j = 0; j < k; ++j)
      if (labels[j].bin == labels[k].bin)
        throw InputError(a.phases[k], "ct4d_bin", std::to_string(labels[k].bin), "also the bin of " + a.phases[j]);
  }
  const bool refuse_unusable = ctx.settings.get_string("sorting.unusable_bin") == "error";
  for (std::size_t k = 0; k < labels.size(); ++k) {
    if (labels[k].bin_usable) continue;
    const bool restored = labels[k].kind == "restored";
    const std::string msg = a.phases[k] + ": bin " + std::to_string(labels[k].bin) +
                            (restored ? " is NOT USABLE for an FDK according to sorting: " : " is NOT USABLE according to sorting: ") +
                            labels[k].bin_problem + (restored ? "; where its views leave gaps the restored phase rests on the prior" : "");
    if (refuse_unusable)
      throw InputError(a.phases[k], "ct4d_bin_usable", "false", msg + " (sorting.unusable_bin is error)");
    warnings.push_back(msg);
  }
  Volume prior;
  if (!a.prior.empty()) {
    labels.push_back(label_from_tags(read_image_tags(a.prior), a.prior));
    files.push_back(a.prior);
    if (labels.back().kind != "prior")
      throw InputError(a.prior, "ct4d_kind", labels.back().kind, "--prior takes a full-scan prior");
    prior = read_volume(a.prior);
    refuse_non_finite(prior, a.prior);
  }
  const std::string setting = ctx.settings.get_string("ingest.orientation");
  const std::string orientation = labels.front().orientation.empty() ? "HFS" : labels.front().orientation;
  if (labels.front().orientation.empty()) warnings.push_back("the volumes record no patient orientation: HFS assumed");
  if (setting != "auto" && setting != orientation)
    throw ConfigError("ingest.orientation", setting,
                      "disagrees with the volumes' orientation " + orientation + " (" +
                          labels.front().orientation_source + ", " + files.front() + ")");

  exporter::CtSeriesOptions base = identity_options(labels, files, a, uid_root, notes);
  base.patient_position = orientation;
  base.software_versions = std::string("ct4d ") + CT4D_VERSION;
  // Each field's phase, known before anything is written; the field itself is read (and
  // its grid checked) when its registration is written, one at a time.
  std::vector<std::size_t> field_phase;
  for (const auto& [bin, file] : dvfs) {
    std::size_t k = 0;
    while (k < vols.size() && labels[k].bin != bin) ++k;
    if (k == vols.size())
      throw ConfigError("--dvf", std::to_string(bin) + "=" + file, "no phase of bin " + std::to_string(bin) + " is exported");
    field_phase.push_back(k);
  }

  // One HU map for every series: from the full-scan prior's air and tissue peaks (the
  // first phase where no prior is given), or the fixed constant.
  const std::string calibration = ctx.settings.get_string("export.hu_calibration");
  if (calibration != "data" && calibration != "fixed" && calibration != "planning-ct")
    throw ConfigError("export.hu_calibration", calibration, "expected data, fixed or planning-ct");
  Volume reference;
  std::string hu_source = calibration == "fixed" ? "physics.mu_water_per_mm" : "prior";
  if (calibration == "planning-ct") {
    if (a.hu_planning_ct.empty())
      throw ConfigError("export.hu_calibration", calibration, "needs --hu-planning-ct (the planning CT aligned by ct4d align)");
    if (a.prior.empty() && a.hu_reference.empty())
      throw ConfigError("export.hu_calibration", calibration,
                        "needs --prior or --hu-reference (the full-scan image the planning CT was aligned onto)");
    require_input("--hu-planning-ct", a.hu_planning_ct, false);
  }
  // The data map of one --hu-reference serves every phase of a run: kept while the file
  // is unchanged (the same settings), instead of reading and sorting its voxels again.
  std::optional<exporter::HuMap> cached_map;
  std::string cache_key;
  if (calibration != "fixed" && a.prior.empty()) {
    if (!a.hu_reference.empty()) {
      require_input("--hu-reference", a.hu_reference, false);
      if (calibration == "data") {
        char k[80];
        std::snprintf(k, sizeof k, "|%.17g|%.17g", mu_water, ctx.settings.get_double("export.tissue_hu"));
        cache_key = file_stamp(a.hu_reference) + k;
        const std::lock_guard<std::mutex> lk(hu_map_cache().m);
        if (hu_map_cache().key == cache_key) cached_map = hu_map_cache().map;
      }
      if (!cached_map) {
        reference = read_volume(a.hu_reference);
        refuse_non_finite(reference, a.hu_reference);
      }
      hu_source = a.hu_reference;
    } else {
      hu_source = "first phase";
    }
  }
  const Volume& calib = !a.prior.empty() ? prior : !reference.data.empty() ? reference : vols.front();
  exporter::HuMap hu_map;
  if (calibration == "fixed") {
    hu_map = exporter::hu_map_fixed(mu_water);
  } else if (calibration == "data" && cached_map) {
    hu_map = *cached_map;
  } else if (calibration == "data") {
    hu_map = exporter::hu_map_from_data(calib, mu_water, ctx.settings.get_double("export.tissue_hu"));
    if (!cache_key.empty()) {
      const std::lock_guard<std::mutex> lk(hu_map_cache().m);
      hu_map_cache().key = cache_key;
      hu_map_cache().map = hu_map;
    }
  } else {
    const Volume ct = read_volume(a.hu_planning_ct);
    // Where ct4d align filled part of the grid from the cone-beam image, the CT's weight
    // beside it keeps those voxels out of the fit.
    const std::string weight_path = aligned_ct_weight_path(a.hu_planning_ct);
    std::error_code ec;
    std::optional<Volume> weight;
    if (fs::exists(weight_path, ec)) weight = read_volume(weight_path);
    try {
      hu_map = exporter::hu_map_from_planning_ct(calib, ct, mu_water, weight ? &*weight : nullptr);
    } catch (const InvalidArgument& e) {
      throw InputError(a.hu_planning_ct, "HU map", hu_source, e.what());
    }
    hu_source = a.hu_planning_ct + " on " + hu_source;
  }
  if (calibration == "data" && hu_map.method != "data") log_warn("export: " + exporter::describe(hu_map));
  else log_info("export: " + exporter::describe(hu_map) + " (from " + hu_source + ")");

  const fs::path staging(staged.staging());
  nlohmann::json summary;
  summary["hu_map"] = {{"method", hu_map.method},
                       {"slope_hu_mm", hu_map.slope},
                       {"intercept_hu", hu_map.intercept},
                       {"air_mu_per_mm", hu_map.air_mu},
                       {"tissue_mu_per_mm", hu_map.tissue_mu},
                       {"tissue_hu", hu_map.tissue_hu},
                       {"fixed_map_tissue_hu", hu_map.fixed_tissue_hu},
                       {"source", hu_source},
                       {"fit_voxels", hu_map.fit_voxels},
                       {"fit_rms_hu", hu_map.fit_rms_hu},
                       {"note", hu_map.note}};
  summary["study_instance_uid"] = base.study_instance_uid;
  summary["frame_of_reference_uid"] = base.frame_of_reference_uid;
  {
    std::int64_t clamped = 0;
    std::int64_t clamped_low = 0, clamped_high = 0;
    bool text_logged = false;
    auto record = [&](const exporter::CtSeriesResult& r, const std::string& what) {
      if (!text_logged && !r.text_changes.empty()) {  // the same options go into every series
        for (const auto& c : r.text_changes) log_warn("export: " + c);
        summary["text_changes"] = r.text_changes;
        text_logged = true;
      }
      clamped += r.clamped_voxels;
      clamped_low += r.clamped_low;
      clamped_high += r.clamped_high;
      summary["series"].push_back({{"folder", fs::path(r.dir).filename().string()},
                                   {"volume", what},
                                   {"series_instance_uid", r.series_instance_uid},
                                   {"images", r.files.size()},
                                   {"clamped_voxels", r.clamped_voxels},
                                   {"clamped_below", r.clamped_low},
                                   {"clamped_above", r.clamped_high}});
    };
    exporter::CtSeriesResult prior_series;
    std::vector<Volume> hu;
    for (const auto& v : vols) hu.push_back(exporter::apply_hu_map(v, hu_map));
    std::vector<exporter::PhaseSeries> ps;
    for (std::size_t k = 0; k < hu.size(); ++k)
      ps.push_back({&hu[k], labels[k].bin, phase_series_description(labels[k]), derivation(labels[k], a.phases[k])});
    const auto phases = exporter::write_phase_series(ps, staging.string(), base);
    for (std::size_t k = 0; k < phases.size(); ++k) {
      record(phases[k], a.phases[k]);
      auto& e = summary["series"].back();
      e["bin"] = labels[k].bin;
      e["bins"] = labels[k].bins;
      e["kind"] = labels[k].kind;
      e["description"] = ps[k].description;
      e["bin_usable"] = labels[k].bin_usable;
      if (!labels[k].bin_usable) e["bin_problem"] = labels[k].bin_problem;
    }
    if (!a.prior.empty()) {
      exporter::CtSeriesOptions o = base;
      o.series_description = "CT prior (full scan)";
      o.series_number = 100;
      o.derivation_description = derivation(labels.back(), a.prior);
      prior_series = exporter::write_ct_series(exporter::apply_hu_map(prior, hu_map), (staging / "prior").string(), o);
      record(prior_series, a.prior);
    }
    // Deformation fields: the MHA beside each DICOM registration object, in reg/.
    if (!dvfs.empty()) {
      fs::create_directories(staging / "reg");
      summary["registrations"] = nlohmann::json::array();
    }
    for (std::size_t f = 0; f < dvfs.size(); ++f) {
      const std::size_t k = field_phase[f];
      const std::string& file = dvfs[f].second;
      Volume g;
      const std::vector<float> xyz = read_vector_field(file, g);
      if (!spans_the_same_box(g, vols[k]))  // the phase's own grid among them
        throw InputError(file, "grid", "size/spacing/origin/direction",
                         "neither its phase " + a.phases[k] + "'s grid nor a grid over the same box (origin, far corner, direction)");
      for (std::size_t n = 0; n < xyz.size(); ++n)
        if (!std::isfinite(xyz[n]))
          throw InputError(file, "vector", std::to_string(n / 3), "not finite (voxel " + std::to_string(n / 3) + ")");
      const int bin = labels[k].bin;
      char name[32];
      std::snprintf(name, sizeof name, "REG_%02d.dcm", bin);
      exporter::RegistrationOptions ro;
      ro.identity = base;
      ro.source_frame_of_reference_uid = base.frame_of_reference_uid;  // the prior shares the export's frame
      ro.series_number = 200 + bin;
      ro.series_description = "REG prior to " + ps[k].description;
      ro.content_description = "deformation of the prior onto " + ps[k].description;
      ro.comment = "phase(x) = prior(x + D(x)), D from ct4d restore";
      if (!a.prior.empty()) {
        ro.source_series_instance_uid = prior_series.series_instance_uid;
        ro.source_sop_instance_uids = prior_series.sop_instance_uids;
      }
      ro.registered_series_instance_uid = phases[k].series_instance_uid;
      ro.registered_sop_instance_uids = phases[k].sop_instance_uids;
      const auto rr = exporter::write_deformable_registration(g, xyz, (staging / "reg" / name).string(), ro);
      char mha[32];
      std::snprintf(mha, sizeof mha, "dvf_%02d.mha", bin);
      write_vector_field((staging / "reg" / mha).string(), g, xyz);
      summary["registrations"].push_back({{"bin", bin},
                                          {"file", std::string("reg/") + name},
                                          {"mha", std::string("reg/") + mha},
                                          {"field", dvfs[f].second},
                                          {"series_instance_uid", rr.series_instance_uid},
                                          {"sop_instance_uid", rr.sop_instance_uid},
                                          {"description", ro.series_description}});
    }
    summary["patient_id"] = base.patient_id;
    summary["patient_position"] = base.patient_position;
    summary["notes"] = notes;
    summary["warnings"] = warnings;
    if (clamped > 0)
      log_warn("export: " + std::to_string(clamped) + " voxels outside the storable range were clamped (" +
               std::to_string(clamped_low) + " below -32768 HU, " + std::to_string(clamped_high) +
               " above 32767 HU; per series in export.json)");
    write_file_atomic((staging / "export.json").string(), summary.dump(2) + "\n");
    staged.commit();
  }
  for (const auto& n : notes) log_info("export: " + n);
  for (const auto& w : warnings) log_warn("export: " + w);
  log_info("export: " + std::to_string(vols.size()) + " phase series" + (a.prior.empty() ? "" : " and the prior") +
           (dvfs.empty() ? "" : ", " + std::to_string(dvfs.size()) + " deformation fields") + " -> " + a.out +
           " (study " + base.study_instance_uid + ")");
  if (send_to.empty()) return 0;
  return send_export(ctx, a.out, send_to, a.outbox);
}

}  // namespace ct4d::pipeline
