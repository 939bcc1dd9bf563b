# ct4d settings: every setting with its unit and default. A file given with
# --config holds any subset of these keys (nested as here, or dotted: "log.json: true");
# --set key=value overrides one. Unknown keys, wrong types and out-of-range values are
# errors that name the key.

# Compute backend: auto | cpu | cuda. auto uses CUDA when a device answers.
device: auto
# CPU threads for the CPU kernels; 0 = all hardware threads. Range 0..1024.
threads: 0

log:
  # JSON lines on stderr (for the service) instead of text.
  json: false
  # Least severe level logged: trace | debug | info | warn | error.
  level: info

physics:
  # [1/mm] Linear attenuation of water at the effective beam energy;
  # HU = 1000 (mu - mu_water) / mu_water. Range 1e-4..1.
  mu_water_per_mm: 0.0195

ingest:
  # Detector binning at ingest: 1 (none) or 2 (2x2 average of intensities). Range 1..2.
  binning: 1
  # [counts] Dark level subtracted from I and I0. Range 0..1e9.
  dark: 0
  # [counts] Unattenuated intensity I0; 0 = estimate per view from its unattenuated pixels.
  i0: 0
  # [%] Percentile of a view's pixels taken as its I0 when I0 is estimated. Range 50..100.
  i0_percentile: 99.5
  # [counts] Pixels at or above are saturated and repaired; 0 = no saturation check.
  saturation: 0
  # Scale a configured or flood I0 by each view's norm chamber reading.
  use_norm_chamber: true
  # Patient orientation on the couch: auto | HFS | FFS | HFP | FFP. auto: the planning
  # CT's Patient Position (HFS, with a warning, when the acquisition has none); a value
  # that disagrees with the data is an error.
  orientation: auto
  # How the RPM clock is aligned with the projections: xray-window (ttlin) | offset.
  trace_sync: xray-window
  # [s] Trace time of the first projection minus its scan time (trace_sync: offset).
  trace_offset_s: 0
  # [degrees] Added to a DICOM projection's angle (RT Image Gantry Angle, XA/DX
  # Positioner Primary Angle) to give the kV source's IEC gantry angle: 0 where the file
  # states the imaging source's angle, as the RT Image geometry does; -90 where an OBI
  # writes the treatment gantry's angle on its kV images.
  dicom_angle_offset_deg: 0
  # Refuse an acquisition without an RPM trace.
  require_trace: false

sorting:
  # Breathing signal that sorts: auto | rpm | row-pca | body-area | shroud. rpm: the
  # trace; row-pca: attenuation per detector row, combined by its first principal
  # component; body-area: the body outline's pixel count per view; shroud: the
  # Amsterdam shroud. auto takes the RPM trace when there is one, else the image
  # signal of best quality.
  signal: auto
  # Also compute the image signals (body area, shroud) and report their correlation.
  cross_check: true
  # Number of breathing bins (amplitude mode: even). Range 1..100.
  bins: 10
  # Bin by phase, or by amplitude with inhale and exhale kept apart: phase | amplitude.
  mode: phase
  # Phase from the device's own phase column (RPM), linear between end inhales, or
  # piecewise linear through end exhale: auto | device | linear | local. auto: device
  # when the signal that sorts has one, else linear.
  phase_method: auto
  # Which way the RPM amplitude goes on inhale: auto | up | down (auto: from the RPM phase).
  rpm_inhale: auto
  # [s] Largest accepted disagreement between the RPM x-ray window and the projections'
  # time span; a larger one is flagged in the sort result (sort.json sync.ok, warnings).
  sync_tolerance_s: 0.2
  # [s] Shortest breathing period searched. Range 0.1..60.
  min_period_s: 1.5
  # [s] Longest breathing period searched. Range 0.2..120.
  max_period_s: 12
  # Peak search hysteresis, fraction of the signal's 5-95 percentile range. Range 0.01..0.9.
  hysteresis: 0.3
  # A cycle whose period differs from the median by more than this fraction is irregular.
  max_period_deviation: 0.35
  # A cycle whose amplitude is below this fraction of the median is irregular. Range 0..1.
  min_amplitude_ratio: 0.5
  # A cycle whose higher peak exceeds the median amplitude by this factor is irregular.
  max_amplitude_ratio: 1.4
  # Views in irregular cycles (and RPM-flagged samples) get no bin.
  exclude_irregular: true
  # Views before the first or after the last end inhale (extrapolated phase) get no bin.
  exclude_extrapolated: true
  # A cycle whose swing is below this many times its noise is irregular; 0 = off.
  min_snr: 0
  # [views] A bin with fewer views cannot support a reconstruction.
  min_views_per_bin: 10
  # [deg] A bin whose largest angular gap exceeds this cannot support a reconstruction.
  max_gap_deg: 40
  # What a bin that cannot support a reconstruction is: warn | error | ignore.
  bin_policy: warn
  # What fdk, restore and export do with a bin that sorting marked not usable: warn | error.
  unusable_bin: warn
  # What the body-area signal counts: outline (the pixels inside the body outline,
  # threshold and morphology) | lung (the lung pixels inside it).
  body_region: outline
  # Harmonics of the gantry angle removed from the body-area signal. Range 0..20.
  angle_harmonics: 4

fdk:
  # [voxels] FDK grid along x and y, centred on the isocentre; 0 = the geometry's
  # fully sampled field of view (a full fan's nearer detector edge, a half fan's far
  # edge). Range 0..4096.
  size_xy: 0
  # [voxels] FDK grid along x (patient left-right); 0 = size_xy. Range 0..4096.
  size_x: 0
  # [voxels] FDK grid along y (anterior-posterior); 0 = size_xy. Range 0..4096.
  size_y: 0
  # [voxels] FDK grid along z (the rotation axis); 0 = the detector's axial coverage
  # at the isocentre. Range 0..4096.
  size_z: 0
  # [mm] Voxel spacing along x and y. Range 0.05..20.
  spacing_xy_mm: 1
  # [mm] Voxel spacing along z. Range 0.05..20.
  spacing_z_mm: 1
  # Ramp filter window: ram-lak | shepp-logan | cosine | hann.
  window: hann
  # Window cutoff as a fraction of the Nyquist frequency. Range 0.05..1.
  cutoff: 1
  # Rows zero padded to the power of two >= pad_factor x width. Range 1..4.
  pad_factor: 2
  # Parker short-scan weights: auto | on | off (auto: views cover less than a full turn).
  short_scan: auto
  # Half-fan weights: auto | on | off (auto: detector off-centre by more than a pixel).
  displaced_detector: auto
  # [MiB] GPU memory FDK may use; 0 = what the card has free. Range 0..1e7.
  gpu_memory_limit_mb: 0

restore:
  # Prior of every phase's restore: the full-scan FDK, the planning CT rigidly aligned
  # onto it (ct4d align), planning-4dct: one phase of the acquisition's cine 4D-CT
  # (restore.prior_4dct_phase, sorted as ct4d sort --cine sorts it) rigidly aligned onto
  # it, or mc-fdk: every phase restored from the full-scan FDK, then again from the
  # motion-compensated FDK of all views through those fields (a phase keeps its first
  # restore where the second fits its views no better). One of
  # fdk|planning-ct|planning-4dct|mc-fdk.
  prior: fdk
  # Under prior planning-4dct: the phase bin of the planning 4D-CT that serves every
  # phase's restore: the 4D-CT is sorted by phase into sorting.bins bins numbered as the
  # CBCT's in phase mode (phase 0 at end inhale: bin k is the k x 100 / sorting.bins %
  # phase). -1: end exhale, bin
  # sorting.bins / 2 (the bin at the 50% phase), the most reproducible state and the one
  # the full-scan FDK it is aligned onto is nearest. Range -1..99.
  prior_4dct_phase: -1
  # Coarse-to-fine levels, coarsest first, comma separated: control spacing [mm], optionally
  # :image downsample (1|2|4):detector binning (1..8); a spacing alone takes the coarsest
  # image (voxels <= spacing / 7.5) and binning (pixels <= those voxels) it allows. Each
  # spacing equals or halves the last. The result is always warped at full resolution.
  levels: "60,30,15"
  # Weight of TV_eta(f) relative to the prior's TV. Range 0..100.
  mu: 0.05
  # [(1/mm^2)^2] eta of TV_eta: keeps flat regions finite. Range 1e-20..1.
  tv_eta: 1e-8
  # Weight of the bending penalty on the displacement (mean squared second difference of
  # the coefficients over the control spacing). Range 0..1e6.
  lambda: 1
  # Linear map from the prior to the phase data, estimated first: auto | off | scale |
  # scale-offset. auto: scale from a planning CT (planning-ct, planning-4dct); from the
  # scan's own FDK (fdk, mc-fdk) scale-offset on a centred panel, off on an offset
  # (half-fan) one; scale-offset from a prior of other origin.
  intensity_map: auto
  # NLCG direction: fr (Fletcher-Reeves) | pr+ (Polak-Ribiere+).
  direction: pr+
  # NLCG iterations per level. Range 0..100000.
  max_iterations: 40
  # Steepest-descent restart every n iterations; 0 = only on loss of descent.
  restart_every: 20
  # Stop when |gradient| falls to this fraction of its start. Range 0..1.
  gradient_tolerance: 1e-4
  # Stop when the relative cost decrease stays below this for 2 iterations. Range 0..1.
  cost_tolerance: 1e-4
  # Stop when the data term reaches (1 + margin) x the noise floor estimated from the
  # views (discrepancy principle); negative: never. Range -1..10.
  data_floor_margin: 0.05
  # [mm] First trial step: the largest coefficient moves this far. Range 1e-4..100.
  initial_step_mm: 1
  # Armijo sufficient decrease. Range 1e-10..0.49.
  armijo_alpha: 1e-4
  # Armijo backtracking: a rejected trial step t is followed by the minimiser of the
  # quadratic through the cost, its slope and the trial's cost, kept within
  # [min(0.1, beta) t, beta t]. Range 0.01..0.99.
  armijo_beta: 0.5
  # A step accepted at once starts the next line search this much longer. Range 1..100.
  step_growth: 2
  # Cost evaluations per line search. Range 1..100.
  max_trials: 12
  # Projector ray step as a fraction of a voxel along the axis each ray crosses fastest
  # (1: a sample a voxel plane). Range 0.05..4.
  step_fraction: 1
  # Mass-preserving warp: the phase is the warped prior times the field's Jacobian
  # determinant, so tissue the field compresses becomes denser (lung at exhale, a tumour
  # smeared by the motion pulled together); false: the warped prior alone.
  mass_preserving: false
  # GPU: the adjoint sums in 32-bit fixed point scaled to the geometry, so a phase
  # restores to the same volume bit for bit run to run; false: float atomics (about as
  # fast; the last digits then vary run to run).
  reproducible: true
  # Model only where motion is: at each level's start a control point moves only when
  # the norm of its gradient reaches this fraction of the level's 99th percentile (or it
  # lies within active_margin points of one that does); the others stay frozen. 0: every
  # control point moves. Range 0..0.99.
  active_threshold: 0
  # [control points] Frozen points this close to an active one move too. Range 0..8.
  active_margin: 1
  # [mm] Target window's centre in the prior, x,y,z patient LPS mm (a tumour's centre);
  # used with target_radius_mm.
  target_mm: ""
  # [mm] Target window (region-of-interest mode): every level after the first moves only
  # the control points whose support reaches this ball about the target, the ball
  # following the target as the field is found; 0: off. Range 0..1000.
  target_radius_mm: 0
  # Image refinement after the deformation: at most this many iterations over the
  # voxels themselves (data term on the full-resolution views, TV, a pull towards the
  # warped prior), stopped at the data floor; 0: off. Range 0..1000.
  refine_iterations: 20
  # Image refinement where the panel is offset (half fan): at most this many iterations,
  # in place of restore.refine_iterations (there the step needs more to bring a tumour's
  # edge in); -1: restore.refine_iterations there too; restore.refine_iterations 0 turns
  # the step off on every panel. Range -1..1000.
  refine_iterations_half_fan: 40
  # Image refinement: weight of TV(f) / TV(warped prior). Range 0..100.
  refine_mu: 1
  # Image refinement where the panel is offset (half fan): the TV weight in place of
  # restore.refine_mu (there most voxels are seen by half the views); -1:
  # restore.refine_mu there too. Range -1..100.
  refine_mu_half_fan: 0.7
  # Image refinement: the share alpha of its TV taken on the change from the warped prior
  # (prior-image compressed sensing): (1 - alpha) TV(f) + alpha TV(f - warped prior),
  # over TV(warped prior); -1: by the prior, 1 from a planning CT or a planning 4D-CT's
  # phase (sharp and noise-free: the step pays only for what it changes), 0 from the
  # scan's own reconstruction (blurred by the motion: the step must sharpen it). Range
  # -1..1.
  refine_prior_tv: -1
  # Image refinement: weight of |f - warped prior|^2 / |warped prior|^2. Range 0..1e6.
  refine_anchor: 0
  # Image refinement: hold every 8th view out and keep the refined image only where it
  # predicts them better than the warped prior (with 10-14 views a phase it rejects the
  # step everywhere).
  refine_holdout: false
  # [degrees] Image refinement only where the phase's views cover at least this arc (360
  # less their largest gap); on a shorter arc the warp alone. Range 0..360.
  refine_min_arc_deg: 120
  # [mm] The stored field (--dvf, dvf_NN.mha, the DICOM registration): the model
  # evaluated on a grid over the volume's extent at most this far apart (finer where
  # restore.field_tolerance_mm asks); 0: every voxel of the volume. Range 0..100.
  field_spacing_mm: 2
  # [mm] The stored field read back trilinearly stays this close to the
  # full-resolution field at every voxel (its grid halves until it does). Range 1e-06..10.
  field_tolerance_mm: 0.1

align:
  # Fraction of the reference's voxels the alignment's metric samples. Range 0.001..1.
  sampling: 0.2
  # Where the alignment's metric looks: body, every voxel of the full-scan FDK; bone, only
  # its voxels at or above align.bone_hu and align.region_margin_mm about them (the anatomy
  # breathing does not move: the full-scan FDK is the mean of every breathing state, and a
  # CT at one state aligned on the body is pulled toward that mean); less than 5 cm^3 of
  # bone, the body (the alignment's summary says which). One of body, bone.
  region: bone
  # [HU] Under align.region bone, the full-scan FDK's bone: its voxels at or above this (HU
  # through physics.mu_water_per_mm). Range 0..3000.
  bone_hu: 650
  # How the aligned planning CT is resampled onto the full-scan FDK's grid: linear, or cubic
  # (a cubic B-spline, clamped at 0: the restore's warp interpolates the prior again, and
  # two linear interpolations blur a sharp CT). One of linear, cubic.
  interpolation: cubic
  # [mm] Under align.region bone, the margin about the bone the metric also counts (its
  # edges). Range 0..50.
  region_margin_mm: 6
  # [mm] An alignment that shifts the planning CT further is an error (not this scan's
  # patient set-up). Range 0.1..1000.
  max_shift_mm: 80
  # [degrees] Likewise for any rotation angle of the alignment. Range 0.1..180.
  max_rotation_deg: 15
  # A lower correlation with the full-scan FDK after alignment is an error (another
  # anatomy). Range -1..0.999.
  min_correlation: 0.5
  # A smaller fraction of the full-scan FDK's body voxels inside the CT's extent, at the
  # start or after alignment, is an error (too little overlap to align reliably); outside
  # the extent the aligned CT is the FDK's. Range 0.01..1.
  min_overlap: 0.2

export:
  # HU map: data pins the full-scan image's air and soft-tissue peaks to -1000 HU and
  # tissue_hu (one map for every phase; the fixed map where no peak is found, with the
  # reason in the log); fixed uses physics.mu_water_per_mm; planning-ct fits the map to
  # the planning CT's HU inside the body, aligned by ct4d align (ct4d run; ct4d export
  # --hu-planning-ct). One of data|fixed|planning-ct.
  hu_calibration: data
  # [HU] HU of the soft-tissue peak under the data HU map (a thorax's mix of muscle, fat
  # and blood; the phantom's body). Range -300..300.
  tissue_hu: 20
  # UID root of every UID export writes (series, instances, registrations; a new study and
  # frame of reference in phantom mode): digits and dots, at most 32 characters;
  # empty = DCMTK's root.
  uid_root: ""

run:
  # Node names of send.nodes, comma separated, that ct4d run (and so ct4d watch) sends every
  # phase's series and registration to by C-STORE through OUT/outbox; empty: files only.
  send_to: ""

send:
  # Our AE title in C-STORE associations (16 characters at most).
  calling_aet: CT4D
  # DICOM nodes that take C-STORE, comma separated: NAME=AETITLE@HOST:PORT, with /tls
  # appended for DICOM over TLS (e.g. "tps=TPS_AE@10.1.2.3:104,pacs=PACS@10.1.2.4:2762/tls").
  nodes: ""
  # [s] TCP connect and association timeout. Range 0.1..600.
  connect_timeout_s: 10
  # [s] Wait for each C-STORE response. Range 0.1..3600.
  dimse_timeout_s: 30
  # Attempts after the first within one send; a series still not delivered stays in the
  # outbox for a later `ct4d send --retry`. Range 0..100.
  retries: 3
  # [s] Wait before the first retry; doubled for each further one. Range 0..3600.
  backoff_s: 1
  # Series sent at once, each on its own association; the node must accept that many
  # (storescp without --fork takes one). Range 1..16.
  associations: 1
  # TLS nodes: the certificates (PEM) that may sign the node's certificate (the node's
  # certificate is verified against them).
  tls_ca_file: ""
  # TLS nodes: our certificate (PEM), for a node that asks for one; empty: none.
  tls_cert_file: ""
  # TLS nodes: the private key (PEM, unencrypted) of tls_cert_file.
  tls_key_file: ""
  # Outbox folder of series waiting to be delivered, with the delivery journal
  # (journal.jsonl); empty = a folder "outbox" beside the export folder.
  outbox: ""
