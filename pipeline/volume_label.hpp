#pragma once
/// @file volume_label.hpp
/// What a volume written by ct4d is, recorded in the volume's own header (image tags,
/// see ct4d/image_io.hpp) by the stage that writes it and read by the stages after it.
/// `ct4d fdk` writes it (kind "prior" for the full scan, "fdk" for one bin), `ct4d
/// restore` keeps the label of the phase it restores with kind "restored", and `ct4d
/// export` names each series from it: never from file names or argument order.

#include <cstdint>
#include <map>
#include <string>
#include <vector>

namespace ct4d::pipeline {

/// Patient, study and frame of reference of the ingested planning CT, and the
/// patient's orientation on the couch, as the ingest manifest carries them.
struct PatientIdentity {
  std::string patient_name, patient_id, patient_birth_date, patient_sex;
  std::string study_instance_uid, study_id, study_date, study_time, accession_number, study_description;
  std::string frame_of_reference_uid;
  /// Patient ID, Study Instance UID and Frame of Reference UID are all known.
  bool complete() const { return !patient_id.empty() && !study_instance_uid.empty() && !frame_of_reference_uid.empty(); }
};

/// The label of one volume.
struct VolumeLabel {
  std::string kind;        ///< "prior" (full-scan FDK), "fdk" (FDK of one bin) or "restored"
  int bin = -1;            ///< breathing bin 0..bins-1 as sorting numbered it; -1 for a prior
  int bins = 0;            ///< bins of the sorting (0 for a prior)
  std::string mode;        ///< sorting mode: "phase" or "amplitude" (empty for a prior)
  std::string signal;      ///< the breathing signal that sorted (empty for a prior)
  bool bin_usable = true;  ///< sorting's verdict on the bin
  std::string bin_problem; ///< why sorting marked it not usable
  std::int64_t views = 0;  ///< projections reconstructed
  std::string orientation;         ///< HFS, FFS, HFP or FFP
  std::string orientation_source;  ///< where the orientation came from
  PatientIdentity identity;        ///< empty fields when the ingest had no planning CT
};

/// The label as image tags (keys "ct4d_*"; empty fields left out).
std::map<std::string, std::string> to_tags(const VolumeLabel& l);
/// The label from image tags. Throws InputError naming `file` when the kind is missing
/// or not one of prior, fdk, restored, or a phase volume has no valid bin.
VolumeLabel label_from_tags(const std::map<std::string, std::string>& tags, const std::string& file);

/// Identity from the "identity" object of an ingest manifest (manifest.json, key
/// "ingest"), given as JSON text; empty when absent.
PatientIdentity identity_from_manifest_json(const std::string& ingest_object_json);

/// The phase bin of a planning 4D-CT that a volume carries: ct4d sort --cine labels its
/// phase volumes kind "cine-phase" with ct4d_bin and ct4d_bins, ct4d align keeps them on
/// the aligned volume (kind "planning-4dct"). Throws InputError naming `file` and the tag
/// when either is missing or the bin is not one of the bins.
struct CtPhase {
  int bin = -1;  ///< 0..bins-1, numbered as the CBCT's bins (phase 0 at end inhale)
  int bins = 0;
};
CtPhase ct_phase_from_tags(const std::map<std::string, std::string>& tags, const std::string& file);

/// What a restore's prior is, from its tags: its ct4d_kind (empty for a volume of another
/// origin) and, for planning-4dct, the 4D-CT's bin (ct_phase_from_tags; else bins 0).
struct PriorKind {
  std::string kind;
  CtPhase phase;
};
PriorKind prior_kind_from_tags(const std::map<std::string, std::string>& tags, const std::string& file);

/// A restore's prior in words (a series' Derivation Description, the run's report), from
/// the prior's kind (its ct4d_kind: prior, prior-mc, planning-ct, planning-4dct; anything
/// else is "prior") and, for planning-4dct, the 4D-CT's bin: "phase bin 5 of 10 (CT 50%)
/// of the planning 4D-CT (rigidly aligned onto the full-scan FDK)".
std::string prior_description(const std::string& kind, const CtPhase& phase = {});

/// The Series Description of a phase volume: phase mode "CT 30%" for bin 3 of 10
/// (100 bin / bins, rounded down); amplitude mode the bin's amplitude range, "CT EX
/// 80-100%" for bin 0 of 10 (exhale bins 0..N/2-1 from high to low amplitude, then
/// inhale bins from low to high: "CT IN 0-20%" for bin 5 of 10);
/// " FDK" appended for kind fdk, nothing for a restored phase.
std::string phase_series_description(const VolumeLabel& l);

}  // namespace ct4d::pipeline
