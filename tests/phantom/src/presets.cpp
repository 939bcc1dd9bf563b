#include <cmath>
#include <functional>
#include <map>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/phantom/acquisition.hpp"

namespace ct4d::phantom {

namespace {

double to_double(const std::string& key, const std::string& v) {
  try {
    std::size_t used = 0;
    const double d = std::stod(v, &used);
    if (used != v.size() || !std::isfinite(d)) throw std::invalid_argument(v);
    return d;
  } catch (const std::exception&) {
    throw ConfigError(key, v, "expected a number");
  }
}
long long to_int(const std::string& key, const std::string& v) {
  const double d = to_double(key, v);
  if (d != std::floor(d) || std::abs(d) > 9e15) throw ConfigError(key, v, "expected an integer");
  return static_cast<long long>(d);
}
bool to_bool(const std::string& key, const std::string& v) {
  if (v == "true" || v == "1" || v == "yes" || v == "on") return true;
  if (v == "false" || v == "0" || v == "no" || v == "off") return false;
  throw ConfigError(key, v, "expected true or false");
}
std::vector<double> to_list(const std::string& key, const std::string& v) {
  std::vector<double> out;
  std::stringstream ss(v);
  std::string item;
  while (std::getline(ss, item, ','))
    if (!item.empty()) out.push_back(to_double(key, item));
  return out;
}

std::string text(double v) {
  std::ostringstream o;
  o.precision(10);
  o << v;
  return o.str();
}
std::string text(const std::vector<double>& v) {
  std::string s;
  for (double d : v) s += (s.empty() ? "" : ",") + text(d);
  return s;
}

struct Entry {
  std::function<void(AcquisitionSpec&, const std::string&, const std::string&)> set;
  std::function<std::string(const AcquisitionSpec&)> get;
};

const std::map<std::string, Entry>& setters() {
  static const std::map<std::string, Entry> m = [] {
    std::map<std::string, Entry> s;
#define CT4D_D(key, field)                                                                                     \
  s[key] = {[](AcquisitionSpec& a, const std::string& k, const std::string& v) { a.field = to_double(k, v); }, \
            [](const AcquisitionSpec& a) { return text(static_cast<double>(a.field)); }}
#define CT4D_I(key, field)                                                                                     \
  s[key] = {[](AcquisitionSpec& a, const std::string& k, const std::string& v) {                               \
              a.field = static_cast<decltype(a.field)>(to_int(k, v));                                          \
            },                                                                                                 \
            [](const AcquisitionSpec& a) { return text(static_cast<double>(a.field)); }}
#define CT4D_B(key, field)                                                                                     \
  s[key] = {[](AcquisitionSpec& a, const std::string& k, const std::string& v) { a.field = to_bool(k, v); },   \
            [](const AcquisitionSpec& a) { return std::string(a.field ? "true" : "false"); }}
#define CT4D_L(key, field)                                                                                     \
  s[key] = {[](AcquisitionSpec& a, const std::string& k, const std::string& v) { a.field = to_list(k, v); },   \
            [](const AcquisitionSpec& a) { return text(a.field); }}
    s["projection_format"] = {[](AcquisitionSpec& a, const std::string&, const std::string& v) { a.projection_format = v; },
                              [](const AcquisitionSpec& a) { return a.projection_format; }};
    CT4D_I("seed", seed);
    CT4D_D("mu_water_per_mm", mu_water_per_mm);
    CT4D_D("sid_mm", sid_mm);
    CT4D_D("sdd_mm", sdd_mm);
    CT4D_I("detector_nu", detector_nu);
    CT4D_I("detector_nv", detector_nv);
    CT4D_D("pixel_mm", pixel_mm);
    CT4D_I("binning", binning);
    CT4D_B("half_fan", half_fan);
    CT4D_D("half_fan_offset_mm", half_fan_offset_mm);
    CT4D_D("start_angle_deg", start_angle_deg);
    CT4D_D("arc_deg", arc_deg);
    CT4D_D("scan_time_s", scan_time_s);
    CT4D_I("views", views);
    CT4D_I("supersample", supersample);
    CT4D_D("i0_counts", i0_counts);
    CT4D_D("photons_per_pixel", photons_per_pixel);
    CT4D_D("scatter_fraction", scatter_fraction);
    CT4D_D("norm_chamber_variation", norm_chamber_variation);
    CT4D_D("norm_chamber", norm_chamber);
    CT4D_I("dead_pixels", dead_pixels);
    CT4D_I("dead_rows", dead_rows);
    CT4D_D("epoch_start_s", epoch_start_s);
    CT4D_B("write_vxp", write_vxp);
    CT4D_D("rpm_rate_hz", rpm_rate_hz);
    CT4D_D("rpm_lead_s", rpm_lead_s);
    CT4D_D("rpm_tail_s", rpm_tail_s);
    CT4D_D("rpm_marker_mm", rpm_marker_mm);
    CT4D_D("rpm_noise_mm", rpm_noise_mm);
    CT4D_L("rpm_dropout_at_s", rpm_dropout_at_s);
    CT4D_D("rpm_dropout_s", rpm_dropout_s);
    CT4D_B("planning_ct", planning_ct);
    CT4D_D("planning_state_s", planning_state_s);
    CT4D_I("ct_nx", ct_nx);
    CT4D_I("ct_ny", ct_ny);
    CT4D_I("ct_nz", ct_nz);
    CT4D_D("ct_pixel_mm", ct_pixel_mm);
    CT4D_D("ct_slice_mm", ct_slice_mm);
    CT4D_D("setup_shift_x_mm", setup_shift_mm[0]);
    CT4D_D("setup_shift_y_mm", setup_shift_mm[1]);
    CT4D_D("setup_shift_z_mm", setup_shift_mm[2]);
    CT4D_B("cine", cine);
    CT4D_I("cine_slices_per_position", cine_slices_per_position);
    CT4D_D("cine_slice_mm", cine_slice_mm);
    CT4D_D("cine_pixel_mm", cine_pixel_mm);
    CT4D_I("cine_nxy", cine_nxy);
    CT4D_D("cine_z_from_mm", cine_z_from_mm);
    CT4D_D("cine_z_to_mm", cine_z_to_mm);
    CT4D_D("cine_image_interval_s", cine_image_interval_s);
    CT4D_D("cine_couch_move_s", cine_couch_move_s);
    CT4D_I("phase_bins", phase_bins);
    CT4D_I("truth_nx", truth_nx);
    CT4D_I("truth_ny", truth_ny);
    CT4D_I("truth_nz", truth_nz);
    CT4D_D("truth_spacing_mm", truth_spacing_mm);
    CT4D_I("truth_supersample", truth_supersample);
    CT4D_B("truth_dvf", truth_dvf);
    CT4D_B("truth_ceiling", truth_ceiling);
    CT4D_D("breathing.period_min_s", breathing.period_min_s);
    CT4D_D("breathing.period_max_s", breathing.period_max_s);
    CT4D_D("breathing.amplitude_variation", breathing.amplitude_variation);
    CT4D_I("breathing.n", breathing.n);
    CT4D_D("breathing.drift_per_s", breathing.drift_per_s);
    CT4D_D("breathing.start_phase", breathing.start_phase);
    CT4D_L("breathing.deep_breath_at_s", breathing.deep_breath_at_s);
    CT4D_D("breathing.deep_breath_factor", breathing.deep_breath_factor);
    CT4D_L("breathing.pause_at_s", breathing.pause_at_s);
    CT4D_D("breathing.pause_s", breathing.pause_s);
    CT4D_D("thorax.body_semi_lr_mm", thorax.body_semi_lr_mm);
    CT4D_D("thorax.body_semi_ap_mm", thorax.body_semi_ap_mm);
    CT4D_D("thorax.body_half_length_mm", thorax.body_half_length_mm);
    CT4D_D("thorax.lateral_scale", thorax.lateral_scale);
    CT4D_B("thorax.ribs", thorax.ribs);
    CT4D_B("thorax.orientation_markers", thorax.orientation_markers);
    s["static"] = {[](AcquisitionSpec& a, const std::string& k, const std::string& v) {
                     if (to_bool(k, v)) a.thorax.motion = MotionParams{0, 0, 0, 0, 0, 0, 0};
                   },
                   [](const AcquisitionSpec& a) {
                     const MotionParams& m = a.thorax.motion;
                     const bool still = m.diaphragm_si_mm == 0 && m.tumour_si_mm == 0 && m.tumour_ap_mm == 0 &&
                                        m.tumour_hysteresis_mm == 0 && m.tumour_lr_mm == 0 && m.chest_wall_ap_mm == 0 &&
                                        m.heart_si_mm == 0;
                     return std::string(still ? "true" : "false");
                   }};
    CT4D_D("thorax.lung_hu", thorax.lung_hu);
    CT4D_D("motion.diaphragm_si_mm", thorax.motion.diaphragm_si_mm);
    CT4D_D("motion.tumour_si_mm", thorax.motion.tumour_si_mm);
    CT4D_D("motion.tumour_ap_mm", thorax.motion.tumour_ap_mm);
    CT4D_D("motion.tumour_hysteresis_mm", thorax.motion.tumour_hysteresis_mm);
    CT4D_D("motion.tumour_lr_mm", thorax.motion.tumour_lr_mm);
    CT4D_D("motion.chest_wall_ap_mm", thorax.motion.chest_wall_ap_mm);
    CT4D_D("motion.heart_si_mm", thorax.motion.heart_si_mm);
    s["tumour.diameter_mm"] = {[](AcquisitionSpec& a, const std::string& k, const std::string& v) {
                                 const double d = to_double(k, v);
                                 for (auto& t : a.thorax.tumours) t.semi_axes_mm = {0.5 * d, 0.45 * d, 0.55 * d};
                               },
                               [](const AcquisitionSpec& a) {
                                 return a.thorax.tumours.empty() ? std::string("0") : text(2.0 * a.thorax.tumours[0].semi_axes_mm[0]);
                               }};
#undef CT4D_D
#undef CT4D_I
#undef CT4D_B
#undef CT4D_L
    return s;
  }();
  return m;
}

void cfg(bool ok, const std::string& key, double v, const std::string& why) {
  if (!ok) {
    std::ostringstream o;
    o << v;
    throw ConfigError("phantom." + key, o.str(), why);
  }
}

}  // namespace

void AcquisitionSpec::validate() const {
  cfg(views >= 2 && views <= 100000, "views", views, "expected 2..100000");
  if (projection_format != "hnd" && projection_format != "rt-image")
    throw ConfigError("phantom.projection_format", projection_format, "expected hnd or rt-image");
  cfg(binning == 1 || binning == 2 || binning == 4 || binning == 8, "binning", binning, "expected 1, 2, 4 or 8");
  cfg(detector_nu > 0 && detector_nu % binning == 0, "detector_nu", detector_nu, "must be a positive multiple of binning");
  cfg(detector_nv > 0 && detector_nv % binning == 0, "detector_nv", detector_nv, "must be a positive multiple of binning");
  cfg((detector_nu / binning) % 4 == 0 && detector_nu / binning >= 4, "detector_nu", detector_nu,
      "binned width must be a multiple of 4 (HND encoding)");
  cfg(detector_nv / binning >= 2, "detector_nv", detector_nv, "binned height must be >= 2");
  cfg(pixel_mm > 0, "pixel_mm", pixel_mm, "expected > 0 (mm)");
  cfg(sid_mm > 0 && sdd_mm > sid_mm, "sdd_mm", sdd_mm, "expected sdd > sid > 0 (mm)");
  cfg(scan_time_s > 0, "scan_time_s", scan_time_s, "expected > 0 (s)");
  cfg(std::abs(arc_deg) > 0 && std::abs(arc_deg) <= 720, "arc_deg", arc_deg, "expected 0 < |arc| <= 720 (degrees)");
  cfg(supersample >= 1 && supersample <= 8, "supersample", supersample, "expected 1..8");
  cfg(i0_counts > 1 && i0_counts < 4e9, "i0_counts", i0_counts, "expected 1 < I0 < 4e9 (counts)");
  cfg(photons_per_pixel >= 0, "photons_per_pixel", photons_per_pixel, "expected >= 0 (0 = no noise)");
  cfg(norm_chamber_variation >= 0 && norm_chamber_variation < 0.2, "norm_chamber_variation", norm_chamber_variation,
      "expected 0..0.2 (relative)");
  cfg(norm_chamber > 0, "norm_chamber", norm_chamber, "expected > 0");
  cfg(scatter_fraction >= 0 && scatter_fraction < 5, "scatter_fraction", scatter_fraction, "expected 0..5");
  cfg(dead_pixels >= 0 && dead_rows >= 0 && dead_rows < detector_nv / binning, "dead_rows", dead_rows, "expected 0..rows-1");
  cfg(rpm_rate_hz >= 1 && rpm_rate_hz <= 100, "rpm_rate_hz", rpm_rate_hz, "expected 1..100 (Hz)");
  cfg(rpm_lead_s >= 0 && rpm_tail_s >= 0, "rpm_lead_s", rpm_lead_s, "expected >= 0 (s)");
  cfg(ct_nx > 0 && ct_ny > 0 && ct_nz > 0 && ct_nx <= 2048 && ct_ny <= 2048 && ct_nz <= 4096, "ct_nx", ct_nx, "bad planning CT size");
  cfg(ct_pixel_mm > 0 && ct_slice_mm > 0, "ct_pixel_mm", ct_pixel_mm, "expected > 0 (mm)");
  cfg(phase_bins >= 1 && phase_bins <= 100, "phase_bins", phase_bins, "expected 1..100");
  cfg(truth_nx > 0 && truth_ny > 0 && truth_nz > 0 && truth_nx * truth_ny * truth_nz <= 512ll * 512 * 512, "truth_nx",
      truth_nx, "bad truth grid size");
  cfg(truth_spacing_mm > 0, "truth_spacing_mm", truth_spacing_mm, "expected > 0 (mm)");
  cfg(truth_supersample >= 1 && truth_supersample <= 8, "truth_supersample", truth_supersample, "expected 1..8");
  cfg(cine_slices_per_position >= 1 && cine_slice_mm > 0 && cine_pixel_mm > 0 && cine_nxy > 0 && cine_nxy <= 1024,
      "cine_slices_per_position", cine_slices_per_position, "bad cine geometry");
  cfg(cine_z_to_mm > cine_z_from_mm, "cine_z_to_mm", cine_z_to_mm, "expected > cine_z_from_mm");
  cfg(cine_image_interval_s > 0 && cine_couch_move_s >= 0, "cine_image_interval_s", cine_image_interval_s, "expected > 0 (s)");
}

std::vector<std::string> preset_names() {
  return {"tiny", "small", "clinical", "few-views", "short-arc", "large-motion", "low-dose", "truncation",
          "bad-pixels", "irregular", "half-fan"};
}

AcquisitionSpec preset(const std::string& name) {
  AcquisitionSpec a;
  a.preset = name;
  // tiny: 120 views over a one-minute turn (2 frames/s), 128x96 pixels of 3.104 mm
  // (1024x768 binned 8x8), 64x64x48 truth at 4 mm.
  a.views = 120;
  a.scan_time_s = 60;
  a.binning = 8;
  a.truth_nx = 64;
  a.truth_ny = 64;
  a.truth_nz = 48;
  a.truth_spacing_mm = 4;
  a.ct_nx = 64;
  a.ct_ny = 64;
  a.ct_nz = 48;
  a.ct_pixel_mm = 5;
  a.ct_slice_mm = 5;
  a.cine_nxy = 64;
  a.cine_pixel_mm = 4;
  a.cine_z_from_mm = -40;
  a.cine_z_to_mm = 40;
  if (name == "tiny") return a;
  if (name == "small" || name == "clinical") {
    // small: a one-minute 3D turn at the OBI's frame rate (680 views), 256x192 pixels.
    a.views = 680;
    a.binning = 4;
    a.truth_nx = 128;
    a.truth_ny = 128;
    a.truth_nz = 96;
    a.truth_spacing_mm = 2;
    a.truth_ceiling = false;  // ten more 680-view scans: ct4d phantom --set truth_ceiling=true
    a.ct_nx = 128;
    a.ct_ny = 128;
    a.ct_nz = 100;
    a.ct_pixel_mm = 2.5;
    a.ct_slice_mm = 2.5;
    a.cine = true;
    a.cine_nxy = 128;
    a.cine_pixel_mm = 2.5;
    a.cine_z_from_mm = -80;
    a.cine_z_to_mm = 80;
    if (name == "small") return a;
    // clinical: a 4-minute 4D scan (2640 views at 11 frames/s, 1.5 degrees/s), full
    // 1024x768 detector, half fan, 512x512 planning CT.
    a.views = 2640;
    a.scan_time_s = 240;
    a.binning = 1;
    a.half_fan = true;
    a.truth_nx = 192;
    a.truth_ny = 192;
    a.truth_nz = 100;
    a.truth_spacing_mm = 2;
    a.ct_nx = 512;
    a.ct_ny = 512;
    a.ct_nz = 144;
    a.ct_pixel_mm = 0.9766;
    a.ct_slice_mm = 2.5;
    a.cine_nxy = 512;
    a.cine_pixel_mm = 0.9766;
    a.cine_z_from_mm = -120;
    a.cine_z_to_mm = 120;
    return a;
  }
  if (name == "few-views") {
    a.views = 40;  // 4 per phase bin
    return a;
  }
  if (name == "short-arc") {
    a.arc_deg = 40;
    a.scan_time_s = 40.0 / 6.0;  // 6 degrees/s
    a.views = 74;                // about 11 frames/s
    a.start_angle_deg = -20;
    return a;
  }
  if (name == "large-motion") {
    a.thorax.motion.diaphragm_si_mm = 30;
    a.thorax.motion.tumour_si_mm = 30;
    a.thorax.motion.tumour_ap_mm = 4;
    a.thorax.motion.chest_wall_ap_mm = 5;
    return a;
  }
  if (name == "low-dose") {
    a.photons_per_pixel = 500;
    return a;
  }
  if (name == "truncation") {
    a.thorax.lateral_scale = 1.4;  // 350 mm wide: beyond the 262 mm full-fan field
    return a;
  }
  if (name == "bad-pixels") {
    a.dead_pixels = 150;
    a.dead_rows = 2;
    return a;
  }
  if (name == "irregular") {
    a.breathing.period_min_s = 3;
    a.breathing.period_max_s = 6;
    a.breathing.amplitude_variation = 0.3;
    a.breathing.drift_per_s = 0.003;
    a.breathing.deep_breath_at_s = {35};
    a.breathing.pause_at_s = {55};
    a.rpm_dropout_at_s = {70};
    return a;
  }
  if (name == "half-fan") {
    a.half_fan = true;
    return a;
  }
  std::string all;
  for (const auto& n : preset_names()) all += (all.empty() ? "" : ", ") + n;
  throw ConfigError("phantom.preset", name, "expected one of " + all);
}

void apply_setting(AcquisitionSpec& spec, const std::string& key, const std::string& value) {
  const auto& m = setters();
  const auto it = m.find(key);
  if (it == m.end()) throw ConfigError("phantom." + key, value, "unknown phantom setting (see `ct4d phantom --list`)");
  it->second.set(spec, key, value);
  spec.overrides.emplace_back(key, value);
}

std::vector<std::string> setting_keys() {
  std::vector<std::string> k;
  for (const auto& [name, f] : setters()) k.push_back(name);
  return k;
}

std::vector<std::pair<std::string, std::string>> settings_of(const AcquisitionSpec& spec) {
  std::vector<std::pair<std::string, std::string>> out;
  for (const auto& [name, e] : setters()) out.emplace_back(name, e.get(spec));
  return out;
}

}  // namespace ct4d::phantom
