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
