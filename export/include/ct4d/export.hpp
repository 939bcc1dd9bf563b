#pragma once
/// @file export.hpp
/// The export stage: DICOM CT series (CT Image Storage) from volumes in HU, through
/// DCMTK. A series is written into a temporary folder beside the target and renamed
/// into place when complete, so no reader ever sees half a series.

#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "ct4d/core/volume.hpp"

namespace ct4d::exporter {

/// A new globally unique DICOM UID under `root` (digits and dots, at most 32 characters):
/// ROOT.RANDOM.MICROSECONDS+COUNTER; an empty root: DCMTK's generator under its own root.
std::string new_uid(const std::string& root = "");

/// Checks a UID root (export.uid_root): empty, or digits and dots without empty
/// components or leading zeros, at most 32 characters. Throws InvalidArgument naming the value.
void check_uid_root(const std::string& root);

/// A VOI window preset (Window Center / Width with its explanation), HU.
struct WindowPreset {
  double center_hu = 40, width_hu = 400;
  std::string name;  ///< Window Center & Width Explanation, e.g. "SOFT TISSUE"
};

/// Converts attenuation (1/mm) to HU: HU = 1000 (mu - mu_water) / mu_water.
Volume hu_from_mu(const Volume& mu, double mu_water_per_mm);

/// What goes into every image of a CT series besides the pixels and the geometry.
struct CtSeriesOptions {
  std::string study_instance_uid;        ///< required: the caller's study
  std::string frame_of_reference_uid;    ///< required: the caller's frame of reference
  std::string series_instance_uid;       ///< empty: a new UID
  std::string patient_name = "PHANTOM^CT4D";
  std::string patient_id = "CT4D-PHANTOM";
  std::string patient_birth_date;        ///< YYYYMMDD; empty: unknown
  std::string patient_sex = "O";         ///< M, F, O; empty: unknown
  std::string accession_number;
  std::string study_description;         ///< empty: none
  std::string study_id = "1";
  std::string study_date = "20260101";   ///< YYYYMMDD
  std::string study_time = "100000";     ///< HHMMSS
  std::string series_description;        ///< e.g. "CT 30%"; empty: none
  int series_number = 1;
  std::string patient_position = "HFS";
  std::string body_part_examined = "CHEST";
  std::string manufacturer = "ct4d";
  std::string manufacturer_model = "ct4d 4D CBCT";  ///< Manufacturer's Model Name
  std::string software_versions;                    ///< Software Versions; empty: not written
  /// Derivation Description (0008,2111): the method and its settings (at most 1024
  /// characters; longer is an InvalidArgument). Empty: not written.
  std::string derivation_description;
  std::string image_type = "DERIVED\\SECONDARY\\AXIAL";
  double kvp = 120;
  /// VOI windows written as multi-valued Window Center / Width (the first is the default).
  std::vector<WindowPreset> windows = {{40, 400, "SOFT TISSUE"}, {-600, 1500, "LUNG"}, {400, 1800, "BONE"}};
  /// UID root of the series' and instances' new UIDs (see new_uid).
  std::string uid_root;
  /// Stored value (signed 16 bit) = round((HU - intercept) / slope), clamped to
  /// -32768..32767 and counted in CtSeriesResult::clamped_voxels.
  double rescale_slope = 1.0, rescale_intercept = 0.0;
  double slice_thickness_mm = 0;         ///< 0: the slice spacing
  /// Acquisition Time per slice (s since midnight of study_date); empty: not written.
  std::vector<double> acquisition_time_s;
  int instance_number_start = 1;
  int acquisition_number = 1;
  std::string file_prefix = "CT";        ///< files PREFIX_NNNNN.dcm
};

/// What was written.
struct CtSeriesResult {
  std::string dir;
  std::string series_instance_uid;
  std::vector<std::string> files;  ///< full paths, in slice order
  std::vector<std::string> sop_instance_uids;  ///< of each file, in the same order
  std::int64_t clamped_voxels = 0; ///< HU outside the storable range
  std::int64_t clamped_low = 0, clamped_high = 0;  ///< of those, below and above it
  /// Text values made valid for their DICOM VR (too long, a backslash, control
  /// characters...), in words naming the field: the caller logs them.
  std::vector<std::string> text_changes;
  std::string character_set;       ///< Specific Character Set written (ISO_IR 192 for non-ASCII text)
};

/// Writes several volumes (slabs) as one series: each slice of each volume one CT
/// image; instance numbers run on across slabs. Used for cine CT where every couch
/// position and time is one slab. Call add() any number of times, then commit().
/// Nothing is visible at `out_dir` until commit() renames the staging folder.
class CtSeriesWriter {
 public:
  /// `out_dir` must not exist (or be an empty folder). Throws InvalidArgument on bad
  /// options (missing UIDs) and Error on I/O failure.
  CtSeriesWriter(std::string out_dir, CtSeriesOptions opt);
  ~CtSeriesWriter();  ///< removes the staging folder when commit() was not reached
  CtSeriesWriter(const CtSeriesWriter&) = delete;
  CtSeriesWriter& operator=(const CtSeriesWriter&) = delete;
  /// Adds every slice (index k) of `hu` (values in HU). `acquisition_time_s` per slice
  /// overrides the options' list when not empty.
  void add(const Volume& hu, const std::vector<double>& acquisition_time_s = {});
  /// Renames the staging folder to out_dir and returns what was written.
  CtSeriesResult commit();

 private:
  std::string out_dir_, staging_;
  std::vector<std::string> unsynced_;  ///< written, size checked, fsynced at commit()
  CtSeriesOptions opt_;
  CtSeriesResult result_;
  int next_instance_ = 1;
  bool committed_ = false;
};

/// One volume in HU as one CT series in `out_dir` (see CtSeriesWriter).
CtSeriesResult write_ct_series(const Volume& hu, const std::string& out_dir, const CtSeriesOptions& opt);

/// One phase of a 4D CT: its volume in HU, the breathing bin sorting gave it and the
/// Series Description that says what it is ("CT 30%", "CT 30% FDK").
struct PhaseSeries {
  const Volume* hu = nullptr;
  int bin = -1;              ///< 0..99, from the data (the volume's label), never from an order
  std::string description;
  std::string derivation_description;  ///< empty: the base options'
};

/// A 4D CT: one series per phase (the phase in the Series Description only: the CT Image
/// IOD has no respiratory attribute; Nominal Percentage of Respiratory Phase (0020,9245)
/// belongs to the enhanced IODs and dciodvfy flags it in a CT Image), all in the study and frame of reference of `base`,
/// each in out_root/phase_NN (NN = its bin) with its description, a new Series Instance
/// UID and series number base.series_number + bin. Two phases of one bin are an
/// InvalidArgument. Each series appears complete or not at all.
std::vector<CtSeriesResult> write_phase_series(const std::vector<PhaseSeries>& phases, const std::string& out_root,
                                               const CtSeriesOptions& base);

/// A deformation field as a DICOM Deformable Spatial Registration object (modality REG,
/// 1.2.840.10008.5.1.4.1.1.66.3, PS3.3 A.39.2). The registered frame of reference is the
/// phase's (`identity.frame_of_reference_uid`); the source is the prior's. The field D is
/// restore's: the phase at x is the prior at x + D(x), which is exactly PS3.3 C.20.3.1.1's
/// source coordinate = registered coordinate + deformation (pre and post matrices the
/// identity). Vectors in patient LPS mm on `grid` (voxel centres), (dx, dy, dz) per voxel,
/// x fastest.
struct RegistrationOptions {
  CtSeriesOptions identity;                   ///< patient, study, frame of reference, equipment, UID root
  std::string source_frame_of_reference_uid;  ///< the prior's
  std::string series_description = "REG prior to phase";
  int series_number = 200;
  std::string content_label = "CT4D_DVF";     ///< CS: upper case, digits, '_' (16 characters at most)
  std::string content_description;            ///< e.g. "prior -> CT 30%"
  std::string comment;                        ///< Frame of Reference Transformation Comment
  /// The source images (the prior's CT series), referenced in the object; may be empty.
  std::string source_series_instance_uid;
  std::vector<std::string> source_sop_instance_uids;
  /// The registered images (the phase's CT series), referenced in the object; may be empty.
  std::string registered_series_instance_uid;
  std::vector<std::string> registered_sop_instance_uids;
};

/// What write_deformable_registration wrote.
struct RegistrationResult {
  std::string file, series_instance_uid, sop_instance_uid;
};

/// Writes one registration object to `path` (temporary name, then renamed). Throws
/// InvalidArgument when `dvf_xyz` does not hold 3 finite values per point of `grid` (the
/// field's own grid: geometry only, its voxel data unused) or
/// the grid's direction is not orthonormal, OutputError on a failed write.
RegistrationResult write_deformable_registration(const Volume& grid, const std::vector<float>& dvf_xyz,
                                                 const std::string& path, const RegistrationOptions& opt);

// --- C-STORE delivery ------------------------------------------------------------------

/// A DICOM node that takes C-STORE.
struct DicomNode {
  std::string name;      ///< the configured name (send.nodes), used on the command line
  std::string ae_title;  ///< its (called) AE title
  std::string host;
  int port = 104;
  bool tls = false;      ///< DICOM over TLS (the node's address ends in /tls)
};

/// Parses send.nodes: comma-separated NAME=AETITLE@HOST:PORT[/tls]. Throws InvalidArgument
/// naming the entry that is malformed (AE title 1..16 characters without a backslash,
/// port 1..65535, names unique).
std::vector<DicomNode> parse_nodes(const std::string& spec);

/// How an association is made and how often it is tried.
struct SendOptions {
  std::string calling_aet = "CT4D";
  double connect_timeout_s = 10;  ///< TCP connect and association negotiation
  double dimse_timeout_s = 30;    ///< wait for each C-STORE response
  int retries = 3;                ///< attempts after the first, within one deliver()
  double backoff_s = 1;           ///< wait before the first retry, doubled for each further one
  int associations = 1;           ///< series sent at once, each on its own association
  /// TLS nodes: the certificates (PEM) that may sign the node's certificate (required for
  /// a TLS node; the node's certificate is verified against them), and our certificate
  /// and private key (PEM) where the node asks for one (both empty: none).
  std::string tls_ca_file, tls_cert_file, tls_key_file;
};

/// One series queued for one node, as the outbox holds it.
struct OutboxJob {
  std::string id;                   ///< folder name under OUTBOX/pending (or delivered)
  DicomNode node;
  std::string series_instance_uid, description, source;  ///< source: the folder it was queued from
  std::string queued_at, last_attempt_at, delivered_at;  ///< UTC, ISO 8601
  int instances = 0, accepted = 0;  ///< accepted: instances the node answered with success (or warning)
  int attempts = 0;
  std::string last_error;           ///< why the last attempt did not deliver it; empty: none
  bool delivered = false;
};

/// What one deliver() did.
struct DeliveryReport {
  std::vector<OutboxJob> delivered;  ///< now delivered (moved to OUTBOX/delivered)
  std::vector<OutboxJob> queued;     ///< still pending after every attempt, with the reason
};

/// The outbox: a folder that keeps every series not yet delivered, on disk, until a node
/// accepted every instance of it; never drops one.
///   OUTBOX/pending/JOB/job.json + the instance files (hard links, else copies)
///   OUTBOX/delivered/JOB/job.json (the record only)
///   OUTBOX/journal.jsonl  one JSON line per event: queued, attempt, delivered, failed
/// An instance already accepted is not sent again on a retry. One process at a time
/// sends from an outbox (a lock file); a second one is an Error naming it.
class Outbox {
 public:
  /// Opens (creates when missing) the outbox. `exclusive`: takes the lock (enqueue and
  /// deliver need it); without it the outbox is only read (pending(), delivered()).
  explicit Outbox(std::string dir, bool exclusive = true);
  ~Outbox();
  Outbox(const Outbox&) = delete;
  Outbox& operator=(const Outbox&) = delete;
  const std::string& dir() const { return dir_; }
  /// Queues one series (its DICOM files) for one node; returns the job. The files are
  /// checked (readable DICOM with SOP Class and Instance UIDs, one series) before
  /// anything is queued.
  OutboxJob enqueue(const DicomNode& node, const std::vector<std::string>& files, const std::string& description,
                    const std::string& source);
  std::vector<OutboxJob> pending() const;
  std::vector<OutboxJob> delivered() const;
  /// Tries every pending job (only those of `jobs` when not empty), each with up to
  /// 1 + retries associations and backoff in between. A series is delivered only when
  /// every instance was accepted. `progress` (may be empty) gets one line per event.
  /// A job whose node name is among `nodes` goes to that node's address as given there
  /// (the configuration now, so a corrected AE title, host or port applies to a retry);
  /// else to the address it was queued with.
  DeliveryReport deliver(const SendOptions& opt, const std::vector<std::string>& jobs = {},
                         const std::function<void(const std::string&)>& progress = {},
                         const std::vector<DicomNode>& nodes = {});

 private:
  void require_lock() const;
  std::string dir_;
  int lock_fd_ = -1;
};

/// Voxels that are NaN or infinite: how many, and the index (i, j, k) of the first in
/// memory order. The series writer refuses a volume with any.
struct NonFinite {
  std::int64_t count = 0;
  std::array<std::int64_t, 3> first{};
};
NonFinite find_non_finite(const Volume& v);

}  // namespace ct4d::exporter
