// The table of every ct4d setting. Keep config/default.yaml in step (a test checks).
#include "settings.hpp"

namespace ct4d::pipeline {

namespace {
constexpr double kNoRange = 0;  // min > max disables the range check
}

const std::vector<SettingSpec>& setting_specs() {
  using T = SettingType;
  static const std::vector<SettingSpec> specs = {
      {"device", T::String, "auto", 1, kNoRange, "", "auto|cpu|cuda",
       "compute backend: auto uses CUDA when a device answers"},
      {"threads", T::Int, "0", 0, 1024, "", "", "CPU threads for the CPU kernels; 0 = all hardware threads"},
      {"log.json", T::Bool, "false", 1, kNoRange, "", "", "log JSON lines (for the service) instead of text"},
      {"log.level", T::String, "info", 1, kNoRange, "", "trace|debug|info|warn|error", "least severe level logged"},
      {"physics.mu_water_per_mm", T::Double, "0.0195", 1e-4, 1.0, "1/mm", "",
       "linear attenuation of water at the effective beam energy: HU = 1000 (mu - mu_water) / mu_water"},
      {"ingest.binning", T::Int, "1", 1, 2, "", "", "detector binning at ingest: 1 (none) or 2 (2x2 average of intensities)"},
      {"ingest.dark", T::Double, "0", 0, 1e9, "counts", "", "dark level subtracted from I and I0"},
      {"ingest.i0", T::Double, "0", 0, 1e12, "counts", "",
       "unattenuated intensity I0; 0 = estimate per view from its unattenuated pixels"},
      {"ingest.i0_percentile", T::Double, "99.5", 50, 100, "%", "",
       "percentile of a view's pixels taken as its I0 when I0 is estimated"},
      {"ingest.saturation", T::Double, "0", 0, 1e12, "counts", "",
       "pixels at or above are saturated and repaired; 0 = no saturation check"},
      {"ingest.use_norm_chamber", T::Bool, "true", 1, kNoRange, "", "",
       "scale a configured or flood I0 by each view's norm chamber reading"},
      {"ingest.orientation", T::String, "auto", 1, kNoRange, "", "auto|HFS|FFS|HFP|FFP",
       "patient orientation on the couch; auto: the planning CT's Patient Position (HFS, with a warning, when the "
       "acquisition has none); a value that disagrees with the data is an error"},
      {"ingest.trace_sync", T::String, "xray-window", 1, kNoRange, "", "xray-window|offset",
       "how the RPM clock is aligned with the projections: the ttlin x-ray window, or ingest.trace_offset_s"},
      {"ingest.trace_offset_s", T::Double, "0", -1e9, 1e9, "s",
       "", "trace time of the first projection minus its scan time, used when ingest.trace_sync is offset"},
      {"ingest.dicom_angle_offset_deg", T::Double, "0", -360, 360, "degrees", "",
       "added to a DICOM projection's angle (RT Image Gantry Angle, XA/DX Positioner Primary Angle) to give the kV "
       "source's IEC gantry angle: 0 where the file states the imaging source's angle, as the RT Image geometry does; "
       "-90 where an OBI writes the treatment gantry's angle on its kV images"},
      {"ingest.require_trace", T::Bool, "false", 1, kNoRange, "", "", "refuse an acquisition without an RPM trace"},
      {"sorting.signal", T::String, "auto", 1, kNoRange, "", "auto|rpm|row-pca|body-area|shroud",
       "breathing signal that sorts: rpm (the trace), row-pca (attenuation per detector row, first principal "
       "component), body-area (the body outline's pixel count per view), shroud (Amsterdam shroud); auto takes the RPM "
       "trace when there is one, else the image signal of best quality"},
      {"sorting.cross_check", T::Bool, "true", 1, kNoRange, "", "",
       "also compute the image signals (row-pca, body-area, Amsterdam shroud) and report their correlations"},
      {"sorting.bins", T::Int, "10", 1, 100, "", "", "number of breathing bins (amplitude mode: even)"},
      {"sorting.mode", T::String, "phase", 1, kNoRange, "", "phase|amplitude",
       "bin by phase, or by amplitude with inhale and exhale kept apart"},
      {"sorting.phase_method", T::String, "auto", 1, kNoRange, "", "auto|device|linear|local",
       "phase from the device's own phase column (RPM), linear between end inhales, or piecewise linear through end "
       "exhale; auto: device when the signal that sorts has one, else linear"},
      {"sorting.rpm_inhale", T::String, "auto", 1, kNoRange, "", "auto|up|down",
       "which way the RPM amplitude goes on inhale; auto reads it from the RPM's own phase column"},
      {"sorting.sync_tolerance_s", T::Double, "0.2", 0, 1e6, "s", "",
       "largest accepted disagreement between the RPM x-ray window and the projections' time span; a larger one is "
       "flagged in the sort result (sort.json sync.ok, warnings)"},
      {"sorting.min_period_s", T::Double, "1.5", 0.1, 60, "s", "", "shortest breathing period searched"},
      {"sorting.max_period_s", T::Double, "12", 0.2, 120, "s", "", "longest breathing period searched"},
      {"sorting.hysteresis", T::Double, "0.3", 0.01, 0.9, "", "",
       "peak search hysteresis as a fraction of the signal's 5-95 percentile range"},
      {"sorting.max_period_deviation", T::Double, "0.35", 0.01, 10, "", "",
       "a cycle whose period differs from the median by more than this fraction is irregular"},
      {"sorting.min_amplitude_ratio", T::Double, "0.5", 0, 1, "", "",
       "a cycle whose amplitude is below this fraction of the median is irregular"},
      {"sorting.max_amplitude_ratio", T::Double, "1.4", 1, 100, "", "",
       "a cycle whose higher peak exceeds the median amplitude by this factor is irregular"},
      {"sorting.exclude_irregular", T::Bool, "true", 1, kNoRange, "", "",
       "views in irregular cycles (and RPM-flagged samples) get no bin"},
      {"sorting.exclude_extrapolated", T::Bool, "true", 1, kNoRange, "", "",
       "views before the first or after the last end inhale of the signal get no bin (their phase is extrapolated)"},
      {"sorting.min_snr", T::Double, "0", 0, 1000, "", "",
       "a cycle whose swing is below this many times its noise (RMS about the smoothed signal) is irregular; 0 = off"},
      {"sorting.min_views_per_bin", T::Int, "10", 1, 100000, "views", "",
       "a bin with fewer views cannot support a reconstruction"},
      {"sorting.max_gap_deg", T::Double, "40", 0, 360, "deg", "",
       "a bin whose largest angular gap exceeds this cannot support a reconstruction"},
      {"sorting.bin_policy", T::String, "warn", 1, kNoRange, "", "warn|error|ignore",
       "what a bin that cannot support a reconstruction is"},
      {"sorting.unusable_bin", T::String, "warn", 1, kNoRange, "", "warn|error",
       "what fdk, restore and export do with a bin that sorting marked not usable: warn, or refuse it"},
      {"sorting.body_region", T::String, "outline", 1, kNoRange, "", "outline|lung",
       "what the body-area signal counts: the pixels inside the body outline (threshold and morphology), or the lung "
       "pixels inside it"},
      {"sorting.angle_harmonics", T::Int, "4", 0, 20, "", "",
       "harmonics of the gantry angle removed from the body-area signal"},
      {"fdk.size_xy", T::Int, "0", 0, 4096, "voxels", "",
       "FDK grid along x and y, centred on the isocentre; 0 = the geometry's fully sampled field of view"},
      {"fdk.size_x", T::Int, "0", 0, 4096, "voxels", "", "FDK grid along x (patient left-right); 0 = fdk.size_xy"},
      {"fdk.size_y", T::Int, "0", 0, 4096, "voxels", "", "FDK grid along y (anterior-posterior); 0 = fdk.size_xy"},
      {"fdk.size_z", T::Int, "0", 0, 4096, "voxels", "",
       "FDK grid along z (the rotation axis); 0 = the detector's axial coverage at the isocentre"},
      {"fdk.spacing_xy_mm", T::Double, "1", 0.05, 20, "mm", "", "FDK grid: voxel spacing along x and y"},
      {"fdk.spacing_z_mm", T::Double, "1", 0.05, 20, "mm", "", "FDK grid: voxel spacing along z"},
      {"fdk.window", T::String, "hann", 1, kNoRange, "", "ram-lak|shepp-logan|cosine|hann", "ramp filter window"},
      {"fdk.cutoff", T::Double, "1", 0.05, 1, "", "", "ramp window cutoff as a fraction of the Nyquist frequency"},
      {"fdk.pad_factor", T::Int, "2", 1, 4, "", "", "rows zero padded to the power of two >= pad_factor x width"},
      {"fdk.short_scan", T::String, "auto", 1, kNoRange, "", "auto|on|off",
       "Parker short-scan weights: auto applies them when the views cover less than a full turn"},
      {"fdk.displaced_detector", T::String, "auto", 1, kNoRange, "", "auto|on|off",
       "half-fan weights: auto applies them when the detector is off-centre by more than a pixel"},
      {"fdk.gpu_memory_limit_mb", T::Double, "0", 0, 1e7, "MiB", "",
       "GPU memory FDK may use; 0 = what the card has free (past it the volume is split into slabs)"},
      {"restore.prior", T::String, "fdk", 1, kNoRange, "", "fdk|planning-ct|planning-4dct|mc-fdk",
       "prior of every phase's restore: the full-scan FDK, the planning CT rigidly aligned onto it (ct4d align), "
       "planning-4dct: one phase of the acquisition's cine 4D-CT (restore.prior_4dct_phase, sorted by ct4d sort "
       "--cine) rigidly aligned onto it, or mc-fdk: every phase restored from the full-scan FDK, then again from the "
       "motion-compensated FDK of all views through those fields (a phase keeps its first restore where the second "
       "fits its views no better)"},
      {"restore.prior_4dct_phase", T::Int, "-1", -1, 99, "", "",
       "under restore.prior planning-4dct, the phase bin of the planning 4D-CT that serves every phase's restore: the "
       "4D-CT is sorted by phase into sorting.bins bins numbered as the CBCT's in phase mode (phase 0 at end inhale: "
       "bin k is the k x 100 / sorting.bins % phase); -1: end exhale, bin sorting.bins / 2 (the bin at the 50% phase), "
       "the most reproducible state and the one the full-scan FDK it is aligned onto is nearest"},
      {"align.sampling", T::Double, "0.2", 0.001, 1, "", "", "fraction of the reference's voxels the alignment's metric samples"},
      {"align.region", T::String, "bone", 1, kNoRange, "", "body|bone",
       "where the alignment's metric looks: body, every voxel of the full-scan FDK; bone, only its voxels at or above "
       "align.bone_hu and align.region_margin_mm about them (the anatomy breathing does not move: the full-scan FDK is "
       "the mean of every breathing state, and a CT at one state aligned on the body is pulled toward that mean); less "
       "than 5 cm^3 of bone, the body (the alignment's summary says which)"},
      {"align.bone_hu", T::Double, "650", 0, 3000, "HU", "",
       "under align.region bone, the full-scan FDK's bone: its voxels at or above this (HU through "
       "physics.mu_water_per_mm)"},
      {"align.interpolation", T::String, "cubic", 1, kNoRange, "", "linear|cubic",
       "how the aligned planning CT is resampled onto the full-scan FDK's grid: linear, or cubic (a cubic B-spline, "
       "clamped at 0: the restore's warp interpolates the prior again, and two linear interpolations blur a sharp CT)"},
      {"align.region_margin_mm", T::Double, "6", 0, 50, "mm", "", "under align.region bone, the margin about the bone the metric also counts (its edges)"},
      {"align.max_shift_mm", T::Double, "80", 0.1, 1000, "mm", "",
       "an alignment that shifts the planning CT further is an error (not this scan's patient set-up)"},
      {"align.max_rotation_deg", T::Double, "15", 0.1, 180, "degrees", "", "likewise for any rotation angle of the alignment"},
      {"align.min_correlation", T::Double, "0.5", -1, 0.999, "", "",
       "a lower correlation with the full-scan FDK after alignment is an error (another anatomy)"},
      {"align.min_overlap", T::Double, "0.2", 0.01, 1, "", "",
       "a smaller fraction of the full-scan FDK's body voxels inside the CT's extent, at the start or after "
       "alignment, is an error (too little overlap to align reliably); outside the extent the aligned CT is the "
       "FDK's"},
      {"restore.levels", T::String, "60,30,15", 1, kNoRange, "", "",
       "coarse-to-fine levels, coarsest first: control spacing mm[:image downsample (1|2|4):detector binning (1..8)] "
       "(a spacing alone: the coarsest image and binning the spacing allows), each spacing equal to or half the previous"},
      {"restore.mu", T::Double, "0.05", 0, 100, "", "", "weight of TV(f) relative to the prior's TV"},
      {"restore.tv_eta", T::Double, "1e-8", 1e-20, 1, "(1/mm^2)^2", "", "eta of TV_eta: keeps flat regions finite"},
      {"restore.lambda", T::Double, "1", 0, 1e6, "", "", "weight of the bending penalty on the displacement"},
      {"restore.intensity_map", T::String, "auto", 1, kNoRange, "", "auto|off|scale|scale-offset",
       "linear map from the prior to the phase data, estimated first; auto: scale from a planning CT "
       "(planning-ct, planning-4dct); from the scan's own FDK (fdk, mc-fdk) scale-offset on a centred panel, off on "
       "an offset (half-fan) one; scale-offset from a prior of other origin"},
      {"restore.direction", T::String, "pr+", 1, kNoRange, "", "fr|pr+", "NLCG direction: Fletcher-Reeves or Polak-Ribiere+"},
      {"restore.max_iterations", T::Int, "40", 0, 100000, "", "", "NLCG iterations per level"},
      {"restore.restart_every", T::Int, "20", 0, 100000, "", "", "steepest-descent restart every n iterations (0: only on loss of descent)"},
      {"restore.gradient_tolerance", T::Double, "1e-4", 0, 1, "", "", "stop when |gradient| falls to this fraction of its start"},
      {"restore.cost_tolerance", T::Double, "1e-4", 0, 1, "", "", "stop when the relative cost decrease stays below this for 2 iterations"},
      {"restore.data_floor_margin", T::Double, "0.05", -1, 10, "", "",
       "stop when the data term reaches (1 + margin) x the noise floor estimated from the views; negative: never"},
      {"restore.initial_step_mm", T::Double, "1", 1e-4, 100, "mm", "", "first trial step: the largest coefficient moves this far"},
      {"restore.armijo_alpha", T::Double, "1e-4", 1e-10, 0.49, "", "", "Armijo sufficient decrease"},
      {"restore.armijo_beta", T::Double, "0.5", 0.01, 0.99, "", "",
       "Armijo backtracking: after a rejected trial step t, the minimiser of the quadratic through the cost, its slope and "
       "the trial's cost, within [min(0.1, beta) t, beta t]"},
      {"restore.step_growth", T::Double, "2", 1, 100, "", "", "a step accepted at once starts the next line search this much longer"},
      {"restore.max_trials", T::Int, "12", 1, 100, "", "", "cost evaluations per line search"},
      {"restore.step_fraction", T::Double, "1", 0.05, 4, "", "", "projector ray step as a fraction of a voxel along the axis each ray crosses fastest"},
      {"restore.mass_preserving", T::Bool, "false", 1, kNoRange, "", "",
       "mass-preserving warp: the phase is the warped prior times the field's Jacobian determinant (compressed tissue "
       "denser), not the warped prior alone"},
      {"restore.reproducible", T::Bool, "true", 1, kNoRange, "", "",
       "GPU: the adjoint sums in 32-bit fixed point scaled to the geometry, so a phase restores to the same volume bit for bit run to run; false: "
       "float atomics, about as fast, the last digits varying with the card's order of adds"},
      {"restore.active_threshold", T::Double, "0", 0, 0.99, "", "",
       "model only where motion is: at each level's start a control point moves only when its gradient reaches this "
       "fraction of the level's 99th percentile (or lies within restore.active_margin points of one); 0: all move"},
      {"restore.active_margin", T::Int, "1", 0, 8, "control points", "", "frozen points this close to an active one move too"},
      {"restore.target_mm", T::String, "", 1, kNoRange, "mm", "",
       "target window's centre in the prior, x,y,z patient LPS mm (a tumour's centre); with restore.target_radius_mm"},
      {"restore.target_radius_mm", T::Double, "0", 0, 1000, "mm", "",
       "target window (region-of-interest mode): every level after the first moves only the control points whose "
       "support reaches this ball about the target, the ball following the target as the field is found; 0: off"},
      {"restore.refine_iterations", T::Int, "20", 0, 1000, "", "",
       "image refinement after the deformation: at most this many iterations over the voxels themselves (data term on "
       "the full-resolution views, TV, a pull towards the warped prior), stopped at the data floor; 0: off"},
      {"restore.refine_iterations_half_fan", T::Int, "40", -1, 1000, "", "",
       "image refinement where the panel is offset (half fan): at most this many iterations, in place of "
       "restore.refine_iterations (there the step needs more to bring a tumour's edge in); -1: "
       "restore.refine_iterations there too; restore.refine_iterations 0 turns the step off on every panel"},
      {"restore.refine_mu", T::Double, "1", 0, 100, "", "", "image refinement: weight of TV(f) / TV(warped prior)"},
      {"restore.refine_mu_half_fan", T::Double, "0.7", -1, 100, "", "",
       "image refinement where the panel is offset (half fan): the TV weight in place of restore.refine_mu (there "
       "most voxels are seen by half the views); -1: restore.refine_mu there too"},
      {"restore.refine_prior_tv", T::Double, "-1", -1, 1, "", "",
       "image refinement: the share alpha of its TV taken on the change from the warped prior (prior-image "
       "compressed sensing): (1 - alpha) TV(f) + alpha TV(f - warped prior), over TV(warped prior); -1: by the "
       "prior, 1 from a planning CT or a planning 4D-CT's phase (sharp and noise-free: the step pays only for what "
       "it changes), 0 from the scan's own reconstruction (blurred by the motion: the step must sharpen it)"},
      {"restore.refine_anchor", T::Double, "0", 0, 1e6, "", "",
       "image refinement: weight of |f - warped prior|^2 / |warped prior|^2"},
      {"restore.refine_holdout", T::Bool, "false", 1, kNoRange, "", "",
       "image refinement: hold every 8th view out and keep the refined image only where it predicts them better than "
       "the warped prior (with 10-14 views a phase it rejects the step everywhere)"},
      {"restore.refine_min_arc_deg", T::Double, "120", 0, 360, "degrees", "",
       "image refinement only where the phase's views cover at least this arc (360 less their largest gap); on a "
       "shorter arc the warp alone"},
      {"restore.field_spacing_mm", T::Double, "2", 0, 100, "mm", "",
       "the stored field (--dvf, dvf_NN.mha, the DICOM registration): the model evaluated on a grid over the volume's "
       "extent at most this far apart (finer where restore.field_tolerance_mm asks); 0: every voxel of the volume"},
      {"restore.field_tolerance_mm", T::Double, "0.1", 1e-6, 10, "mm", "",
       "the stored field read back trilinearly stays this close to the full-resolution field at every voxel (its grid "
       "halves until it does)"},
      {"export.hu_calibration", T::String, "data", 1, kNoRange, "", "data|fixed|planning-ct",
       "HU map: data pins the full-scan image's air and soft-tissue peaks to -1000 HU and export.tissue_hu (one map "
       "for every phase; the fixed map where no peak is found, with the reason in the log); fixed uses "
       "physics.mu_water_per_mm; planning-ct fits the map to the planning CT's HU inside the body, aligned by ct4d align "
       "(ct4d run; ct4d export --hu-planning-ct)"},
      {"export.tissue_hu", T::Double, "20", -300, 300, "HU", "",
       "HU of the soft-tissue peak under the data HU map (a thorax's mix of muscle, fat and blood; the phantom's body)"},
      {"run.send_to", T::String, "", 1, kNoRange, "", "",
       "node names of send.nodes, comma separated, that ct4d run (and so ct4d watch) sends every phase's series and "
       "registration to by C-STORE through OUT/outbox; empty: files only"},
      {"export.uid_root", T::String, "", 1, kNoRange, "", "",
       "UID root of every UID export writes (series, instances, registrations; a new study or frame of reference in "
       "phantom mode): digits and dots, at most 32 characters; empty = DCMTK's root"},
      {"send.calling_aet", T::String, "CT4D", 1, kNoRange, "", "", "our AE title in C-STORE associations (16 characters at most)"},
      {"send.nodes", T::String, "", 1, kNoRange, "", "",
       "DICOM nodes that take C-STORE, comma separated: NAME=AETITLE@HOST:PORT, with /tls appended for DICOM over TLS "
       "(e.g. tps=TPS_AE@10.1.2.3:104,pacs=PACS@10.1.2.4:2762/tls)"},
      {"send.connect_timeout_s", T::Double, "10", 0.1, 600, "s", "", "TCP connect and association timeout"},
      {"send.dimse_timeout_s", T::Double, "30", 0.1, 3600, "s", "", "wait for each C-STORE response"},
      {"send.retries", T::Int, "3", 0, 100, "", "", "attempts after the first within one send (a failed series stays in the outbox)"},
      {"send.backoff_s", T::Double, "1", 0, 3600, "s", "", "wait before the first retry; doubled for each further one"},
      {"send.associations", T::Int, "1", 1, 16, "", "",
       "series sent at once, each on its own association (a node must accept that many; storescp without --fork "
       "takes one)"},
      {"send.tls_ca_file", T::String, "", 1, kNoRange, "", "",
       "TLS nodes (address ending in /tls): the certificates (PEM) that may sign the node's certificate"},
      {"send.tls_cert_file", T::String, "", 1, kNoRange, "", "",
       "TLS nodes: our certificate (PEM), for a node that asks for one; empty: none"},
      {"send.tls_key_file", T::String, "", 1, kNoRange, "", "", "TLS nodes: the private key (PEM, unencrypted) of send.tls_cert_file"},
      {"send.outbox", T::String, "", 1, kNoRange, "", "",
       "outbox folder of series waiting to be delivered, with the delivery journal; empty = outbox beside the export "
       "folder"},
  };
  return specs;
}

}  // namespace ct4d::pipeline
