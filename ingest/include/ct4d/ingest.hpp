#pragma once
/// @file ingest.hpp
/// The ingest stage: reads what the clinic's machines write (Varian HND/HNC/XIM, DICOM
/// RT Image and XA/DX-style projections, OBI/TrueBeam acquisition XML, RPM VXP/DAT
/// breathing traces, DICOM CT series) and turns it into the project's types. Every
/// reader checks each length against the file before it reads and refuses broken input
/// with an InputError naming the file, the field and the value.
///
/// Conventions produced here (proved by tests/ingest):
/// - angles: ViewGeometry::gantry_angle_rad = HND dCTProjectionAngle (= dGantryRtn - 90
///   degrees), XIM 180 - KVSourceRtn (degrees); the RTK/IEC gantry angle of the kV
///   source, the same as RTK's Varian OBI and ProBeam readers.
/// - rows: ProjectionStack row j increases toward patient superior (+Yf). Varian files
///   store row 0 at the top (superior), so rows are flipped at ingest.
/// - columns: kept in file order (column i at u = origin_u + i*spacing_u), as RTK's HND
///   reader does.
/// - DICOM RT Image: Gantry Angle is the imaging source's IEC angle (plus
///   IngestOptions::dicom_angle_offset_deg); row 0 is the top of the receptor (+Y_r,
///   superior at gantry 0 for a head-first patient), flipped like Varian rows; columns
///   along +X_r; RT Image Position (first pixel's centre) gives the receptor's shift as
///   projection_offset_x_mm (X_r) and projection_offset_y_mm (Y_r). A receptor rotated in
///   its plane, a pitched gantry or a non-NORMAL RT Image Plane is refused.
/// - half fan: projection_offset_x_mm = CalibratedDetectorOffsetX + DetectorPosLat (mm,
///   acquisition XML) or 10 * dIDUPosLat (cm in the HND header) when no XML is given;
///   XIM: 10 * KVDetectorLat (x) and -10 * KVDetectorLng (y, rows flipped) per view.

#include <array>
#include <cmath>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "ct4d/core.hpp"

namespace ct4d::ingest {

/// Varian's "not available" marker in HND/HNC headers.
constexpr double kVarianNotAvailable = 99999999.0;

// ---------------------------------------------------------------------------------
// RPM breathing traces
// ---------------------------------------------------------------------------------

/// One phase mark of an RPM trace (`Z` near phase 0, `P` near phase pi).
struct RpmMark {
  std::size_t sample = 0;  ///< index into the trace samples
  double time_s = 0;       ///< RPM clock (s)
  char kind = 'Z';         ///< 'Z' or 'P'
};

/// A run of samples with ttlin low: the imager's x-ray window.
struct XrayWindow {
  std::size_t first_sample = 0, last_sample = 0;  ///< inclusive
  double start_s = 0, end_s = 0;                  ///< RPM clock (s): first and last low sample
};

/// A Varian RPM trace (VXP 1.5/1.6 or DAT 1.4) as read, every sample kept.
struct RpmTrace {
  std::string file;
  std::string format;        ///< "VXP" or "DAT"
  std::string version;       ///< "1.5", "1.6", "1.4"
  std::string patient_id;
  std::string date;          ///< as written (VXP: MM-DD-YYYY)
  double samples_per_second = 0;
  double scale_factor = 1;   ///< VXP Scale_factor (amplitude cm * scale = mm); 10 if absent
  double total_study_time_s = 0;
  std::vector<std::string> columns;  ///< the data layout, in file order

  /// signal.time_s: RPM clock in s (timestamp ms / 1000, no clock time);
  /// signal.value: amplitude in mm (cm * scale_factor); signal.device_phase: radians;
  /// signal.flags: kSignalTrackingLost (validflag -1), kSignalIrregular (-2 or other < 0).
  BreathingSignal signal;
  std::vector<double> amplitude_cm;   ///< as written
  std::vector<int> validflag;         ///< as written
  std::vector<int> ttlin;             ///< empty when the format has none
  std::vector<int> ttlout;            ///< empty when absent (VXP 1.5)
  std::vector<RpmMark> marks;
  std::vector<XrayWindow> xray_windows;  ///< every ttlin-low run, in time order
  std::size_t invalid_samples = 0;       ///< samples with validflag < 0
  // DAT 1.4 header
  bool phase_gating = false;          ///< DAT `#TRUE#`
  std::string reference_position;     ///< DAT line 3, as written
  std::string gate_window;            ///< DAT gate window line, as written

  /// The longest x-ray window, or nullopt.
  std::optional<XrayWindow> main_xray_window() const;
};

/// Parses VXP text (1.5 or 1.6; CRLF or LF). `source` names the file in errors.
RpmTrace parse_vxp(const std::string& text, const std::string& source);
/// Parses DAT 1.4 text.
RpmTrace parse_dat(const std::string& text, const std::string& source);
/// Reads a VXP or DAT file (chosen by content, not by name).
RpmTrace read_rpm(const std::string& path);

/// How the trace clock was aligned with the projections' scan clock.
struct TraceSync {
  std::string method;            ///< "xray-window" or "offset"
  double offset_s = 0;           ///< trace_time = view_time + offset_s
  std::vector<double> view_trace_time_s;  ///< per view, on the trace clock
};

/// Aligns the trace with views whose times are scan-relative (first exposure near 0):
/// through the configured offset when given, else the trace's main x-ray window (view
/// time 0 = window start). Throws InputError (file = trace file, field "coverage")
/// when a view falls outside the trace, or when no window exists and no offset is given.
TraceSync sync_trace(const RpmTrace& trace, const std::vector<double>& view_time_s,
                     std::optional<double> offset_s = std::nullopt);

/// Writes the trace as CSV (time_s,amplitude_mm,phase_rad,validflag,ttlin,mark), to a
/// temporary name, then renamed.
void write_trace_csv(const std::string& path, const RpmTrace& trace);

// ---------------------------------------------------------------------------------
// Projection files
// ---------------------------------------------------------------------------------

/// Varian HND/HNC header (1024 / 512 bytes, little-endian). Strings may hold junk.
struct HndHeader {
  std::string file_type, checksum_spec, creation_date, creation_time, patient_id, series_id,
      slice_id, modality, image_type;
  std::uint32_t file_length = 0, checksum = 0, patient_ser = 0, series_ser = 0, slice_ser = 0;
  std::uint32_t size_x = 0, size_y = 0, window = 0, level = 0, pixel_offset = 0;
  double slice_z_pos = 0, gantry_rtn = 0, sad = 0, sfd = 0, coll_x1 = 0, coll_x2 = 0,
         coll_y1 = 0, coll_y2 = 0, coll_rtn = 0, field_x = 0, field_y = 0, blade_x1 = 0,
         blade_x2 = 0, blade_y1 = 0, blade_y2 = 0, idu_pos_lng = 0, idu_pos_lat = 0,
         idu_pos_vrt = 0, idu_pos_rtn = 0, patient_support_angle = 0,
         table_top_eccentric_angle = 0, couch_vrt = 0, couch_lng = 0, couch_lat = 0,
         idu_resolution_x = 0, idu_resolution_y = 0, image_resolution_x = 0,
         image_resolution_y = 0, energy = 0, dose_rate = 0, xray_kv = 0, xray_ma = 0,
         meterset_exposure = 0, acq_adjustment = 0, ct_projection_angle = 0,
         ct_norm_chamber = 0, gating_time_tag = 0, gating_4d_info_x = 0, gating_4d_info_y = 0,
         gating_4d_info_z = 0, gating_4d_info_time = 0;
};

/// One XIM property.
struct XimProperty {
  std::string name;
  int type = 0;                  ///< 0 int32, 1 double, 2 string, 4 double array, 5 int32 array
  double number = 0;             ///< types 0 and 1
  std::string text;              ///< type 2
  std::vector<double> numbers;   ///< types 4 and 5
};

/// A projection image as read, before any correction. Pixels are row-major in FILE
/// order (row 0 first as stored). Metadata in mm / degrees as the file gives them
/// converted to mm; NaN where the file has no value.
struct RawProjection {
  std::string file;
  std::string format;            ///< "HND", "HNC", "XIM", "DICOM"
  std::int64_t width = 0, height = 0;
  std::vector<float> pixels;     ///< intensity, width*height
  double gantry_deg = NAN;       ///< vendor gantry angle (IEC, degrees)
  double rtk_angle_deg = NAN;    ///< RTK/IEC gantry angle of the kV source (degrees)
  double sad_mm = NAN;           ///< source to isocentre
  double sdd_mm = NAN;           ///< source to detector
  double pixel_u_mm = NAN, pixel_v_mm = NAN;  ///< at the detector
  double detector_lat_mm = NAN;  ///< lateral detector shift (half fan)
  double detector_lng_mm = NAN;
  double norm_chamber = NAN;
  double kv = NAN, ma = NAN;
  double time_s = NAN;           ///< exposure time (HND gating tag, DICOM acquisition time; s)
  bool empty_frame = false;      ///< XIM frame with width or height 0
  /// Every header field as text, in file order (for `ct4d info`).
  std::vector<std::pair<std::string, std::string>> header;
};

/// Parses the HND/HNC header of `bytes`.
HndHeader parse_hnd_header(const std::uint8_t* bytes, std::size_t size, const std::string& source);
/// Decodes Varian's compressed stream (HND pixels after the 1024-byte header, XIM with
/// its table/stream sizes) into width*height uint32 values, bit-exact. Every read is
/// checked against `size`; `consumed` receives the bytes used.
std::vector<std::uint32_t> decode_hnd_pixels(const std::uint8_t* bytes, std::size_t size,
                                             std::uint32_t width, std::uint32_t height,
                                             const std::string& source, std::size_t* consumed = nullptr);
RawProjection parse_hnd(const std::uint8_t* bytes, std::size_t size, const std::string& source);
RawProjection parse_hnc(const std::uint8_t* bytes, std::size_t size, const std::string& source);
RawProjection parse_xim(const std::uint8_t* bytes, std::size_t size, const std::string& source,
                        std::vector<XimProperty>* properties = nullptr);
/// DICOM RT Image or XA/DX-style projection (DCMTK).
RawProjection parse_dicom_projection(const std::uint8_t* bytes, std::size_t size, const std::string& source);
/// Reads a projection file of any supported format (by content).
RawProjection read_projection(const std::string& path);

// ---------------------------------------------------------------------------------
// Acquisition XML
// ---------------------------------------------------------------------------------

/// Geometry from OBI ProjectionInfo.xml / acqui.xml or TrueBeam Scan.xml (mm).
struct AcquisitionInfo {
  std::string file;
  std::string kind;                 ///< "OBI" or "TrueBeam"
  double sad_mm = NAN, sdd_mm = NAN;
  double offset_x_mm = 0, offset_y_mm = 0;  ///< projection offsets, half fan included
  std::string fan_type;             ///< as written ("HalfFan", "FullFan", ...)
  bool half_fan = false;
  double start_angle_deg = NAN, stop_angle_deg = NAN;
  std::int64_t number_of_projections = 0;  ///< NumberOfProjections (0: not given)
  double imager_res_x_mm = NAN, imager_res_y_mm = NAN;
  std::int64_t imager_size_x = 0, imager_size_y = 0;
};
AcquisitionInfo parse_acquisition_xml(const std::string& text, const std::string& source);
AcquisitionInfo read_acquisition_xml(const std::string& path);

// ---------------------------------------------------------------------------------
// Intensity to line integrals
// ---------------------------------------------------------------------------------

/// How raw intensities become line integrals ln((I0 - dark) / (I - dark)).
struct IntensityOptions {
  double dark = 0;                  ///< dark level (counts)
  std::vector<float> flood;         ///< air/flood image (file order, same size), empty = none
  double flood_norm_chamber = NAN;  ///< norm chamber of the flood image
  double i0 = NAN;                  ///< configured I0 (counts); NaN = estimate per view
  double i0_percentile = 99.5;      ///< percentile of a view taken as its unattenuated level
  bool use_norm_chamber = true;     ///< scale a configured or flood I0 by norm_chamber / reference
                                    ///< (an I0 estimated from the view already follows the tube)
  double saturation = NAN;          ///< counts at or above are saturated; NaN = none
  int binning = 1;                  ///< 1 or 2 (2x2 average of intensities before the log;
                                    ///< an odd last row or column is dropped)
};

/// What happened to one view.
struct ViewCorrection {
  double i0 = 0;                    ///< I0 used (counts, before subtracting dark)
  double norm_factor = 1;           ///< norm chamber scale applied to I0
  std::int64_t dead = 0;            ///< pixels exactly 0 (with dark > 0: <= dark counted below)
  std::int64_t saturated = 0;
  std::int64_t non_finite = 0;
  std::int64_t below_dark = 0;      ///< I <= dark
  std::int64_t repaired = 0;        ///< total replaced from neighbours
  std::int64_t negative = 0;        ///< line integrals below -0.05 (I more than 5% above I0)
  std::int64_t pixels = 0;          ///< pixels of the view before binning
};

/// Above this fraction of repaired pixels over the scan, the manifest warns.
inline constexpr double kRepairedWarnFraction = 0.01;
/// Above this fraction of repaired pixels over the scan (or for any view whose every
/// pixel is repaired), or of negative line integrals with a configured I0, ingest is an
/// error naming the setting (ingest.dark, ingest.saturation, ingest.i0) or the file.
inline constexpr double kRepairedErrorFraction = 0.5;

/// Converts one view (width x height, file order) into line integrals, rows flipped
/// (output row j = file row height-1-j) and optionally binned. `norm_chamber` NaN = none,
/// `norm_reference` the value I0 refers to. out has (width/b)*(height/b) floats. Never
/// writes NaN or Inf.
ViewCorrection to_line_integrals(const float* pixels, std::int64_t width, std::int64_t height,
                                 const IntensityOptions& opt, double norm_chamber,
                                 double norm_reference, float* out);

// ---------------------------------------------------------------------------------
// Acquisition folders and the whole ingest
// ---------------------------------------------------------------------------------

/// One file of an acquisition folder.
struct ManifestEntry {
  std::string path;        ///< relative to the folder
  std::uint64_t size = 0;  ///< bytes
  std::string sha256;      ///< lowercase hex
  std::string role;        ///< projection, acquisition-xml, trace, planning-ct, air-scan, other
  std::string format;      ///< HND, HNC, XIM, DICOM, VXP, DAT, XML, ...
};

/// What an acquisition folder holds and lacks.
struct Manifest {
  std::string root;
  std::vector<ManifestEntry> files;
  std::vector<std::string> found;     ///< short statements ("680 HND projections")
  std::vector<std::string> missing;   ///< what an ingest would want and did not find
  std::vector<std::string> warnings;
  std::string to_json() const;
};

/// Lists and classifies a folder (recursively), with SHA-256 of every file.
Manifest discover_acquisition(const std::string& dir);

/// SHA-256 of bytes / of a file, lowercase hex.
std::string sha256_hex(const std::uint8_t* data, std::size_t size);
std::string sha256_file(const std::string& path);
/// A content hash for caches and run records (change detection of the work folder's
/// files, not provenance): XXH3-128 (Debian's xxhash), "xxh128:" + its hex for a file of
/// at most `chunk` bytes; a larger one "xxh128-tree:" + the XXH3-128 of its size and of
/// each `chunk`-byte piece, the pieces hashed on all CPU threads. It reads at memory speed
/// where one SHA-256 stream read about 180 MB/s (a 512x512x200 run writes gigabytes of
/// results). Provenance (the acquisition manifest) uses sha256_file.
std::string content_hash_file(const std::string& path, std::size_t chunk = std::size_t(16) << 20);

/// Options of a full ingest.
struct IngestOptions {
  IntensityOptions intensity;
  PatientOrientation orientation = PatientOrientation::HFS;
  std::optional<double> trace_offset_s;  ///< trace_time = view_time + offset
  bool require_trace = false;
  /// Added to every DICOM projection's angle (ingest.dicom_angle_offset_deg): 0 where
  /// the file states the imaging source's angle, as the RT Image geometry does.
  double dicom_angle_offset_deg = 0;
  ProgressFn progress;
};

/// Result of ingesting an acquisition.
struct IngestResult {
  ProjectionStack stack;                   ///< line integrals, geometry, scan-relative time
  std::vector<ViewCorrection> corrections; ///< per view
  std::vector<std::string> view_files;     ///< per view
  std::vector<double> gating_time_tag_s;   ///< per view, as in the headers (NaN if none)
  std::optional<AcquisitionInfo> acquisition;
  std::optional<RpmTrace> trace;
  std::optional<TraceSync> sync;
  Manifest manifest;
  std::int64_t skipped_empty_frames = 0;
};

/// Builds the stack from projection files (sorted by angle order of acquisition:
/// the order given). Geometry from `acq` when given, else from the headers.
IngestResult ingest_projections(const std::vector<std::string>& files, const IngestOptions& opt,
                                const AcquisitionInfo* acq = nullptr);
/// Discovers the folder, reads projections, XML, trace and air scans (files whose path
/// holds "air", "flood" or "calibration": their mean is the flood image); checks
/// sizes, angles, times and the trace's coverage of the scan.
IngestResult ingest_acquisition(const std::string& dir, const IngestOptions& opt);

/// JSON header of any supported file (HND, HNC, XIM, VXP, DAT, DICOM, acquisition XML).
std::string describe_file_json(const std::string& path);

// ---------------------------------------------------------------------------------
// Planning CT
// ---------------------------------------------------------------------------------

struct CtOptions {
  double mu_water_per_mm = 0.0195;  ///< attenuation of water at the effective energy (1/mm)
  bool keep_hu = false;             ///< true: volume in HU instead of 1/mm
  double spacing_tolerance_mm = 0.01;
  bool allow_tilt = false;          ///< a gantry-tilted series is an error unless allowed
  bool allow_missing = false;       ///< gaps (missing slices) are an error unless allowed
};

/// Who and where a CT series belongs to: what a derived series (the 4D CBCT phases)
/// must repeat so that a planning system files it with the patient's plan. Every slice
/// of a series must agree on each field (read_planning_ct throws otherwise).
struct DicomIdentity {
  std::string patient_name;            ///< (0010,0010), as written (PN)
  std::string patient_id;              ///< (0010,0020)
  std::string patient_birth_date;      ///< (0010,0030)
  std::string patient_sex;             ///< (0010,0040)
  std::string study_instance_uid;      ///< (0020,000D)
  std::string study_id;                ///< (0020,0010)
  std::string study_date;              ///< (0008,0020)
  std::string study_time;              ///< (0008,0030)
  std::string accession_number;        ///< (0008,0050)
  std::string study_description;       ///< (0008,1030)
  std::string frame_of_reference_uid;  ///< (0020,0052)
  std::string patient_position;        ///< (0018,5100): HFS, FFS, HFP, FFP, ...; empty when absent
  /// Patient ID, Study Instance UID and Frame of Reference UID are all present.
  bool complete() const { return !patient_id.empty() && !study_instance_uid.empty() && !frame_of_reference_uid.empty(); }
};

/// What was found in a CT series.
struct CtSeriesReport {
  std::string series_uid;
  std::string frame_of_reference_uid;
  DicomIdentity identity;             ///< patient, study, frame of reference, patient position
  std::size_t slices = 0;
  double slice_spacing_mm = 0;        ///< median
  bool uneven_spacing = false;
  double tilt_rad = 0;                ///< angle between slice normal and stacking direction
  std::vector<std::size_t> gaps;      ///< slice index after which a slice is missing
  std::vector<std::string> warnings;
};

struct PlanningCt {
  Volume volume;                      ///< 1/mm (or HU with keep_hu), LPS
  std::string unit;                   ///< "1/mm" or "HU"
  CtSeriesReport report;
};

/// HU to linear attenuation (1/mm) in place, as the planning CT is read: mu_water (1 +
/// HU / 1000), clamped at 0. Throws ConfigError (physics.mu_water_per_mm) unless mu_water
/// is positive.
void mu_from_hu(Volume& v, double mu_water_per_mm);

/// Reads a CT series from files (any order). Mixed series (several Series Instance
/// UIDs or sizes) are an error naming both.
PlanningCt read_planning_ct(const std::vector<std::string>& files, const CtOptions& opt = {});
/// The same from files already in memory (name, bytes).
PlanningCt read_planning_ct_memory(const std::vector<std::pair<std::string, std::vector<std::uint8_t>>>& files,
                                   const CtOptions& opt = {});
/// All *.dcm (or DICOM-magic) files of a folder.
PlanningCt read_planning_ct_dir(const std::string& dir, const CtOptions& opt = {});

// ---------------------------------------------------------------------------------
// The planning CT on the cone-beam CT
// ---------------------------------------------------------------------------------

struct AlignOptions {
  int levels = 3;                 ///< multi-resolution levels (shrink 4, 2, 1)
  int max_iterations = 100;       ///< optimizer iterations per level
  double sampling = 0.2;          ///< fraction of the reference's voxels the metric samples (random, seeded)
  double max_step_mm = 4;         ///< the optimizer's first step
  double max_shift_mm = 80;       ///< a larger result is an error (the CT is not this scan's patient set-up)
  double max_rotation_deg = 15;   ///< likewise for any rotation angle
  double min_correlation = 0.5;   ///< a lower correlation after alignment is an error (another anatomy)
  /// A smaller fraction of the reference's body voxels inside the CT's extent, at the start
  /// or after alignment, is an error (too little overlap to align reliably).
  double min_overlap = 0.2;
  int seam_voxels = 3;            ///< the CT fades into the reference over this many voxels at its extent's edge
  /// The metric's region. 0: every voxel of the reference. > 0: only its voxels at or above
  /// this value (1/mm: bone, which breathing does not move) and region_margin_mm about
  /// them, so that a reference blurred by breathing (the full-scan FDK: the mean of every
  /// state) does not pull the CT toward the breathing's mean; less than kMinRegionMm3 of
  /// such voxels: every voxel, and AlignResult::region says so.
  double region_min_per_mm = 0;
  double region_margin_mm = 6;
  static constexpr double kMinRegionMm3 = 5000;  ///< 5 cm^3: a vertebra, not a few noisy voxels
  /// How the CT is resampled onto the reference's grid: "linear", or "cubic" (a cubic
  /// B-spline, clamped at 0): the restore's warp interpolates it again, and two linear
  /// interpolations at a third of a voxel cost a sharp CT about 0.035 NCC.
  std::string interpolation = "cubic";
  unsigned seed = 1;
  void validate() const;
};

struct AlignResult {
  /// The planning CT resampled on the reference's grid (AlignOptions::interpolation). Outside the CT's extent
  /// it is the reference under the linear map fill_scale x + fill_offset_per_mm (the CT's
  /// intensities against the reference's over the overlap), blended into the CT over
  /// AlignOptions::seam_voxels voxels inside the extent's edge.
  Volume aligned;
  /// The rigid map from a reference point x to the planning CT: R (x - c) + c + t, R the
  /// Euler rotation about x, then y, then z.
  std::array<double, 3> rotation_rad{0, 0, 0}, translation_mm{0, 0, 0};
  Vec3 centre_mm{0, 0, 0};
  std::string start;                   ///< "identity" or "centres of mass"
  std::string region;                  ///< the metric's region: "body", or the bone voxels counted
  /// The correlation over that region at the start and after (ncc_before and ncc_after
  /// where it is the body); the start is kept where it correlates better there.
  double region_ncc_before = 0, region_ncc_after = 0;
  /// Correlation with the reference inside the body, over the overlap (the reference's
  /// voxels whose mapped point lies inside the CT's extent) at the start and after.
  double ncc_before = 0, ncc_after = 0;
  /// Fraction of the reference's body voxels (above 0.3 x its maximum, the voxels the
  /// correlation counts) inside the CT's extent, at the start and after.
  double overlap_before = 0, overlap_after = 0;
  /// The CT's weight in each voxel of `aligned` (1: the CT alone, 0: the mapped reference,
  /// between: the seam), on the reference's grid; empty where no voxel was filled. What
  /// calibrates against the CT (the HU map) takes only the voxels of weight 1.
  Volume ct_weight;
  std::int64_t filled_voxels = 0;      ///< voxels of `aligned` outside the CT's extent: the mapped reference
  std::int64_t seam_voxels = 0;        ///< voxels of `aligned` that blend the CT with the mapped reference
  double fill_scale = 1, fill_offset_per_mm = 0;  ///< the map of the reference's values onto the CT's
  int iterations = 0;                  ///< of the last level
  std::string stop;                    ///< the optimizer's stop condition
};

/// Rigid alignment (ITK: Euler 3D transform, correlation metric, regular-step gradient
/// descent over a pyramid) of `moving` (the planning CT, 1/mm) onto `fixed` (the full-scan
/// cone-beam FDK, 1/mm, the same linear attenuation up to scale and offset). The metric
/// and the correlations count only the overlap, so a CT shorter than the cone-beam volume
/// (a 4D-CT of the tumour region) aligns on what it covers. The start is the frames as
/// they are when either volume's centre lies inside the other, else the centres of mass;
/// where the optimizer ends with a lower correlation than the start, the start is kept.
/// Throws InvalidArgument when the overlap is below min_overlap, the correlation stays
/// below min_correlation or the result moves further than the options allow, naming the
/// figures, the setting and `what` (the moving volume in words, "the planning CT").
AlignResult align_rigid(const Volume& moving, const Volume& fixed, const AlignOptions& opt = {},
                        const std::string& what = "the planning CT");

// ---------------------------------------------------------------------------------
// Cine 4D-CT
// ---------------------------------------------------------------------------------

/// The images of a cine 4D-CT and the files of its folder that were not CT images.
struct CineCt {
  std::vector<CineImage> images;      ///< in file-name order; couch_position left -1
  std::vector<std::string> skipped;   ///< "file: reason" of DICOM files of another modality
};

/// Reads cine CT images (one DICOM CT image per file) with the checks of the planning CT
/// reader (element lengths, pixel data size, orientation, spacing). Acquisition time from
/// Acquisition DateTime, else Acquisition Date and Time, else Content Date and Time; a
/// file without one is an error naming it. Times are seconds since midnight of the
/// series' first day: with dates, a series across midnight goes on past 86400 s; where
/// the dates are missing, the times of day are unwrapped at the largest gap of the day
/// (a cine series lasts minutes). DICOM files of another modality are skipped and listed.
CineCt read_cine_ct_memory(const std::vector<std::pair<std::string, std::vector<std::uint8_t>>>& files);
/// The same from every file of a folder (recursively) that carries the DICOM preamble.
CineCt read_cine_ct_dir(const std::string& dir);

}  // namespace ct4d::ingest
