#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/phantom/acquisition.hpp"
#include "ct4d/recon.hpp"

namespace fs = std::filesystem;

namespace ct4d::phantom {

namespace {

double deg(double r) { return r * 180.0 / kPi; }
double rad(double d) { return d * kPi / 180.0; }

/// splitmix64: a tiny deterministic generator, one stream per (seed, purpose, index).
struct Rng {
  std::uint64_t x;
  Rng(std::uint64_t seed, std::uint64_t purpose, std::uint64_t index)
      : x(seed * 0x9E3779B97F4A7C15ull ^ (purpose + 0x632BE59BD9B4E019ull) * 0xBF58476D1CE4E5B9ull ^
          (index + 1) * 0x94D049BB133111EBull) {
    next();
    next();
  }
  std::uint64_t next() {
    std::uint64_t z = (x += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  double uniform() { return static_cast<double>(next() >> 11) * (1.0 / 9007199254740992.0); }
  double normal() {
    const double u1 = std::max(uniform(), 1e-300), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
  }
  /// Poisson deviate: Knuth's product method below 30, the normal approximation above
  /// (relative error of the variance < 1e-3 there).
  double poisson(double lambda) {
    if (lambda <= 0) return 0;
    if (lambda < 30) {
      const double l = std::exp(-lambda);
      double p = 1.0;
      int k = 0;
      do {
        ++k;
        p *= uniform();
      } while (p > l);
      return k - 1;
    }
    return std::max(0.0, std::round(lambda + std::sqrt(lambda) * normal()));
  }
};

enum Purpose : std::uint64_t { kNoise = 1, kDefects = 2, kRpm = 3, kCine = 4, kCeiling = 5 };

void write_text(const fs::path& p, const std::string& text) {
  std::ofstream f(p, std::ios::binary);
  f << text;
  f.close();
  if (!f) throw InputError(p.string(), "file", "", "cannot write");
}

void write_bytes(const fs::path& p, const std::vector<std::uint8_t>& b) {
  std::ofstream f(p, std::ios::binary);
  f.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
  f.close();
  if (!f) throw InputError(p.string(), "file", "", "cannot write");
}

std::string num(double v, int prec = 10) {
  char b[64];
  std::snprintf(b, sizeof b, "%.*g", prec, v);
  return b;
}

/// UTC calendar fields of a UNIX time.
std::tm utc(double epoch_s) {
  const std::time_t t = static_cast<std::time_t>(std::floor(epoch_s));
  std::tm out{};
  gmtime_r(&t, &out);
  return out;
}
std::string fmt_time(double epoch_s, const char* f) {
  const std::tm tm = utc(epoch_s);
  char b[64];
  std::strftime(b, sizeof b, f, &tm);
  return b;
}

/// Box blur along one axis with clamped edges (window 2r+1), in place.
void box_blur(std::vector<double>& img, std::int64_t nu, std::int64_t nv, std::int64_t r, bool along_u) {
  const std::int64_t n = along_u ? nu : nv, lines = along_u ? nv : nu;
  std::vector<double> line(static_cast<std::size_t>(n)), pref(static_cast<std::size_t>(n + 1));
  for (std::int64_t l = 0; l < lines; ++l) {
    auto at = [&](std::int64_t k) -> double& {
      return along_u ? img[static_cast<std::size_t>(k + nu * l)] : img[static_cast<std::size_t>(l + nu * k)];
    };
    pref[0] = 0;
    for (std::int64_t k = 0; k < n; ++k) pref[static_cast<std::size_t>(k + 1)] = pref[static_cast<std::size_t>(k)] + at(k);
    for (std::int64_t k = 0; k < n; ++k) {
      const std::int64_t a = std::max<std::int64_t>(0, k - r), b = std::min<std::int64_t>(n - 1, k + r);
      line[static_cast<std::size_t>(k)] = (pref[static_cast<std::size_t>(b + 1)] - pref[static_cast<std::size_t>(a)]) / static_cast<double>(b - a + 1);
    }
    for (std::int64_t k = 0; k < n; ++k) at(k) = line[static_cast<std::size_t>(k)];
  }
}

/// The expected detector counts of one view (stack order) from its line integrals: I0
/// exp(-p) plus the low-frequency scatter of the spec.
void expected_counts(const AcquisitionSpec& spec, const float* line, std::int64_t nu, std::int64_t nv, double i0,
                     std::vector<double>& inten, std::vector<double>& scatter) {
  const std::size_t npx = static_cast<std::size_t>(nu * nv);
  inten.resize(npx);
  for (std::size_t k = 0; k < npx; ++k) inten[k] = i0 * std::exp(-static_cast<double>(line[k]));
  if (spec.scatter_fraction > 0) {
    scatter = inten;
    for (int pass = 0; pass < 2; ++pass) {
      box_blur(scatter, nu, nv, std::max<std::int64_t>(1, nu / 8), true);
      box_blur(scatter, nu, nv, std::max<std::int64_t>(1, nv / 8), false);
    }
    for (std::size_t k = 0; k < npx; ++k) inten[k] += spec.scatter_fraction * scatter[k];
  }
}

/// The ceiling of one bin: every view of the scan with the phantom frozen at `st`, the
/// scan's noise and scatter (a stream of its own), as line integrals after an ideal
/// flood correction (no tube fluctuation, no dead pixels: ingest corrects both), and
/// their FDK on the truth grid with the run's default window.
Volume ceiling_fdk(const AcquisitionSpec& spec, const ScanPlan& plan, const Thorax& thorax, const BreathingState& st,
                   int bin, const Volume& grid) {
  ProjectionStack y;
  y.geometry = plan.geometry;
  y.allocate(0.f);
  const std::int64_t nu = y.nu(), nv = y.nv();
  parallel_for(y.count(), [&](std::int64_t b, std::int64_t e) {
    std::vector<double> inten, scatter;
    for (std::int64_t p = b; p < e; ++p) {
      ProjectionStack one;
      one.geometry.detector = y.geometry.detector;
      one.geometry.orientation = y.geometry.orientation;
      one.geometry.views = {y.geometry.views[static_cast<std::size_t>(p)]};
      ProjectOptions po;
      po.supersample = spec.supersample;
      project(thorax.at(st), one, po);
      expected_counts(spec, one.data.data(), nu, nv, spec.i0_counts, inten, scatter);
      Rng rng(spec.seed, kCeiling, static_cast<std::uint64_t>(bin) * 1000003u + static_cast<std::uint64_t>(p));
      const double n0 = spec.photons_per_pixel;
      float* out = y.view(p);
      for (std::int64_t k = 0; k < nu * nv; ++k) {
        double c = inten[static_cast<std::size_t>(k)];
        if (n0 > 0) c = spec.i0_counts / n0 * std::max(0.5, static_cast<double>(rng.poisson(n0 * c / spec.i0_counts)));
        out[k] = static_cast<float>(-std::log(c / spec.i0_counts));
      }
    }
  });
  recon::FdkOptions fo;
  fo.device = Device::Cpu;
  fo.window = recon::RampWindow::Hann;
  Volume v = grid;
  recon::fdk(y, v, fo);
  return v;
}

Volume truth_grid(const AcquisitionSpec& s) {
  return Volume::centred(s.truth_nx, s.truth_ny, s.truth_nz, {s.truth_spacing_mm, s.truth_spacing_mm, s.truth_spacing_mm});
}

AnalyticPhantom shifted(AnalyticPhantom p, const Vec3& shift) {
  for (Shape& s : p.shapes())
    for (int k = 0; k < 3; ++k) s.centre_mm[k] += shift[k];
  return p;
}

struct Timer {
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
  double seconds() const { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); }
};

}  // namespace

ScanPlan plan_scan(const AcquisitionSpec& spec) {
  spec.validate();
  ScanPlan plan;
  const int b = spec.binning;
  plan.geometry.detector = DetectorGrid::centred(spec.detector_nu / b, spec.detector_nv / b, spec.pixel_mm * b, spec.pixel_mm * b);
  plan.geometry.orientation = PatientOrientation::HFS;
  BreathingParams bp = spec.breathing;
  bp.seed = spec.seed;
  const double trace_duration = spec.rpm_lead_s + spec.scan_time_s + spec.rpm_tail_s;
  plan.breathing = BreathingModel(bp, trace_duration);
  ThoraxParams tp = spec.thorax;
  tp.mu_water_per_mm = spec.mu_water_per_mm;
  for (int p = 0; p < spec.views; ++p) {
    const double f = static_cast<double>(p) / spec.views;
    ViewGeometry g;
    g.sid_mm = spec.sid_mm;
    g.sdd_mm = spec.sdd_mm;
    g.gantry_angle_rad = rad(spec.start_angle_deg + spec.arc_deg * f);
    g.projection_offset_x_mm = spec.half_fan ? spec.half_fan_offset_mm : 0.0;
    plan.geometry.views.push_back(g);
    const double t = spec.scan_time_s * f;
    plan.time_s.push_back(t);
    const BreathingState st = plan.breathing.at(t + spec.rpm_lead_s);
    plan.states.push_back(st);
    plan.bin.push_back(std::min(spec.phase_bins - 1, static_cast<int>(std::floor(st.phase * spec.phase_bins))));
  }
  return plan;
}

namespace {

AcquisitionReport write_staged(const AcquisitionSpec& spec, const std::string& out_dir, const ProgressFn& progress);

}  // namespace

AcquisitionReport write_acquisition(const AcquisitionSpec& spec, const std::string& out_dir, const ProgressFn& progress) {
  try {
    return write_staged(spec, out_dir, progress);
  } catch (...) {
    // Leave nothing half-written behind.
    const fs::path out(out_dir);
    std::error_code ec;
    fs::remove_all(out.parent_path() / (out.filename().string() + ".partial"), ec);
    throw;
  }
}

namespace {

AcquisitionReport write_staged(const AcquisitionSpec& spec, const std::string& out_dir, const ProgressFn& progress) {
  Timer total;
  spec.validate();
  const fs::path out(out_dir);
  std::error_code ec;
  if (fs::exists(out) && !(fs::is_directory(out) && fs::is_empty(out)))
    throw InvalidArgument("phantom: output folder '" + out_dir + "' exists and is not empty");
  const fs::path stage = out.parent_path() / (out.filename().string() + ".partial");
  fs::remove_all(stage, ec);
  for (const char* d : {"acquisition", "rpm", "truth"}) fs::create_directories(stage / d, ec);
  if (ec) throw InputError(stage.string(), "folder", "", "cannot create: " + ec.message());
  auto report_progress = [&](double f, const char* what) {
    if (progress) progress(std::clamp(f, 0.0, 1.0), what);
  };

  const ScanPlan plan = plan_scan(spec);
  ThoraxParams tp = spec.thorax;
  tp.mu_water_per_mm = spec.mu_water_per_mm;
  const Thorax thorax(tp);
  const DetectorGrid& det = plan.geometry.detector;
  const std::int64_t nu = det.nu, nv = det.nv, npx = nu * nv;
  AcquisitionReport rep;
  rep.out_dir = out_dir;
  rep.views = spec.views;

  // Detector defects, fixed for the whole scan (file coordinates: column, file row).
  std::vector<std::uint8_t> dead(static_cast<std::size_t>(npx), 0);
  std::string defects = "kind,column,file_row,stack_row\n";
  {
    Rng r(spec.seed, kDefects, 0);
    for (int k = 0; k < spec.dead_rows; ++k) {
      const std::int64_t row = static_cast<std::int64_t>(r.uniform() * nv);
      for (std::int64_t i = 0; i < nu; ++i) dead[static_cast<std::size_t>(i + nu * row)] = 1;
      defects += "row,-1," + std::to_string(row) + "," + std::to_string(nv - 1 - row) + "\n";
    }
    for (int k = 0; k < spec.dead_pixels; ++k) {
      const std::int64_t i = static_cast<std::int64_t>(r.uniform() * nu), row = static_cast<std::int64_t>(r.uniform() * nv);
      dead[static_cast<std::size_t>(i + nu * row)] = 1;
      defects += "pixel," + std::to_string(i) + "," + std::to_string(row) + "," + std::to_string(nv - 1 - row) + "\n";
    }
  }

  // Projections: each view projected at its own state, turned into counts and encoded.
  const bool keep_truth_projections = static_cast<double>(npx) * spec.views <= 2.5e7;
  ProjectionStack truth_stack;
  truth_stack.geometry = plan.geometry;
  truth_stack.time_s = plan.time_s;
  if (keep_truth_projections) truth_stack.allocate(0.f);
  std::vector<std::string> names(static_cast<std::size_t>(spec.views));
  const bool rt_image = spec.projection_format == "rt-image";
  // RT Image: the CBCT is a study of its own; counts are stored as uint16 with a slope.
  const std::string cbct_study_uid = rt_image ? exporter::new_uid() : "", cbct_series_uid = rt_image ? exporter::new_uid() : "";
  std::vector<std::string> sop_uids;
  for (int p = 0; rt_image && p < spec.views; ++p) sop_uids.push_back(exporter::new_uid());
  const double rt_slope = std::max(1.0, std::ceil(spec.i0_counts * 1.25 / 65535.0 * 1000.0) / 1000.0);
  std::atomic<std::int64_t> bytes{0}, done{0};
  std::mutex progress_mutex;
  Timer proj_timer;
  parallel_for(spec.views, [&](std::int64_t b, std::int64_t e) {
    std::vector<double> inten(static_cast<std::size_t>(npx)), scatter;
    std::vector<std::uint32_t> counts(static_cast<std::size_t>(npx));
    for (std::int64_t p = b; p < e; ++p) {
      ProjectionStack one;
      one.geometry.detector = det;
      one.geometry.orientation = plan.geometry.orientation;
      one.geometry.views = {plan.geometry.views[static_cast<std::size_t>(p)]};
      ProjectOptions po;
      po.supersample = spec.supersample;
      project(thorax.at(plan.states[static_cast<std::size_t>(p)]), one, po);
      if (keep_truth_projections) std::copy(one.data.begin(), one.data.end(), truth_stack.view(p));
      Rng rng(spec.seed, kNoise, static_cast<std::uint64_t>(p));
      const double tube = std::max(0.5, 1.0 + spec.norm_chamber_variation * rng.normal());
      expected_counts(spec, one.data.data(), nu, nv, spec.i0_counts * tube, inten, scatter);
      const double n0 = spec.photons_per_pixel;
      for (std::int64_t r = 0; r < nv; ++r) {
        const std::int64_t j = nv - 1 - r;  // file row r holds stack row nv-1-r (row 0 superior)
        for (std::int64_t i = 0; i < nu; ++i) {
          const std::size_t fk = static_cast<std::size_t>(i + nu * r);
          double c = inten[static_cast<std::size_t>(i + nu * j)];
          if (n0 > 0) c = spec.i0_counts / n0 * rng.poisson(n0 * c / spec.i0_counts);
          if (dead[fk]) c = 0;
          counts[fk] = static_cast<std::uint32_t>(std::clamp(std::round(c), 0.0, 4294967295.0));
        }
      }
      const ViewGeometry& g = plan.geometry.views[static_cast<std::size_t>(p)];
      const double t_epoch = spec.epoch_start_s + plan.time_s[static_cast<std::size_t>(p)];
      char name[32];
      if (rt_image) {
        RtImageFields f;
        f.study_uid = cbct_study_uid;
        f.series_uid = cbct_series_uid;
        f.sop_uid = sop_uids[static_cast<std::size_t>(p)];
        f.instance_number = static_cast<int>(p + 1);
        f.acquisition_date = fmt_time(t_epoch, "%Y%m%d");
        char frac[8];
        std::snprintf(frac, sizeof frac, ".%03d", static_cast<int>(std::floor(std::fmod(t_epoch, 1.0) * 1000.0)));
        f.acquisition_time = fmt_time(t_epoch, "%H%M%S") + frac;
        double a = std::fmod(deg(g.gantry_angle_rad), 360.0);
        f.gantry_deg = a < 0 ? a + 360.0 : a;
        f.sad_mm = g.sid_mm;
        f.sid_mm = g.sdd_mm;
        f.pixel_mm = det.spacing_u_mm;
        f.detector_dx_mm = g.projection_offset_x_mm;
        f.detector_dy_mm = g.projection_offset_y_mm;  // stack v runs along +Y_r (rows flipped)
        f.rescale_slope = rt_slope;
        std::vector<std::uint16_t> px(counts.size());
        for (std::size_t k = 0; k < px.size(); ++k)
          px[k] = static_cast<std::uint16_t>(std::min(65535.0, std::round(counts[k] / rt_slope)));
        const auto file = encode_rt_image(f, px.data(), static_cast<std::uint32_t>(nu), static_cast<std::uint32_t>(nv));
        std::snprintf(name, sizeof name, "Proj_%05lld.dcm", static_cast<long long>(p));
        names[static_cast<std::size_t>(p)] = name;
        write_bytes(stage / "acquisition" / name, file);
        bytes += static_cast<std::int64_t>(file.size());
        const std::int64_t n = ++done;
        if (n % 8 == 0 || n == spec.views) {
          std::lock_guard<std::mutex> lk(progress_mutex);
          report_progress(0.7 * static_cast<double>(n) / spec.views, "projections");
        }
        continue;
      }
      HndFields h;
      h.creation_date = fmt_time(t_epoch, "%Y%m%d");
      h.creation_time = fmt_time(t_epoch, "%H:%M:%S");
      double gantry = std::fmod(deg(g.gantry_angle_rad) + 90.0, 360.0);
      if (gantry < 0) gantry += 360.0;
      h.gantry_rtn_deg = gantry;
      h.ct_projection_angle_deg = gantry - 90.0;
      h.sad_cm = spec.sid_mm / 10.0;
      h.idu_pos_vrt_cm = -(spec.sdd_mm - spec.sid_mm) / 10.0;
      h.idu_pos_lat_cm = g.projection_offset_x_mm / 10.0;
      h.idu_resolution_x_mm = det.spacing_u_mm;
      h.idu_resolution_y_mm = det.spacing_v_mm;
      h.image_resolution_x_mm = det.spacing_u_mm * spec.sid_mm / spec.sdd_mm;
      h.image_resolution_y_mm = det.spacing_v_mm * spec.sid_mm / spec.sdd_mm;
      h.blade_x_mm = 0.5 * nu * det.spacing_u_mm * spec.sid_mm / spec.sdd_mm;
      h.blade_y_mm = 0.5 * nv * det.spacing_v_mm * spec.sid_mm / spec.sdd_mm;
      h.gating_time_tag_s = t_epoch;
      h.norm_chamber = spec.norm_chamber * tube;
      const auto file = encode_hnd(h, counts.data(), static_cast<std::uint32_t>(nu), static_cast<std::uint32_t>(nv));
      std::snprintf(name, sizeof name, "Proj_%05lld.hnd", static_cast<long long>(p));
      names[static_cast<std::size_t>(p)] = name;
      write_bytes(stage / "acquisition" / name, file);
      bytes += static_cast<std::int64_t>(file.size());
      const std::int64_t n = ++done;
      if (n % 8 == 0 || n == spec.views) {
        std::lock_guard<std::mutex> lk(progress_mutex);
        report_progress(0.7 * static_cast<double>(n) / spec.views, "projections");
      }
    }
  });
  rep.seconds_projecting = proj_timer.seconds();
  rep.hnd_bytes = bytes;
  Timer write_timer;

  // Acquisition XML beside the projections (an RT Image carries its own geometry).
  if (!rt_image) {
    const double off = spec.half_fan ? spec.half_fan_offset_mm : 0.0;
    double g0 = std::fmod(spec.start_angle_deg + 90.0, 360.0);
    if (g0 < 0) g0 += 360.0;
    std::ostringstream x;
    x << "<?xml version=\"1.0\" encoding=\"utf-8\"?>\r\n<ProjectionInfo>\r\n"
      << "  <Version>1.0</Version>\r\n"
      << "  <Generator>ct4d phantom (synthetic)</Generator>\r\n"
      << "  <CalibratedSAD>" << num(spec.sid_mm) << "</CalibratedSAD>\r\n"
      << "  <CalibratedSID>" << num(spec.sdd_mm) << "</CalibratedSID>\r\n"
      << "  <CalibratedDetectorOffsetX>0</CalibratedDetectorOffsetX>\r\n"
      << "  <CalibratedDetectorOffsetY>0</CalibratedDetectorOffsetY>\r\n"
      << "  <DetectorPosLat>" << num(off) << "</DetectorPosLat>\r\n"
      << "  <FanType>" << (spec.half_fan ? "HalfFan" : "FullFan") << "</FanType>\r\n"
      << "  <DetectorSizeX>" << num(nu * det.spacing_u_mm) << "</DetectorSizeX>\r\n"
      << "  <DetectorSizeY>" << num(nv * det.spacing_v_mm) << "</DetectorSizeY>\r\n"
      << "  <ImagerSizeX>" << nu << "</ImagerSizeX>\r\n"
      << "  <ImagerSizeY>" << nv << "</ImagerSizeY>\r\n"
      << "  <ImagerResX>" << num(det.spacing_u_mm) << "</ImagerResX>\r\n"
      << "  <ImagerResY>" << num(det.spacing_v_mm) << "</ImagerResY>\r\n"
      << "  <StartAngle>" << num(g0) << "</StartAngle>\r\n"
      << "  <StopAngle>" << num(g0 + spec.arc_deg) << "</StopAngle>\r\n"
      << "  <GantryRtnSpeed>" << num(spec.arc_deg / spec.scan_time_s) << "</GantryRtnSpeed>\r\n"
      << "  <FrameRate>" << num(spec.views / spec.scan_time_s) << "</FrameRate>\r\n"
      << "  <NumberOfProjections>" << spec.views << "</NumberOfProjections>\r\n"
      << "  <KV>125</KV>\r\n  <MA>80</MA>\r\n"
      << "</ProjectionInfo>\r\n";
    write_text(stage / "acquisition" / "ProjectionInfo.xml", x.str());
  }

  // RPM trace on its own clock, the x-ray window in ttlin.
  if (spec.write_vxp) {
    Rng r(spec.seed, kRpm, 0);
    const double dur = spec.rpm_lead_s + spec.scan_time_s + spec.rpm_tail_s;
    const std::int64_t n = static_cast<std::int64_t>(std::floor(dur * spec.rpm_rate_hz)) + 1;
    const double frame = spec.scan_time_s / spec.views;
    std::vector<VxpSample> samples;
    samples.reserve(static_cast<std::size_t>(n));
    int prev_cycle = -2;
    bool p_done = false;
    for (std::int64_t k = 0; k < n; ++k) {
      const double t = static_cast<double>(k) / spec.rpm_rate_hz;
      const BreathingState st = plan.breathing.at(t);
      VxpSample s;
      s.amplitude_cm = (-spec.rpm_marker_mm * st.s + spec.rpm_noise_mm * r.normal()) / 10.0;
      s.phase_rad = 2.0 * kPi * st.phase;
      s.timestamp_ms = static_cast<std::int64_t>(std::llround(spec.rpm_clock_at_trace_start_ms + 1000.0 * t));
      s.validflag = st.irregular ? -2 : 0;
      for (double d0 : spec.rpm_dropout_at_s)
        if (t >= d0 && t < d0 + spec.rpm_dropout_s) {
          s.validflag = -1;
          if (!samples.empty()) s.amplitude_cm = samples.back().amplitude_cm;
        }
      const double ts = t - spec.rpm_lead_s;
      s.ttlin = (ts >= -0.5 / spec.rpm_rate_hz && ts <= spec.scan_time_s - frame + 0.5 / spec.rpm_rate_hz) ? 0 : 1;
      if (st.cycle != prev_cycle) {
        if (prev_cycle != -2) s.mark = 'Z';
        prev_cycle = st.cycle;
        p_done = false;
      } else if (!p_done && st.phase >= 0.5) {
        s.mark = 'P';
        p_done = true;
      }
      samples.push_back(s);
    }
    write_text(stage / "rpm" / "trace.vxp",
               vxp_text(samples, spec.rpm_rate_hz, "PHANTOM", fmt_time(spec.epoch_start_s, "%m-%d-%Y")));
  }

  // Planning CT and cine 4D-CT: one study, one frame of reference.
  const std::string study_uid = exporter::new_uid(), for_uid = exporter::new_uid();
  const double day_s = std::fmod(spec.epoch_start_s, 86400.0);
  if (spec.planning_ct) {
    BreathingState st;
    st.s = spec.planning_state_s;
    Volume ct = Volume::centred(spec.ct_nx, spec.ct_ny, spec.ct_nz, {spec.ct_pixel_mm, spec.ct_pixel_mm, spec.ct_slice_mm});
    voxelise(shifted(thorax.at(st), spec.setup_shift_mm), ct, 2);
    exporter::CtSeriesOptions o;
    o.study_instance_uid = study_uid;
    o.frame_of_reference_uid = for_uid;
    o.series_description = "Planning CT (phantom, state " + num(spec.planning_state_s, 3) + ")";
    o.series_number = 1;
    o.study_date = fmt_time(spec.epoch_start_s - 7 * 86400.0, "%Y%m%d");
    o.file_prefix = "CT";
    const auto r = exporter::write_ct_series(exporter::hu_from_mu(ct, spec.mu_water_per_mm), (stage / "planning_ct").string(), o);
    rep.files += static_cast<std::int64_t>(r.files.size());
    report_progress(0.75, "planning CT");
  }
  std::string cine_csv = "instance,position,slab_slice,z_mm,time_s,acquisition_time,state_s,state_h,phase\n";
  if (spec.cine) {
    BreathingParams bp = spec.breathing;
    bp.seed = spec.seed + 7777;
    bp.deep_breath_at_s.clear();
    bp.pause_at_s.clear();
    const double slab = spec.cine_slices_per_position * spec.cine_slice_mm;
    const int positions = std::max(1, static_cast<int>(std::ceil((spec.cine_z_to_mm - spec.cine_z_from_mm) / slab - 1e-9)));
    const double per_pos = 0.5 * (bp.period_min_s + bp.period_max_s) + 1.0;
    const int images = static_cast<int>(std::floor(per_pos / spec.cine_image_interval_s)) + 1;
    const double cine_dur = positions * (per_pos + spec.cine_couch_move_s) + 10.0;
    const BreathingModel cine_model(bp, cine_dur);
    exporter::CtSeriesOptions o;
    o.study_instance_uid = study_uid;
    o.frame_of_reference_uid = for_uid;
    o.series_description = "Cine 4DCT (phantom)";
    o.series_number = 2;
    o.study_date = fmt_time(spec.epoch_start_s - 7 * 86400.0, "%Y%m%d");
    o.image_type = "ORIGINAL\\PRIMARY\\AXIAL";
    o.file_prefix = "CINE";
    exporter::CtSeriesWriter w((stage / "cine_4dct").string(), o);
    const double cine_clock0 = std::fmod(day_s - 3600.0 + 86400.0, 86400.0);  // an hour before the CBCT's time of day
    int instance = 1;
    double t = 1.0;
    for (int pos = 0; pos < positions; ++pos) {
      const double z0 = spec.cine_z_from_mm + pos * slab + 0.5 * spec.cine_slice_mm;
      for (int m = 0; m < images; ++m, t += spec.cine_image_interval_s) {
        const BreathingState st = cine_model.at(t);
        Volume v(spec.cine_nxy, spec.cine_nxy, spec.cine_slices_per_position, {spec.cine_pixel_mm, spec.cine_pixel_mm, spec.cine_slice_mm},
                 {-0.5 * (spec.cine_nxy - 1) * spec.cine_pixel_mm, -0.5 * (spec.cine_nxy - 1) * spec.cine_pixel_mm, z0});
        voxelise(shifted(thorax.at(st), spec.setup_shift_mm), v, 2);
        std::vector<double> times(static_cast<std::size_t>(spec.cine_slices_per_position), cine_clock0 + t);
        w.add(exporter::hu_from_mu(v, spec.mu_water_per_mm), times);
        for (int k = 0; k < spec.cine_slices_per_position; ++k)
          cine_csv += std::to_string(instance++) + "," + std::to_string(pos) + "," + std::to_string(k) + "," +
                      num(z0 + k * spec.cine_slice_mm) + "," + num(t) + "," + num(cine_clock0 + t, 12) + "," +
                      num(st.s) + "," + num(st.h) + "," + num(st.phase) + "\n";
      }
      t += spec.cine_couch_move_s - spec.cine_image_interval_s;
      report_progress(0.75 + 0.1 * (pos + 1) / positions, "cine 4D-CT");
    }
    rep.files += static_cast<std::int64_t>(w.commit().files.size());
    write_text(stage / "truth" / "cine.csv", cine_csv);
  }
  rep.seconds_writing = write_timer.seconds();

  // Ground truth.
  Timer truth_timer;
  {
    std::ostringstream v;
    v << "index,file,time_s,trace_time_s,rtk_angle_deg,gantry_rtn_deg,state_s,state_h,phase,bin,cycle,irregular,"
         "gating_time_tag_s\n";
    for (int p = 0; p < spec.views; ++p) {
      const auto& st = plan.states[static_cast<std::size_t>(p)];
      const double a = deg(plan.geometry.views[static_cast<std::size_t>(p)].gantry_angle_rad);
      double gantry = std::fmod(a + 90.0, 360.0);
      if (gantry < 0) gantry += 360.0;
      v << p << ",acquisition/" << names[static_cast<std::size_t>(p)] << "," << num(plan.time_s[static_cast<std::size_t>(p)], 12) << ","
        << num(plan.time_s[static_cast<std::size_t>(p)] + spec.rpm_lead_s, 12) << "," << num(a, 12) << "," << num(gantry, 12) << ","
        << num(st.s, 12) << "," << num(st.h, 12) << "," << num(st.phase, 12) << "," << plan.bin[static_cast<std::size_t>(p)] << ","
        << st.cycle << "," << (st.irregular ? 1 : 0) << "," << num(spec.epoch_start_s + plan.time_s[static_cast<std::size_t>(p)], 16) << "\n";
    }
    write_text(stage / "truth" / "views.csv", v.str());
    write_text(stage / "truth" / "defects.csv", defects);
    write_rtk_geometry((stage / "truth" / "geometry.xml").string(), plan.geometry.views);
    if (keep_truth_projections) write_projections((stage / "truth" / "line_integrals_noiseless.mha").string(), truth_stack);
  }
  BreathingState prior;
  prior.s = spec.planning_state_s;
  std::ostringstream tj;
  tj << "{\n  \"generator\": \"ct4d phantom\",\n  \"preset\": \"" << spec.preset << "\",\n  \"seed\": " << spec.seed
     << ",\n  \"mu_water_per_mm\": " << num(spec.mu_water_per_mm) << ",\n  \"volume_unit\": \"1/mm\",\n"
     << "  \"dvf_convention\": \"x in the phase state maps to x + D(x) in the prior (planning) state: f_phase(x) = f_prior(x + D(x)), mm, LPS\",\n"
     << "  \"rows\": \"HND row 0 = most superior; truth projections use the stack order (row 0 most inferior)\",\n"
     << "  \"prior_state\": {\"s\": " << num(prior.s) << ", \"h\": 0},\n"
     << "  \"setup_shift_mm\": [" << num(spec.setup_shift_mm[0]) << ", " << num(spec.setup_shift_mm[1]) << ", "
     << num(spec.setup_shift_mm[2]) << "],\n  \"phases\": [\n";
  const Volume grid = truth_grid(spec);
  {
    Volume v = grid;
    voxelise(thorax.at(prior), v, spec.truth_supersample);
    write_volume((stage / "truth" / "planning_state.mha").string(), v);
    // Time average over the scan (what a motion-blurred full-scan FDK approaches).
    Volume acc = grid;
    acc.data.assign(acc.voxel_count(), 0.f);
    const int samples = std::min(spec.views, 40);
    for (int k = 0; k < samples; ++k) {
      const std::size_t p = static_cast<std::size_t>(static_cast<double>(k) * spec.views / samples);
      Volume one = grid;
      voxelise(thorax.at(plan.states[p]), one, 1);
      for (std::size_t i = 0; i < acc.data.size(); ++i) acc.data[i] += one.data[i] / samples;
    }
    write_volume((stage / "truth" / "mean_all_views.mha").string(), acc);
  }
  for (int b = 0; b < spec.phase_bins; ++b) {
    double ss = 0, hh = 0;
    int n = 0;
    for (int p = 0; p < spec.views; ++p)
      if (plan.bin[static_cast<std::size_t>(p)] == b) {
        ss += plan.states[static_cast<std::size_t>(p)].s;
        hh += plan.states[static_cast<std::size_t>(p)].h;
        ++n;
      }
    BreathingState st;
    st.s = n ? ss / n : 0.0;
    st.h = n ? hh / n : 0.0;
    st.phase = (b + 0.5) / spec.phase_bins;
    char name[64];
    std::snprintf(name, sizeof name, "phase_%02d.mha", b);
    Volume v = grid;
    voxelise(thorax.at(st), v, spec.truth_supersample);
    write_volume((stage / "truth" / name).string(), v);
    if (spec.truth_ceiling) {
      std::snprintf(name, sizeof name, "ceiling_phase_%02d.mha", b);
      write_volume((stage / "truth" / name).string(), ceiling_fdk(spec, plan, thorax, st, b, grid));
    }
    if (spec.truth_dvf) {
      std::vector<float> d(grid.voxel_count() * 3);
      parallel_for(grid.size[2], [&](std::int64_t k0, std::int64_t k1) {
        for (std::int64_t k = k0; k < k1; ++k)
          for (std::int64_t j = 0; j < grid.size[1]; ++j)
            for (std::int64_t i = 0; i < grid.size[0]; ++i) {
              const Vec3 dv = thorax.displacement(grid.world(static_cast<double>(i), static_cast<double>(j), static_cast<double>(k)), st, prior);
              const std::size_t idx = grid.index(i, j, k);
              for (int c = 0; c < 3; ++c) d[3 * idx + static_cast<std::size_t>(c)] = static_cast<float>(dv[c]);
            }
      });
      std::snprintf(name, sizeof name, "dvf_phase_%02d.mha", b);
      write_vector_field((stage / "truth" / name).string(), grid, d);
    }
    tj << "    {\"bin\": " << b << ", \"views\": " << n << ", \"mean_s\": " << num(st.s) << ", \"mean_h\": " << num(st.h);
    const auto names_all = thorax.names();
    for (const std::string& nm : names_all)
      if (nm.rfind("tumour", 0) == 0) {
        const Shape t = thorax.shape_at(nm, st);
        tj << ", \"" << nm << "_centre_mm\": [" << num(t.centre_mm[0]) << ", " << num(t.centre_mm[1]) << ", " << num(t.centre_mm[2]) << "]";
      }
    tj << "}" << (b + 1 < spec.phase_bins ? "," : "") << "\n";
    report_progress(0.85 + 0.15 * (b + 1) / spec.phase_bins, "ground truth");
  }
  tj << "  ]\n}\n";
  write_text(stage / "truth" / "truth.json", tj.str());
  rep.seconds_truth = truth_timer.seconds();

  {
    std::ostringstream j;
    j << "{\n  \"preset\": \"" << spec.preset << "\",\n  \"seed\": " << spec.seed << ",\n  \"overrides\": {";
    for (std::size_t k = 0; k < spec.overrides.size(); ++k)
      j << (k ? ", " : "") << "\"" << spec.overrides[k].first << "\": \"" << spec.overrides[k].second << "\"";
    j << "},\n  \"views\": " << spec.views << ",\n  \"detector\": [" << nu << ", " << nv << "],\n  \"pixel_mm\": "
      << num(det.spacing_u_mm) << ",\n  \"half_fan\": " << (spec.half_fan ? "true" : "false") << ",\n  \"scan_time_s\": "
      << num(spec.scan_time_s) << ",\n  \"arc_deg\": " << num(spec.arc_deg) << ",\n  \"start_angle_deg\": "
      << num(spec.start_angle_deg) << ",\n  \"rpm_lead_s\": " << num(spec.rpm_lead_s) << ",\n  \"i0_counts\": "
      << num(spec.i0_counts) << ",\n  \"photons_per_pixel\": " << num(spec.photons_per_pixel) << ",\n  \"settings\": {";
    const auto all = settings_of(spec);
    for (std::size_t k = 0; k < all.size(); ++k)
      j << (k ? "," : "") << "\n    \"" << all[k].first << "\": \"" << all[k].second << "\"";
    j << "\n  }\n}\n";
    write_text(stage / "phantom.json", j.str());
  }

  if (fs::exists(out)) fs::remove(out, ec);
  fs::rename(stage, out, ec);
  if (ec) throw InputError(out_dir, "folder", stage.string(), "cannot rename the finished acquisition into place: " + ec.message());
  rep.files += spec.views;
  rep.seconds_total = total.seconds();
  rep.written = {"acquisition/", "rpm/trace.vxp", "planning_ct/", "truth/"};
  if (spec.cine) rep.written.push_back("cine_4dct/");
  report_progress(1.0, "done");
  return rep;
}

}  // namespace

}  // namespace ct4d::phantom
