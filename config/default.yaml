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
  # Patient orientation on the couch: HFS | FFS | HFP | FFP.
  orientation: HFS
  # How the RPM clock is aligned with the projections: xray-window (ttlin) | offset.
  trace_sync: xray-window
  # [s] Trace time of the first projection minus its scan time (trace_sync: offset).
  trace_offset_s: 0
  # Refuse an acquisition without an RPM trace.
  require_trace: false
