#include "volume_label.hpp"

#include <cstdlib>

#include <nlohmann/json.hpp>

#include "ct4d/core/errors.hpp"

namespace ct4d::pipeline {

namespace {

using Tags = std::map<std::string, std::string>;

/// The identity fields with their tag names.
const std::vector<std::pair<const char*, std::string PatientIdentity::*>>& identity_fields() {
  static const std::vector<std::pair<const char*, std::string PatientIdentity::*>> f = {
      {"patient_name", &PatientIdentity::patient_name},
      {"patient_id", &PatientIdentity::patient_id},
      {"patient_birth_date", &PatientIdentity::patient_birth_date},
      {"patient_sex", &PatientIdentity::patient_sex},
      {"study_instance_uid", &PatientIdentity::study_instance_uid},
      {"study_id", &PatientIdentity::study_id},
      {"study_date", &PatientIdentity::study_date},
      {"study_time", &PatientIdentity::study_time},
      {"accession_number", &PatientIdentity::accession_number},
      {"study_description", &PatientIdentity::study_description},
      {"frame_of_reference_uid", &PatientIdentity::frame_of_reference_uid}};
  return f;
}

std::string get(const Tags& t, const std::string& k) {
  const auto it = t.find(k);
  return it == t.end() ? std::string() : it->second;
}

long parse_int(const Tags& t, const std::string& k, const std::string& file) {
  const std::string v = get(t, k);
  char* end = nullptr;
  const long x = std::strtol(v.c_str(), &end, 10);
  if (v.empty() || *end) throw InputError(file, k, v, "not an integer");
  return x;
}

}  // namespace

std::map<std::string, std::string> to_tags(const VolumeLabel& l) {
  Tags t;
  auto put = [&t](const std::string& k, const std::string& v) {
    if (!v.empty()) t["ct4d_" + k] = v;
  };
  put("kind", l.kind);
  if (l.bin >= 0) {
    put("bin", std::to_string(l.bin));
    put("bins", std::to_string(l.bins));
    put("mode", l.mode);
    put("signal", l.signal);
    put("bin_usable", l.bin_usable ? "true" : "false");
    put("bin_problem", l.bin_problem);
  }
  if (l.views > 0) put("views", std::to_string(l.views));
  put("orientation", l.orientation);
  put("orientation_source", l.orientation_source);
  for (const auto& [name, field] : identity_fields()) put(name, l.identity.*field);
  return t;
}

VolumeLabel label_from_tags(const std::map<std::string, std::string>& t, const std::string& file) {
  VolumeLabel l;
  l.kind = get(t, "ct4d_kind");
  if (l.kind.empty())
    throw InputError(file, "ct4d_kind", "", "the volume carries no ct4d label (write it with ct4d fdk or ct4d restore)");
  if (l.kind != "prior" && l.kind != "fdk" && l.kind != "restored")
    throw InputError(file, "ct4d_kind", l.kind, "expected prior, fdk or restored");
  if (l.kind != "prior") {
    l.bin = static_cast<int>(parse_int(t, "ct4d_bin", file));
    l.bins = static_cast<int>(parse_int(t, "ct4d_bins", file));
    if (l.bins < 1 || l.bin < 0 || l.bin >= l.bins)
      throw InputError(file, "ct4d_bin", std::to_string(l.bin), "not a bin of " + std::to_string(l.bins));
    l.mode = get(t, "ct4d_mode");
    if (l.mode != "phase" && l.mode != "amplitude") throw InputError(file, "ct4d_mode", l.mode, "expected phase or amplitude");
    l.signal = get(t, "ct4d_signal");
    const std::string u = get(t, "ct4d_bin_usable");
    if (u != "true" && u != "false") throw InputError(file, "ct4d_bin_usable", u, "expected true or false");
    l.bin_usable = u == "true";
    l.bin_problem = get(t, "ct4d_bin_problem");
  }
  if (t.count("ct4d_views")) l.views = parse_int(t, "ct4d_views", file);
  l.orientation = get(t, "ct4d_orientation");
  l.orientation_source = get(t, "ct4d_orientation_source");
  for (const auto& [name, field] : identity_fields()) l.identity.*field = get(t, std::string("ct4d_") + name);
  return l;
}

PatientIdentity identity_from_manifest_json(const std::string& text) {
  PatientIdentity id;
  const auto j = nlohmann::json::parse(text);
  if (!j.is_object() || !j.contains("identity") || !j["identity"].is_object()) return id;
  const auto& o = j["identity"];
  for (const auto& [name, field] : identity_fields())
    if (o.contains(name) && o[name].is_string()) id.*field = o[name].get<std::string>();
  return id;
}

CtPhase ct_phase_from_tags(const std::map<std::string, std::string>& t, const std::string& file) {
  CtPhase p;
  p.bin = static_cast<int>(parse_int(t, "ct4d_bin", file));
  p.bins = static_cast<int>(parse_int(t, "ct4d_bins", file));
  if (p.bins < 1 || p.bin < 0 || p.bin >= p.bins)
    throw InputError(file, "ct4d_bin", std::to_string(p.bin), "not a bin of " + std::to_string(p.bins));
  return p;
}

PriorKind prior_kind_from_tags(const std::map<std::string, std::string>& t, const std::string& file) {
  PriorKind k;
  const auto it = t.find("ct4d_kind");
  if (it != t.end()) k.kind = it->second;
  if (k.kind == "planning-4dct") k.phase = ct_phase_from_tags(t, file);
  return k;
}

std::string prior_description(const std::string& kind, const CtPhase& phase) {
  if (kind == "planning-ct") return "planning CT (rigidly aligned onto the full-scan FDK)";
  if (kind == "planning-4dct") {
    VolumeLabel l;
    l.bin = phase.bin;
    l.bins = phase.bins;
    l.mode = "phase";
    const std::string which = phase.bins > 0
                                  ? "phase bin " + std::to_string(phase.bin) + " of " + std::to_string(phase.bins) +
                                        " (" + phase_series_description(l) + ") of the "
                                  : "a phase of the ";
    return which + "planning 4D-CT (rigidly aligned onto the full-scan FDK)";
  }
  if (kind == "prior") return "full-scan prior";
  if (kind == "prior-mc") return "motion-compensated full-scan prior";
  return "prior";
}

std::string phase_series_description(const VolumeLabel& l) {
  std::string d;
  if (l.mode == "amplitude") {
    const int h = l.bins / 2;
    const bool inhale = l.bin >= h;
    const int level = inhale ? l.bin - h : h - 1 - l.bin;
    d = std::string("CT ") + (inhale ? "IN " : "EX ") + std::to_string(100 * level / h) + "-" +
        std::to_string(100 * (level + 1) / h) + "%";
  } else {
    d = "CT " + std::to_string(100 * l.bin / l.bins) + "%";
  }
  if (l.kind == "fdk") d += " FDK";
  return d;
}

}  // namespace ct4d::pipeline
