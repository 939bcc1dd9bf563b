#pragma once
/// @file acquisition.hpp
/// Writes the breathing thorax as a real acquisition folder: compressed Varian OBI HND
/// projections, the acquisition XML, an RPM VXP 1.6 trace, a planning CT (DICOM), an
/// optional cine 4D-CT, and the ground truth beside them. Library ct4d_phantom_writer
/// (full build only).
///
/// Conventions written (the ingest stage reads them back; see ct4d/ingest.hpp):
/// - angle: a view at RTK/IEC gantry angle theta gets dCTProjectionAngle = theta and
///   dGantryRtn = theta + 90 (degrees), as on the real OBI file.
/// - rows: HND row 0 is the most superior row; ProjectionStack row 0 is the most
///   inferior, so rows are flipped when writing (file row r = stack row nv-1-r).
/// - columns: file column i = stack column i (u = origin_u + i*spacing_u), as RTK's and
///   the ingest's HND readers take them.
/// - half fan: the lateral detector shift (mm, = ViewGeometry::projection_offset_x_mm)
///   is written as DetectorPosLat in the XML (CalibratedDetectorOffsetX = 0,
///   FanType HalfFan) and as dIDUPosLat in cm in every HND header.
/// - intensity: raw-like counts I = I0 * exp(-line integral), uint32, with Poisson
///   noise of `photons_per_pixel` quanta at zero attenuation.
/// - RPM trace: amplitude in cm (Scale_factor 10 gives mm) falls on inhale (as on the
///   real sample: `Z` marks at the trace minima), phase 2*pi*truth phase, timestamps ms
///   on the RPM clock, ttlin 0 while the beam is on.

#include <cstdint>
#include <string>
#include <vector>

#include "ct4d/core/parallel.hpp"
#include "ct4d/core/projections.hpp"
#include "ct4d/phantom/model.hpp"

namespace ct4d::phantom {

// --------------------------------------------------------------------------------------
// HND

/// The header fields the phantom fills (units as in the file: cm, degrees, mm pixels).
struct HndFields {
  std::string patient_id = "PHANTOM";
  std::string creation_date = "20260101";  ///< YYYYMMDD
  std::string creation_time = "10:00:00";  ///< HH:MM:SS
  double gantry_rtn_deg = 90;              ///< = ct_projection_angle + 90
  double ct_projection_angle_deg = 0;      ///< RTK/IEC gantry angle of the kV source
  double sad_cm = 100;
  double idu_pos_vrt_cm = -50;             ///< imager 50 cm beyond the isocentre
  double idu_pos_lat_cm = 0;               ///< half-fan lateral shift
  double idu_pos_lng_cm = 0;
  double idu_resolution_x_mm = 0.388, idu_resolution_y_mm = 0.388;  ///< at the detector
  double image_resolution_x_mm = 0.388 / 1.5, image_resolution_y_mm = 0.388 / 1.5;  ///< at the isocentre
  double blade_x_mm = 136.4, blade_y_mm = 103.3;  ///< half openings
  double kv = 125, ma = 80;
  double norm_chamber = 1164;
  double gating_time_tag_s = 0;            ///< UNIX epoch seconds of the exposure
};

/// A complete HND file: the 1024-byte header and the compressed pixels (width x
/// height uint32, row-major, file order), bit-compatible with the OBI's encoding
/// (the real file's layout: code table, W+1 raw pixels, one difference per remaining
/// pixel, the smallest of int8/int16/int32 that holds it).
std::vector<std::uint8_t> encode_hnd(const HndFields& h, const std::uint32_t* pixels, std::uint32_t width,
                                     std::uint32_t height);

// --------------------------------------------------------------------------------------
// DICOM RT Image (kV projections as a DICOM export carries them)

/// The fields of one kV projection written as an RT Image (1.2.840.10008.5.1.4.1.1.481.1).
/// Convention written (and read back by ingest, see ct4d/ingest.hpp):
/// - Gantry Angle (300A,011E) is the IEC gantry angle of the imaging (kV) source, the
///   RT Image IOD's one conical geometry: source at Radiation Machine SAD, receptor at
///   RT Image SID, both on the gantry at that angle ([0, 360) degrees);
/// - rows: row 0 is the top of the image in the IEC X-RAY IMAGE RECEPTOR frame (+Y_r,
///   toward the gantry: superior for a head-first patient), columns run along +X_r;
/// - RT Image Position (3002,0012) is the centre of the first pixel (x, y in mm, receptor
///   frame), so a detector shifted by (dx, dy) has its first pixel at
///   (dx - (cols-1)/2 * ps, dy + (rows-1)/2 * ps); X-Ray Image Receptor Translation
///   (3002,000D) says the same shift as (dx, dy, SAD - SID);
/// - pixels: uint16, Rescale Slope/Intercept map them to detector counts.
struct RtImageFields {
  std::string patient_id = "PHANTOM", patient_name = "PHANTOM^CBCT";
  std::string study_uid, series_uid, sop_uid;  ///< required (digits and dots)
  int series_number = 3, instance_number = 1;
  std::string acquisition_date = "20260101";   ///< YYYYMMDD
  std::string acquisition_time = "100000.000"; ///< HHMMSS.FFF
  double gantry_deg = 0;                       ///< IEC angle of the kV source, [0, 360)
  double sad_mm = 1000, sid_mm = 1500;
  double pixel_mm = 0.388;                     ///< at the receptor, square
  double detector_dx_mm = 0, detector_dy_mm = 0;  ///< receptor shift (X_r, Y_r)
  double receptor_angle_deg = 0;               ///< X-Ray Image Receptor Angle (in plane)
  std::string image_plane = "NORMAL";          ///< RT Image Plane
  double rescale_slope = 1, rescale_intercept = 0;
};

/// A complete DICOM Part 10 file (explicit VR little endian), encoded here byte by byte
/// rather than through DCMTK, so that ingest's DCMTK reader is checked against an
/// independent writer. `pixels` is width x height uint16, row 0 first.
std::vector<std::uint8_t> encode_rt_image(const RtImageFields& f, const std::uint16_t* pixels, std::uint32_t width,
                                          std::uint32_t height);

// --------------------------------------------------------------------------------------
// RPM

/// One RPM sample as written.
struct VxpSample {
  double amplitude_cm = 0;
  double phase_rad = 0;
  std::int64_t timestamp_ms = 0;
  int validflag = 0;
  int ttlin = 1;
  char mark = 0;  ///< 'Z', 'P' or 0
  int ttlout = 0;
};

/// VXP 1.6 text (CRLF line ends, CRC=0 as anonymised files have).
std::string vxp_text(const std::vector<VxpSample>& samples, double samples_per_second, const std::string& patient_id,
                     const std::string& date_mmddyyyy);

// --------------------------------------------------------------------------------------
// The acquisition

/// Everything that defines one synthetic acquisition. Units: mm, s, degrees only where
/// the name says so.
struct AcquisitionSpec {
  std::string preset = "custom";
  std::uint64_t seed = 1;
  /// The settings applied over the preset (key, value), in order; apply_setting appends.
  std::vector<std::pair<std::string, std::string>> overrides;
  ThoraxParams thorax;
  /// Breathing on the trace clock: t = 0 at the first RPM sample, rpm_lead_s before the
  /// first exposure (irregular-episode times are on this clock). Its seed is `seed`.
  BreathingParams breathing;
  double mu_water_per_mm = kMuWaterPerMm;

  // Scan geometry (Varian OBI).
  double sid_mm = 1000, sdd_mm = 1500;
  int detector_nu = 1024, detector_nv = 768;  ///< before binning
  double pixel_mm = 0.388;                    ///< before binning
  int binning = 1;                            ///< 1, 2, 4 or 8: pixels averaged b x b
  bool half_fan = false;
  double half_fan_offset_mm = 148;            ///< lateral detector shift (at the detector)
  double start_angle_deg = -180;              ///< RTK/IEC gantry angle of the first view
  double arc_deg = 360;                       ///< signed: negative rotates the other way
  double scan_time_s = 60;                    ///< first to last exposure
  int views = 680;                            ///< over scan_time_s
  int supersample = 1;                        ///< sub-rays per pixel axis
  /// "hnd": OBI HND files and ProjectionInfo.xml; "rt-image": DICOM RT Image files
  /// (Proj_NNNNN.dcm, uint16 with a rescale slope) carrying their own geometry, no XML.
  std::string projection_format = "hnd";

  // Intensities.
  double i0_counts = 139000;                  ///< unattenuated counts
  double photons_per_pixel = 20000;           ///< quanta at I0 for Poisson noise; 0 = no noise
  double scatter_fraction = 0;                ///< low-frequency scatter / mean primary
  /// Tube output fluctuation: each view's I0 is i0_counts * c, c ~ 1 + N(0, sigma),
  /// and its dCTNormChamber is norm_chamber * c (as the OBI's chamber sees it).
  double norm_chamber_variation = 0.01;
  double norm_chamber = 1164;                 ///< chamber reading at i0_counts
  int dead_pixels = 0;                        ///< isolated pixels stuck at 0
  int dead_rows = 0;                          ///< whole rows stuck at 0
  double epoch_start_s = 1767261600;          ///< UNIX time of the first exposure (2026-01-01 10:00 UTC)

  // RPM trace.
  bool write_vxp = true;
  double rpm_rate_hz = 30;
  double rpm_lead_s = 20;                     ///< trace before the first exposure
  double rpm_tail_s = 10;
  double rpm_clock_at_trace_start_ms = 185666;
  double rpm_marker_mm = 8;                   ///< block motion at s = 1
  double rpm_noise_mm = 0.05;
  std::vector<double> rpm_dropout_at_s;       ///< trace times (s) where tracking is lost (validflag -1)
  double rpm_dropout_s = 1.5;                 ///< length of each loss; the amplitude holds its last value

  // Planning CT (DICOM series) at one breathing state.
  bool planning_ct = true;
  double planning_state_s = 0.0;              ///< breathing state of the planning CT
  std::int64_t ct_nx = 64, ct_ny = 64, ct_nz = 48;
  double ct_pixel_mm = 5, ct_slice_mm = 5;
  Vec3 setup_shift_mm{0, 0, 0};               ///< patient shifted in the CT against the CBCT (LPS)

  // Cine 4D-CT (DICOM CT images with acquisition times).
  bool cine = false;
  int cine_slices_per_position = 8;
  double cine_slice_mm = 2.5;
  double cine_pixel_mm = 2;
  std::int64_t cine_nxy = 128;
  double cine_z_from_mm = -80, cine_z_to_mm = 80;
  double cine_image_interval_s = 0.5;         ///< between images at one couch position
  double cine_couch_move_s = 2.3;

  // Ground truth.
  int phase_bins = 10;
  std::int64_t truth_nx = 64, truth_ny = 64, truth_nz = 48;
  double truth_spacing_mm = 4;
  int truth_supersample = 2;
  bool truth_dvf = true;
  /// truth/ceiling_phase_NN.mha: the FDK (Hann window, the run's default) on the truth
  /// grid of every view of the scan with the phantom frozen at that bin's mean state, the
  /// same noise and scatter: what no method starting from these data beats by much.
  /// Off in the small and clinical presets (ten more scans to project).
  bool truth_ceiling = true;

  /// Throws ConfigError naming the first bad field.
  void validate() const;
};

/// The named presets: tiny, small, clinical, and the hard cases few-views,
/// short-arc (40 degrees), large-motion (30 mm), low-dose, truncation, bad-pixels,
/// irregular, half-fan. Throws ConfigError for an unknown name.
AcquisitionSpec preset(const std::string& name);
std::vector<std::string> preset_names();
/// Sets one field from text ("half_fan", "true"; "views", "200";
/// "breathing.period_min_s", "3"; ...). Throws ConfigError for an unknown key or a bad value.
void apply_setting(AcquisitionSpec& spec, const std::string& key, const std::string& value);
/// The keys apply_setting accepts.
std::vector<std::string> setting_keys();
/// Every key with its value in `spec`, as apply_setting would take it (units in the names).
std::vector<std::pair<std::string, std::string>> settings_of(const AcquisitionSpec& spec);

/// The per-view truth and geometry of a spec, without writing anything.
struct ScanPlan {
  ScanGeometry geometry;              ///< binned detector, one view per exposure
  std::vector<double> time_s;         ///< scan-relative, 0 = first exposure
  std::vector<BreathingState> states; ///< true state per view
  std::vector<int> bin;               ///< true phase bin per view
  BreathingModel breathing;           ///< covers the RPM trace too
};
ScanPlan plan_scan(const AcquisitionSpec& spec);

/// What was written.
struct AcquisitionReport {
  std::string out_dir;
  std::int64_t views = 0;
  std::int64_t hnd_bytes = 0;
  std::int64_t files = 0;
  double seconds_projecting = 0, seconds_writing = 0, seconds_truth = 0, seconds_total = 0;
  std::vector<std::string> written;   ///< relative paths of the main outputs
};

/// Writes the acquisition folder `out_dir` (created; must not exist or be empty):
///   acquisition/Proj_NNNNN.hnd, acquisition/ProjectionInfo.xml (or Proj_NNNNN.dcm)
///   rpm/trace.vxp
///   planning_ct/CT_NNNN.dcm
///   cine_4dct/CINE_NNNNN.dcm (optional)
///   truth/views.csv, truth/geometry.xml (RTK), truth/phase_NN.mha (mu, 1/mm),
///   truth/dvf_phase_NN.mha (mm), truth/ceiling_phase_NN.mha (1/mm, optional),
///   truth/planning_state.mha, truth/mean_all_views.mha,
///   truth/defects.csv, truth/truth.json
///   phantom.json (the spec).
/// Everything is first written under out_dir + ".partial" and renamed at the end.
AcquisitionReport write_acquisition(const AcquisitionSpec& spec, const std::string& out_dir,
                                    const ProgressFn& progress = {});

}  // namespace ct4d::phantom
