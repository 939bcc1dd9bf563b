#pragma once
/// @file sorting.hpp
/// Sorting: breathing signals, end-inhale/end-exhale detection, phase and amplitude per
/// projection, binning with per-bin angular coverage, and the table and plot a
/// physicist reads.
///
/// Conventions. Every signal handed to the phase stage points the same way: a LARGER
/// value means MORE INHALED (the RPM's site-dependent sign is resolved in
/// rpm_signal()). Phase is in [0, 1) of a cycle; phase 0 is end inhale (a peak of the
/// signal), as in ct4d::PhaseTable. Time in seconds, angles in radians.

#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "ct4d/core/cine.hpp"
#include "ct4d/core/projections.hpp"
#include "ct4d/core/signal.hpp"
#include "ct4d/core/volume.hpp"

namespace ct4d::sorting {

// ---------------------------------------------------------------------------------
// Extrema and cycles
// ---------------------------------------------------------------------------------

/// Options of the end-inhale/end-exhale search (find_extrema).
struct ExtremaOptions {
  double min_period_s = 1.5;   ///< shortest breathing period searched (s)
  double max_period_s = 12.0;  ///< longest breathing period searched (s)
  /// Hysteresis of the peak/valley search as a fraction of the signal's robust
  /// peak-to-peak range (5th to 95th percentile of the detrended signal). A swing
  /// smaller than this is noise, not a breath.
  double hysteresis_fraction = 0.3;
  /// A time step longer than this many median periods splits the signal into
  /// segments (cine couch positions, tracking gaps); phase never runs across a gap.
  /// A sample flagged kSignalGap also starts a new segment.
  double gap_periods = 0.75;
};

/// One end inhale (peak) or end exhale (valley).
struct Extremum {
  double time_s = 0;  ///< sub-sample time of the extremum (s)
  double value = 0;   ///< detrended signal value there
  bool peak = true;   ///< true: end inhale; false: end exhale
  int segment = 0;    ///< contiguous segment of the signal it lies in
};

/// One breathing cycle, from one end inhale to the next, and why it is irregular.
struct Cycle {
  double start_s = 0, end_s = 0;  ///< the two end-inhale times (s)
  double valley_s = 0;            ///< end exhale inside it (s); NaN when none found
  double amplitude = 0;           ///< mean peak height minus valley (signal unit)
  double peak_difference = 0;     ///< |first peak - second peak| (signal unit)
  int segment = 0;
  std::uint32_t flags = 0;  ///< kSignalIrregular / kSignalTrackingLost: its views get no bin
  std::string reason;       ///< what is unusual about it, empty when regular
  /// kRegular; kPause: a long cycle whose extra time is held at end exhale (its views
  /// keep their bins, the hold [hold_start_s, hold_end_s] at end-exhale phase); kDeep:
  /// a deep breath (only its views beyond the normal amplitude range lose their bin);
  /// kIrregular: flagged, every view loses its bin.
  enum Kind { kRegular, kPause, kDeep, kIrregular } kind = kRegular;
  double hold_start_s = 0, hold_end_s = 0;  ///< kPause: the end-exhale hold (s)
  /// kIrregular only because tracking was lost at one of its extrema: its timing is
  /// gone, its breath is not; a phase that does not come from the timing (the device's
  /// own) keeps its views outside the loss.
  bool timing_lost_only = false;
  double period_s() const { return end_s - start_s; }
};

/// Options of the irregular-cycle flagging.
struct CycleOptions {
  double max_period_deviation = 0.35;  ///< |T - median T| / median T above this: irregular
  double min_amplitude_ratio = 0.5;    ///< amplitude / median below this: irregular
  double max_amplitude_ratio = 1.4;    ///< (higher peak - valley) / median amplitude above this: irregular
  /// Fraction of samples with tracking lost (or gaps) above this: irregular when the
  /// loss also covers one of the cycle's extrema (its timing is lost with it); otherwise
  /// only the views inside the loss lose their bins. The device's own "irregular" flag
  /// (RPM validflag -2) is noted, never counted: the cycle's own figures judge it.
  double max_invalid_fraction = 0.2;
  /// A cycle longer than the median by more than max_period_deviation, at a normal
  /// amplitude, whose extra time the signal spends below this fraction of the normal
  /// swing above end exhale, is an end-exhale pause (Cycle::kPause), not irregular.
  double pause_level = 0.5;
  /// Cycle swing over the RMS of its samples about their smoothed copy below this:
  /// irregular (too weak to time); 0 turns the check off.
  double min_snr = 0.0;
};

/// The breathing model of a signal: its extrema, cycles and the figures derived from
/// them. Evaluate phase and amplitude at any time with phase_at / amplitude_at.
struct BreathingModel {
  std::string source;                                  ///< signal source
  std::vector<Extremum> extrema;                       ///< alternating peaks and valleys per segment, time order
  std::vector<Cycle> cycles;                           ///< peak-to-peak cycles, time order
  std::vector<double> detrended;                       ///< the signal with its slow trend removed, per sample
  std::vector<double> time_s;                          ///< sample times (copy of the signal's)
  std::vector<double> device_phase;                    ///< the device's own phase per sample (radians), may be empty
  std::vector<double> segment_start_s, segment_end_s;  ///< per segment
  double median_period_s = 0;
  double median_amplitude = 0;              ///< median peak-to-valley swing (signal unit)
  double exhale_fraction = 0.5;             ///< median (valley - peak) / period
  double level_valley = 0, level_peak = 1;  ///< amplitude normalisation (detrended values)
  double quality = 0;                       ///< 0..1, see find_extrema
};

/// Finds end-inhale peaks and end-exhale valleys, robust to noise, drift and irregular
/// cycles: the dominant period from the autocorrelation, the trend removed by a moving
/// mean over one period, smoothing, then a hysteresis (zig-zag) search, refined on the
/// lightly smoothed signal. Cycles are flagged by `copt`; device flags in the signal
/// (tracking lost, irregular) count against their cycle.
/// quality = r^2 * (regular cycle fraction, 0.5 when no full cycle exists), r the
/// correlation of the detrended signal with its smoothed copy (a noise figure).
/// Throws InvalidArgument when the signal is too short or holds non-finite values.
BreathingModel find_extrema(const BreathingSignal& s, const ExtremaOptions& opt = {}, const CycleOptions& copt = {});

/// How phase is interpolated.
enum class PhaseMethod {
  kLinear,  ///< linear in time from one end inhale to the next
  kLocal,   ///< piecewise linear through the end exhale, which sits at exhale_fraction
  kDevice,  ///< the device's own phase column (Varian RPM), 0 at end inhale, interpolated on the circle
};

/// The phase method a setting names: "linear", "local", "device", or "auto" (device
/// when the signal that sorts carries a device phase, else linear). Throws ConfigError
/// naming `key` otherwise, or for "device" without a device phase.
PhaseMethod resolve_phase_method(const std::string& name, bool has_device_phase, const std::string& key);

/// Phase in [0,1) at time t; NaN when t lies outside every segment. `extrapolated`
/// is set when t lies before the first or after the last end inhale of its segment
/// (the phase then runs on at the median period).
double phase_at(const BreathingModel& m, double t, PhaseMethod method, bool* extrapolated = nullptr);
/// Normalised amplitude in [0,1] at time t (0 = median end exhale, 1 = median end
/// inhale, clamped), from the detrended signal.
double amplitude_at(const BreathingModel& m, double t);
/// The cycle containing t, or -1.
int cycle_at(const BreathingModel& m, double t);

// ---------------------------------------------------------------------------------
// Binning
// ---------------------------------------------------------------------------------

enum class BinMode { kPhase, kAmplitude };
enum class Policy { kIgnore, kWarn, kError };

/// Options of the binning.
struct BinOptions {
  int bins = 10;  ///< N (amplitude mode: even, half exhale, half inhale)
  BinMode mode = BinMode::kPhase;
  PhaseMethod phase_method = PhaseMethod::kLinear;
  bool exclude_irregular = true;      ///< views in irregular cycles get no bin
  bool exclude_extrapolated = true;   ///< views beyond the first/last end inhale of their segment get no bin
  /// Views of a deep breath (Cycle::kDeep) above end inhale by more than this fraction
  /// of the normal swing get no bin (no normal phase shows that anatomy).
  double deep_margin = 0.15;
  int min_views_per_bin = 10;         ///< fewer: bin cannot support a reconstruction
  double max_gap_rad = 0.7;           ///< largest angular gap allowed inside a bin (40 deg)
  Policy bin_policy = Policy::kWarn;  ///< what a bin below the limits is
};

/// Per-bin figures.
struct BinReport {
  int bin = 0;
  std::int64_t views = 0;
  double coverage_rad = 0;     ///< the shortest arc holding all the bin's views
  double largest_gap_rad = 0;  ///< largest angle between neighbouring views of the bin (within the scan's arc)
  double mean_phase = 0;       ///< circular mean phase of the bin's views
  double mean_amplitude = 0;
  bool usable = true;
  std::string problem;  ///< why it is not usable
  /// Views whose phase (or amplitude) falls in this bin but that were dropped, by
  /// reason: "tracking lost", "irregular cycle", "deep breath beyond the normal range",
  /// "extrapolated" (before the first or after the last end inhale). A view with several reasons counts under the first.
  std::vector<std::pair<std::string, std::int64_t>> dropped;
  std::int64_t dropped_views() const {
    std::int64_t n = 0;
    for (const auto& d : dropped) n += d.second;
    return n;
  }
};

/// The result of sorting: the per-projection table, the per-bin report, warnings.
struct SortResult {
  PhaseTable table;
  std::vector<BinReport> bin_reports;
  std::vector<std::string> warnings;
  std::int64_t excluded_views = 0;
  std::int64_t unphased_views = 0;  ///< excluded views with no phase at all (outside the signal, gaps): no bin to count them in
  double scan_arc_rad = 0;  ///< arc covered by all views
  BinMode mode = BinMode::kPhase;
};

/// Phases, amplitudes and bins of the views at `view_time_s` (on the model's clock)
/// with gantry angles `view_angle_rad`. `view_signal` gives the signal value per view
/// (may be empty: then the detrended model value is stored). `view_flags` (may be
/// empty) are device flags per view. Bins failing the limits are warnings, or an
/// InputError with policy kError.
SortResult sort_views(const BreathingModel& m, const std::vector<double>& view_time_s,
                      const std::vector<double>& view_angle_rad, const std::vector<double>& view_signal,
                      const std::vector<std::uint32_t>& view_flags, const BinOptions& opt);

/// Bin of a phase (phase mode): floor(phase * N).
int phase_bin(double phase, int bins);
/// Bin of an amplitude in amplitude mode: exhale bins 0..N/2-1 from high to low
/// amplitude, inhale bins N/2..N-1 from low to high.
int amplitude_bin(double amplitude, bool inhaling, int bins);

/// The arc of a scan: it starts at `start_rad` and runs `arc_rad` (positive sense);
/// `full` when the views close the circle.
struct ScanArc {
  double start_rad = 0, arc_rad = 0;
  bool full = false;
};
/// The arc of all views (the complement of their largest circular gap).
ScanArc scan_arc(const std::vector<double>& angles_rad);
/// Coverage (shortest arc holding the angles) and largest gap between neighbours,
/// inside the scan's arc (its ends count as neighbours unless the arc is full).
void angular_coverage(std::vector<double> angles_rad, const ScanArc& scan, double* coverage_rad,
                      double* largest_gap_rad);

// ---------------------------------------------------------------------------------
// Signals
// ---------------------------------------------------------------------------------

/// How the RPM trace and the projections were put on one clock.
struct SyncReport {
  std::string method;         ///< "ttlin", "time-tags", "offset"
  double offset_s = 0;        ///< rpm_time = scan_time + offset_s
  double window_start_s = 0;  ///< x-ray window on the RPM clock (s); NaN when absent
  double window_end_s = 0;
  double projection_span_s = 0;  ///< last minus first projection time (s)
  double disagreement_s = 0;     ///< |window length - projection span| (ttlin), or the spread of tag offsets
  bool ok = true;
  std::string note;
};

/// The x-ray window in a ttlin column (1 = idle, 0 = x-ray on, as Varian writes it):
/// the longest run of `active_level`. Returns false when there is none.
bool ttlin_window(const std::vector<double>& time_s, const std::vector<int>& ttlin, int active_level, double* start_s,
                  double* end_s);

/// Puts projection times on the RPM clock. With `tags_rpm_s` (projection time tags
/// on the RPM clock, one per view, may be empty) the offset is their median offset;
/// otherwise the ttlin window start is projection time 0 (the first projection).
/// `fixed_offset_s` (NaN: unused) overrides both. `tolerance_s` sets ok.
SyncReport sync_rpm(const std::vector<double>& rpm_time_s, const std::vector<int>& ttlin,
                    const std::vector<double>& projection_time_s, const std::vector<double>& tags_rpm_s,
                    double fixed_offset_s, double tolerance_s = 1.0);

/// The sign that makes an RPM amplitude point to inhale: -1 when the device's own
/// phase puts phase 0 (end inhale) at low amplitude, +1 otherwise; 0 when the signal
/// has no device phase. `agreement` receives |corr(amplitude, cos(device phase))|.
int rpm_inhale_sign(const BreathingSignal& rpm, double* agreement = nullptr);

/// The RPM trace with inhale pointing up: `sign` +1/-1, or 0 to take rpm_inhale_sign.
BreathingSignal rpm_signal(const BreathingSignal& rpm, int sign = 0);

/// Which pixels the body-area surrogate counts.
enum class BodyRegion {
  kOutline,  ///< every pixel inside the body outline (the seed's count; follows the chest wall)
  kLung,     ///< pixels inside the outline below the view's inner (Otsu) threshold: the
             ///< projected lungs, which grow as the diaphragm descends
  /// The attenuation per detector row: each row's sum of line integrals (for a near-
  /// parallel beam the integral of mu over that axial slab, nearly independent of the
  /// gantry angle), the angle trend removed per row and the common mode of the rows per
  /// view (the body's width, cut where the field truncates it, and the view's exposure:
  /// not breathing, which moves attenuation between rows), the rows combined with the weights
  /// of their first principal component. The rows the diaphragm crosses dominate: the
  /// lungs' region grows over the liver on inhale at EVERY angle, and a body wider than
  /// the field (truncation) still keeps its lungs on the detector.
  kRows,
  kAuto,  ///< outline, lung and rows; keep the one with the highest quality figure
};

/// Options of the body-area surrogate from projections.
struct BodyAreaOptions {
  BodyRegion region = BodyRegion::kRows;
  double threshold = -1;    ///< line integral above which a pixel is body; < 0: 0.25 x Otsu over the scan
  int open_radius_px = 1;   ///< morphological opening (remove specks)
  int close_radius_px = 2;  ///< morphological closing (fill the outline)
  /// Fourier harmonics of the gantry angle removed (per row for kRows); over a part arc
  /// only angle_harmonics x arc / 360 deg of them (rounded), so the trend cannot follow breathing.
  int angle_harmonics = 4;
  /// The breathing swing of the count depends on the angle (an AP chest-wall motion
  /// barely changes an AP view's outline, and may change sign with magnification): with
  /// a first phase, fit the signed gain g(angle) on harmonics 0..2 and weight each view
  /// by g / (g^2 + lambda), so views that see no breathing add no noise. Outline and
  /// lung regions only (the rows' breathing gain barely depends on the angle).
  bool equalise_angle_gain = true;
  int row_begin = 0, row_end = -1;  ///< detector rows used (end -1: all)
};

/// The body-area surrogate (the seed's): per view, threshold the body outline, clean it
/// with morphology, fill it, count the pixels inside (the outline's ends along each row
/// interpolated to sub-pixel); or count the lung pixels inside it (see BodyRegion). The
/// gantry-angle dependence (a body is not round) is removed by least squares on
/// harmonics of the angle, then each view is weighted by its breathing gain (see
/// equalise_angle_gain). value in pixels as the views of strongest gain see them, mean
/// zero, larger when inhaled where the outline grows on inhale (a global inversion is
/// not detected here: `ct4d sort` warns when it correlates negatively with another
/// signal); source
/// "body-area" and `unit` "pixels (outline)" or "pixels (lung)"; quality from
/// find_extrema. A view whose body outline touches both side edges of the detector on
/// most rows (a truncated body) has value NaN and kSignalTrackingLost. Times from
/// stack.time_s (required). `raw_area` receives the counts
/// of the chosen region before the angle trend is removed.
/// With BodyRegion::kRows (the default) value is minus the principal-component
/// combination of the row sums (unit "line integral x pixels (rows)"), mean zero, its
/// sign set so that the row of largest weight (the diaphragm's) loses attenuation on
/// inhale; a view with more than a tenth of its pixels non-finite is kSignalTrackingLost;
/// `raw_area` receives the view's total line integral over the rows used.
BreathingSignal body_area_signal(const ProjectionStack& stack, const BodyAreaOptions& opt = {},
                                 std::vector<double>* raw_area = nullptr);

/// Removes the part of `value` explained by harmonics 1..K of the angle (plus a
/// constant) by least squares; returns the residual.
std::vector<double> remove_angle_trend(const std::vector<double>& value, const std::vector<double>& angle_rad,
                                       int harmonics);

/// Options of the Amsterdam shroud.
struct ShroudOptions {
  int max_shift_rows = 12;          ///< search range of the row shift per view
  double reference_window_s = 6.0;  ///< moving reference: mean profile over this window
};

/// The Amsterdam shroud: per view, the row profile (sum over u) of the derivative of
/// the projection along v, clipped to edges where attenuation falls going superior
/// (the lung base over the diaphragm); each profile's shift against a moving mean of
/// its neighbours tracks the diaphragm. value = minus shift (mm on the detector),
/// larger when inhaled. `shroud` (optional) receives the nv x P image, row fastest.
BreathingSignal amsterdam_shroud_signal(const ProjectionStack& stack, const ShroudOptions& opt = {},
                                        std::vector<float>* shroud = nullptr);

/// Pearson correlation of two signals sampled at the times of `a` (b interpolated);
/// with highpass_s > 0 each first loses its moving mean over that window (drift).
/// NaN when fewer than 3 common samples.
double signal_correlation(const BreathingSignal& a, const BreathingSignal& b, double highpass_s = 0);

/// The signal's flags at times t: the OR of the two samples around each time;
/// kSignalGap outside the signal's time range.
std::vector<std::uint32_t> flags_at(const BreathingSignal& s, const std::vector<double>& t);

/// Linear interpolation of a signal at times t (NaN outside its time range).
std::vector<double> interpolate(const BreathingSignal& s, const std::vector<double>& t);

// ---------------------------------------------------------------------------------
// Cine 4D-CT
// ---------------------------------------------------------------------------------

/// Options of the cine body-area signal.
struct CineOptions {
  double threshold_hu = -350;
  double open_radius_mm = 3;  ///< opening removes extraneous pixels (noise, thin lines)
  double couch_gap_s = 1.0;   ///< time gap that starts a new couch position when couch_position < 0
};

/// Cine body area (the seed's section 6.4.1): per image, threshold, morphology, fill
/// the outline, count pixels; one curve per slice location, mean set to zero, averaged
/// over the slices of one couch position at one time; the couch positions joined in
/// time with their gaps kept (the phase stage never runs across them).
/// Assigns couch_position when it is -1.
BreathingSignal cine_body_area_signal(std::vector<CineImage>& images, const CineOptions& opt = {});

/// Pixels inside the body outline of one HU image (the per-image step).
std::int64_t cine_body_pixels(const CineImage& img, const CineOptions& opt);

/// Sorts cine images into phase volumes: for each bin and slice location, the image
/// whose phase is nearest the bin centre. Volumes in HU, z along slice location
/// (increasing). `chosen` receives, per bin, the image index per slice.
std::vector<Volume> cine_phase_volumes(const std::vector<CineImage>& images, const BreathingModel& m, int bins,
                                       PhaseMethod method, std::vector<std::vector<std::int64_t>>* chosen = nullptr);

// ---------------------------------------------------------------------------------
// The whole sort of one acquisition
// ---------------------------------------------------------------------------------

/// What sort_acquisition works on: the views, and whichever signals the acquisition has.
struct SortInputs {
  std::vector<double> view_time_s;     ///< per view, scan clock (s)
  std::vector<double> view_angle_rad;  ///< per view, gantry angle (RTK)
  /// Per view, its time on the RPM clock as ingest synced it (the one synchronisation,
  /// checked here); empty: sort syncs by the trace's ttlin window (or the fixed offset).
  std::vector<double> view_trace_time_s;
  std::optional<BreathingSignal> rpm;  ///< the trace as read: amplitude (mm), device phase and flags, RPM clock
  std::vector<int> rpm_ttlin;          ///< per trace sample, the imager's x-ray signal (0 = on); may be empty
  /// Line integrals with time_s = view_time_s, for the image signals; may be null.
  const ProjectionStack* projections = nullptr;
};

/// How to sort. Signals by name: "rpm" (the trace), "row-pca" (the attenuation per
/// detector row combined by its first principal component), "body-area" (the body
/// outline's pixel count per view, threshold and morphology: BodyRegion::kOutline, or
/// the lung pixels inside it with body_region kLung), "shroud" (the Amsterdam shroud).
struct SortOptions {
  std::string signal = "auto";       ///< auto | rpm | row-pca | body-area | shroud; auto: rpm, else the best image signal
  bool cross_check = true;           ///< also every image signal, and the correlations between signals
  int rpm_inhale = 0;                ///< +1 / -1: which way the RPM amplitude goes on inhale; 0: from its phase
  double rpm_offset_s = std::numeric_limits<double>::quiet_NaN();  ///< fixed: rpm = scan + offset (NaN: unused)
  double sync_tolerance_s = 0.2;     ///< larger disagreement between the x-ray window and the projections: flagged
  std::string phase_method = "auto"; ///< resolve_phase_method's names
  BodyRegion body_region = BodyRegion::kOutline;  ///< what "body-area" counts: kOutline or kLung
  int angle_harmonics = 4;
  ExtremaOptions extrema;
  CycleOptions cycles;
  BinOptions bins;                   ///< its phase_method is replaced by the resolved one
};

/// Everything a sort found.
struct SortRun {
  BreathingSignal signal;  ///< the signal that sorted (on the RPM clock when there is a trace)
  BreathingModel model;
  SortResult result;       ///< warnings include a sync beyond tolerance and negative correlations
  std::optional<SyncReport> sync;
  std::vector<std::pair<std::string, double>> signal_quality;  ///< per signal computed
  std::vector<std::pair<std::string, double>> correlations;    ///< "a/b" -> Pearson r (8 s high-pass)
  std::string phase_method;          ///< the method used: device, linear or local
  std::vector<std::string> notes;    ///< what was decided, for the log
};

/// The whole sort: the signals, the sync check, the breathing model, phase and bin per
/// view. Throws InputError when the signal asked for cannot be made, ConfigError on
/// options that contradict the data (device phase without a trace).
SortRun sort_acquisition(const SortInputs& in, const SortOptions& opt);

// ---------------------------------------------------------------------------------
// Output
// ---------------------------------------------------------------------------------

/// Writes the per-projection table as CSV (index,time_s,angle_deg,signal,phase,amplitude,bin,flags);
/// temporary name then rename. Throws InputError on I/O failure.
void write_phase_csv(const std::string& path, const PhaseTable& t);
/// Reads a table written by write_phase_csv.
PhaseTable read_phase_csv(const std::string& path);

/// Writes a PNG: the trace with end inhale/exhale marks, excluded cycles shaded, the
/// views coloured by bin, and below it the angular coverage per bin.
void write_sort_png(const std::string& path, const BreathingSignal& signal, const BreathingModel& m,
                    const SortResult& r);

/// A JSON summary (no library dependency for the caller): signal, quality, period,
/// per-bin figures, warnings, sync.
std::string summary_json(const BreathingModel& m, const SortResult& r, const SyncReport* sync,
                         const std::vector<std::pair<std::string, double>>& correlations);
/// The summary of a whole sort (sort.json): the above, with the signal qualities, the
/// phase method and the signal that sorted, by name and unit.
std::string summary_json(const SortRun& run);

}  // namespace ct4d::sorting
