// Acquisition XML, file-format dispatch, folder discovery, the manifest and the whole
// ingest of one acquisition.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <set>

#include <nlohmann/json.hpp>

#include "ct4d/core/file_io.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/core/utf8.hpp"
#include "ct4d/core/xml_lite.hpp"
#include "ct4d/ingest.hpp"
#include "util.hpp"

namespace fs = std::filesystem;

namespace ct4d::ingest {

using detail::num;

namespace {


enum class Kind { HND, HNC, XIM, DICOM, VXP, DAT, XML, Unknown };

Kind sniff(const std::uint8_t* b, std::size_t n, const std::string& name) {
  if (n >= 26 && std::memcmp(b, "VARIAN_VA_INTERNAL_HND", 22) == 0) {
    const std::string ext = detail::lower(fs::path(name).extension().string());
    return ext == ".hnc" ? Kind::HNC : Kind::HND;
  }
  if (n >= 6 && std::memcmp(b, "VMS.XI", 6) == 0) return Kind::XIM;
  if (n >= 132 && std::memcmp(b + 128, "DICM", 4) == 0) return Kind::DICOM;
  std::size_t a = 0;
  while (a < n && a < 64 && (b[a] == ' ' || b[a] == '\r' || b[a] == '\n' || b[a] == '\t' || b[a] == 0xEF || b[a] == 0xBB || b[a] == 0xBF)) ++a;
  if (n - a >= 8 && std::memcmp(b + a, "[Header]", 8) == 0) return Kind::VXP;
  if (n - a >= 3 && std::memcmp(b + a, "CRC", 3) == 0) return Kind::DAT;
  if (n - a >= 1 && b[a] == '<') return Kind::XML;
  const std::string ext = detail::lower(fs::path(name).extension().string());
  if (ext == ".hnd") return Kind::HND;
  if (ext == ".hnc") return Kind::HNC;
  if (ext == ".xim") return Kind::XIM;
  return Kind::Unknown;
}

const char* kind_name(Kind k) {
  switch (k) {
    case Kind::HND: return "HND";
    case Kind::HNC: return "HNC";
    case Kind::XIM: return "XIM";
    case Kind::DICOM: return "DICOM";
    case Kind::VXP: return "VXP";
    case Kind::DAT: return "DAT";
    case Kind::XML: return "XML";
    default: return "unknown";
  }
}

std::vector<std::uint8_t> read_head(const std::string& path, std::size_t n, std::uint64_t& size) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(path, "file", path, "cannot be opened for reading");
  f.seekg(0, std::ios::end);
  size = static_cast<std::uint64_t>(f.tellg());
  f.seekg(0);
  std::vector<std::uint8_t> b(static_cast<std::size_t>(std::min<std::uint64_t>(n, size)));
  if (!b.empty()) f.read(reinterpret_cast<char*>(b.data()), static_cast<std::streamsize>(b.size()));
  return b;
}

const xml_lite::Node* find_any(const xml_lite::Node& root, std::initializer_list<const char*> names) {
  for (const char* n : names)
    if (const auto* p = root.find_deep(n)) return p;
  return nullptr;
}

double xml_number(const xml_lite::Node& root, std::initializer_list<const char*> names, const std::string& source,
                  double fallback) {
  const auto* p = find_any(root, names);
  if (!p) return fallback;
  return xml_lite::to_double(p->text, source, p->name);
}

}  // namespace

// ---------------------------------------------------------------------------------

AcquisitionInfo parse_acquisition_xml(const std::string& text, const std::string& source) {
  const xml_lite::Node root = xml_lite::parse(text, source);
  AcquisitionInfo a;
  a.file = source;
  if (root.find_deep("CalibratedSAD") || root.find_deep("CalibratedSID")) {
    a.kind = "OBI";
    a.sad_mm = xml_number(root, {"CalibratedSAD"}, source, NAN);
    a.sdd_mm = xml_number(root, {"CalibratedSID"}, source, NAN);
    const auto* fan = root.find_deep("FanType");
    a.fan_type = fan ? fan->text : "";
    a.half_fan = detail::lower(a.fan_type) == "halffan";
    const double ox = xml_number(root, {"CalibratedDetectorOffsetX"}, source, 0.0);
    const double lat = xml_number(root, {"DetectorPosLat"}, source, NAN);
    if (a.half_fan && !std::isfinite(lat))
      throw InputError(source, "DetectorPosLat", "(missing)", "a HalfFan acquisition needs the detector's lateral position");
    a.offset_x_mm = a.half_fan ? ox + lat : ox;
    a.offset_y_mm = xml_number(root, {"CalibratedDetectorOffsetY"}, source, 0.0);
    a.start_angle_deg = xml_number(root, {"StartAngle"}, source, NAN);
    a.stop_angle_deg = xml_number(root, {"StopAngle"}, source, NAN);
    a.number_of_projections = static_cast<std::int64_t>(xml_number(root, {"NumberOfProjections"}, source, 0));
  } else if (root.find_deep("SAD") || root.find_deep("SID")) {
    a.kind = "TrueBeam";
    a.sad_mm = xml_number(root, {"SAD"}, source, NAN);
    a.sdd_mm = xml_number(root, {"SID"}, source, NAN);
    // Scan.xml gives SAD/SID in cm on the machines seen; a value under 300 is cm.
    if (std::isfinite(a.sad_mm) && a.sad_mm < 300) a.sad_mm *= 10.0;
    if (std::isfinite(a.sdd_mm) && a.sdd_mm < 300) a.sdd_mm *= 10.0;
    const auto* fan = find_any(root, {"Fan", "FanType"});
    a.fan_type = fan ? fan->text : "";
    a.half_fan = detail::lower(a.fan_type).find("half") != std::string::npos;
    a.offset_x_mm = xml_number(root, {"ImagerLat"}, source, 0.0);
    a.imager_res_x_mm = xml_number(root, {"ImagerResX"}, source, NAN);
    a.imager_res_y_mm = xml_number(root, {"ImagerResY"}, source, NAN);
    a.imager_size_x = static_cast<std::int64_t>(xml_number(root, {"ImagerSizeX"}, source, 0));
    a.imager_size_y = static_cast<std::int64_t>(xml_number(root, {"ImagerSizeY"}, source, 0));
    a.start_angle_deg = xml_number(root, {"StartAngle"}, source, NAN);
    a.stop_angle_deg = xml_number(root, {"StopAngle"}, source, NAN);
  } else {
    throw InputError(source, "root", root.children.empty() ? "(empty)" : root.children[0].name,
                     "neither OBI (CalibratedSAD) nor TrueBeam (SAD) acquisition XML");
  }
  for (auto [name, v] : {std::pair<const char*, double>{"SAD", a.sad_mm}, {"SID", a.sdd_mm}}) {
    if (!std::isfinite(v)) throw InputError(source, std::string(a.kind == "OBI" ? "Calibrated" : "") + name, "(missing)", "required");
    if (!(v > 10 && v < 10000)) throw InputError(source, name, num(v), "outside 10..10000 mm");
  }
  if (!(a.sdd_mm > a.sad_mm)) throw InputError(source, "SID", num(a.sdd_mm), "not larger than SAD " + num(a.sad_mm));
  if (std::abs(a.offset_x_mm) > 1000) throw InputError(source, "detector offset x", num(a.offset_x_mm), "implausible (> 1000 mm)");
  return a;
}

AcquisitionInfo read_acquisition_xml(const std::string& path) {
  return parse_acquisition_xml(detail::read_file_text(path), path);
}

RawProjection read_projection(const std::string& path) {
  const auto b = detail::read_file_bytes(path);
  switch (sniff(b.data(), b.size(), path)) {
    case Kind::HND: return parse_hnd(b.data(), b.size(), path);
    case Kind::HNC: return parse_hnc(b.data(), b.size(), path);
    case Kind::XIM: return parse_xim(b.data(), b.size(), path);
    case Kind::DICOM: return parse_dicom_projection(b.data(), b.size(), path);
    default: throw InputError(path, "format", std::to_string(b.size()) + " bytes", "not a supported projection file");
  }
}

namespace {

/// Metadata of a projection without decoding its pixels where the format allows.
RawProjection read_projection_meta(const std::string& path) {
  std::uint64_t size = 0;
  auto head = read_head(path, 1024, size);
  const Kind k = sniff(head.data(), head.size(), path);
  if (k == Kind::HND || k == Kind::HNC) {
    const std::size_t hs = k == Kind::HND ? 1024 : 512;
    if (head.size() < hs) throw InputError(path, "header", std::to_string(size) + " bytes", "shorter than the header");
    const HndHeader h = parse_hnd_header(head.data(), head.size(), path);
    // The same check the full reader makes, so sizes are refused before anything is allocated.
    const std::uint64_t n = static_cast<std::uint64_t>(h.size_x) * h.size_y;
    const std::uint64_t min = k == Kind::HND ? hs + static_cast<std::uint64_t>(h.size_y ? h.size_y - 1 : 0) * h.size_x / 4 + n + 3ull * (h.size_x + 1ull)
                                             : hs + 2 * n;
    if (h.size_x == 0 || h.size_y == 0 || h.size_x > 16384 || h.size_y > 16384 || min > size)
      throw InputError(path, "SizeX x SizeY", std::to_string(h.size_x) + " x " + std::to_string(h.size_y),
                       "does not fit the file's " + std::to_string(size) + " bytes");
    // Fill the common fields by parsing a header-only copy with a 1x1 image.
    std::vector<std::uint8_t> fake(head.begin(), head.begin() + static_cast<std::ptrdiff_t>(hs));
    const std::uint32_t one = 1;
    std::memcpy(fake.data() + 120, &one, 4);
    std::memcpy(fake.data() + 124, &one, 4);
    if (k == Kind::HND) {
      fake.resize(hs + 4 * 2, 0);
    } else {
      fake.resize(hs + 2, 0);
    }
    RawProjection r = k == Kind::HND ? parse_hnd(fake.data(), fake.size(), path) : parse_hnc(fake.data(), fake.size(), path);
    r.width = h.size_x;
    r.height = h.size_y;
    r.pixels.clear();
    return r;
  }
  RawProjection r = read_projection(path);
  r.pixels.clear();
  r.pixels.shrink_to_fit();
  return r;
}

/// An air (flood) scan: a path component named air*, *flood* or calibration*.
bool is_air_scan(const std::string& rel_lower) {
  for (const auto& c : detail::split(rel_lower, '/')) {
    if (c == "air" || c.rfind("air_", 0) == 0 || c.rfind("air-", 0) == 0 || c.rfind("air.", 0) == 0 ||
        c.rfind("airscan", 0) == 0 || c.find("flood") != std::string::npos || c.rfind("calibration", 0) == 0)
      return true;
  }
  return false;
}

double median_of(std::vector<double> v) {
  v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x) || x <= 0; }), v.end());
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

std::string percent(double f) {
  char b[32];
  std::snprintf(b, sizeof b, "%.3g%%", 100.0 * f);
  return b;
}

std::string setting(double v) {
  char b[32];
  std::snprintf(b, sizeof b, "%g", v);
  return b;
}

/// The acquisition XML's fan type against the projection headers' lateral detector
/// position: a detector shifted by more than a quarter of its width is a half-fan scan.
/// A disagreement would reconstruct with the wrong weights: an error naming both.
void check_fan_against_headers(const std::vector<RawProjection>& meta, const AcquisitionInfo& acq) {
  std::vector<double> lat;
  for (const auto& m : meta)
    if (std::isfinite(m.detector_lat_mm)) lat.push_back(m.detector_lat_mm);
  const RawProjection& m0 = meta.front();
  if (lat.size() != meta.size() || !std::isfinite(m0.pixel_u_mm) || acq.fan_type.empty()) return;
  std::nth_element(lat.begin(), lat.begin() + static_cast<std::ptrdiff_t>(lat.size() / 2), lat.end());
  const double median = lat[lat.size() / 2], width = static_cast<double>(m0.width) * m0.pixel_u_mm;
  const bool shifted = std::fabs(median) > 0.25 * width;
  if (shifted != acq.half_fan)
    throw InputError(acq.file, "FanType", acq.fan_type,
                     "the projection headers put the detector " + num(median) + " mm off centre (width " + num(width) +
                         " mm), which is " + (shifted ? "a half-fan" : "a full-fan") + " scan");
}

/// Settings or data that turn the scan into repaired pixels or air are errors, not a
/// quietly wrong reconstruction: a view whose every pixel was repaired, more than
/// kRepairedErrorFraction of the scan repaired, or (with a configured I0) more than that
/// fraction of negative line integrals. The error names the setting when one caused it,
/// else the file.
void check_corrections(const IngestResult& res, const IntensityOptions& o) {
  struct Tally {
    std::int64_t pixels = 0, repaired = 0, dead = 0, saturated = 0, non_finite = 0, below_dark = 0, negative = 0;
    void add(const ViewCorrection& c) {
      pixels += c.pixels;
      repaired += c.repaired;
      dead += c.dead;
      saturated += c.saturated;
      non_finite += c.non_finite;
      below_dark += c.below_dark;
      negative += c.negative;
    }
  };
  auto fail = [&](const Tally& t, const std::string& where, const std::string& what) {
    const double f = static_cast<double>(t.repaired) / static_cast<double>(std::max<std::int64_t>(1, t.pixels));
    const std::string n = std::to_string(t.repaired) + " of " + std::to_string(t.pixels) + " pixels (" + percent(f) + ")";
    if (t.below_dark >= t.dead && t.below_dark >= t.saturated && t.below_dark >= t.non_finite && o.dark > 0)
      throw ConfigError("ingest.dark", setting(o.dark),
                        n + " of " + what + " are at or below the dark level: it lies above the data");
    if (t.saturated >= t.dead && t.saturated >= t.non_finite && std::isfinite(o.saturation))
      throw ConfigError("ingest.saturation", setting(o.saturation),
                        n + " of " + what + " are at or above the saturation level: it lies below the data");
    throw InputError(where, "pixels", n + " unusable (" + std::to_string(t.dead) + " zero, " +
                                          std::to_string(t.non_finite) + " not finite, " + std::to_string(t.below_dark) +
                                          " at or below the dark level)",
                     what + " would be air after the repair");
  };
  Tally all;
  for (std::size_t v = 0; v < res.corrections.size(); ++v) {
    const ViewCorrection& c = res.corrections[v];
    all.add(c);
    if (c.pixels > 0 && c.repaired == c.pixels) {
      Tally one;
      one.add(c);
      fail(one, res.view_files[v], "the view");
    }
  }
  const double frac = static_cast<double>(all.repaired) / static_cast<double>(std::max<std::int64_t>(1, all.pixels));
  if (frac > kRepairedErrorFraction) fail(all, res.view_files.front(), "the scan");
  const double neg = static_cast<double>(all.negative) / static_cast<double>(std::max<std::int64_t>(1, all.pixels));
  if (std::isfinite(o.i0) && o.flood.empty() && neg > kRepairedErrorFraction)
    throw ConfigError("ingest.i0", setting(o.i0),
                      percent(neg) + " of the line integrals are negative (intensity more than 5% above I0): "
                      "I0 lies below the unattenuated intensity");
}

}  // namespace

IngestResult ingest_projections(const std::vector<std::string>& files_in, const IngestOptions& opt,
                                const AcquisitionInfo* acq) {
  if (files_in.empty()) throw InputError("(acquisition)", "projections", "0 files", "no projection files");
  const int b = opt.intensity.binning;
  if (b != 1 && b != 2) throw ConfigError("ingest.binning", std::to_string(b), "must be 1 or 2");
  IngestResult res;
  // Pass 1: headers only; every check happens before the stack is allocated.
  std::vector<RawProjection> meta;
  for (const auto& f : files_in) {
    RawProjection m = read_projection_meta(f);
    if (m.empty_frame) {
      ++res.skipped_empty_frames;
      continue;
    }
    meta.push_back(std::move(m));
  }
  if (meta.empty()) throw InputError(files_in.front(), "projections", "0 non-empty frames", "nothing to ingest");
  const RawProjection& m0 = meta.front();
  for (const auto& m : meta) {
    if (m.width != m0.width || m.height != m0.height)
      throw InputError(m.file, "image size", std::to_string(m.width) + " x " + std::to_string(m.height),
                       "differs from " + m0.file + " (" + std::to_string(m0.width) + " x " + std::to_string(m0.height) + ")");
    if (!std::isfinite(m.rtk_angle_deg))
      throw InputError(m.file, "projection angle", "not available", "every view needs its gantry angle");
    if (!acq && !(std::isfinite(m.sad_mm) && std::isfinite(m.sdd_mm)))
      throw InputError(m.file, "SAD/SID", num(m.sad_mm) + "/" + num(m.sdd_mm), "not available and no acquisition XML");
    if (!(std::isfinite(m.pixel_u_mm) && m.pixel_u_mm > 0 && std::isfinite(m.pixel_v_mm) && m.pixel_v_mm > 0))
      throw InputError(m.file, "pixel spacing", num(m.pixel_u_mm) + " x " + num(m.pixel_v_mm), "not available or not positive");
  }
  if (b == 2 && (m0.width < 2 || m0.height < 2))
    throw InputError(m0.file, "image size", std::to_string(m0.width) + " x " + std::to_string(m0.height), "too small for 2x2 binning");
  // Angles: no duplicates, one direction after unwrapping.
  std::vector<double> ang(meta.size());
  ang[0] = meta[0].rtk_angle_deg;
  int dir = 0;
  for (std::size_t i = 1; i < meta.size(); ++i) {
    double d = std::remainder(meta[i].rtk_angle_deg - meta[i - 1].rtk_angle_deg, 360.0);
    ang[i] = ang[i - 1] + d;
    if (std::abs(d) < 1e-6)
      throw InputError(meta[i].file, "projection angle", num(meta[i].rtk_angle_deg) + " degrees",
                       "duplicate of the previous view (" + meta[i - 1].file + ")");
    const int s = d > 0 ? 1 : -1;
    if (dir == 0) dir = s;
    if (s != dir)
      throw InputError(meta[i].file, "projection angle", num(meta[i].rtk_angle_deg) + " degrees",
                       "not monotonic: the scan turns the other way after " + meta[i - 1].file);
  }
  if (acq) check_fan_against_headers(meta, *acq);
  bool all_times = true;
  std::size_t timed = 0;
  for (const auto& m : meta) {
    all_times = all_times && std::isfinite(m.time_s);
    timed += std::isfinite(m.time_s) ? 1 : 0;
  }
  // Some views with a time and some without: the scan's clock (and so the trace sync)
  // would silently be off for every view.
  if (timed > 0 && !all_times)
    for (const auto& m : meta)
      if (!std::isfinite(m.time_s))
        throw InputError(m.file, "acquisition time", "not available",
                         std::to_string(timed) + " of " + std::to_string(meta.size()) +
                             " views carry a time and this one does not: the time sync would be off for the whole scan");
  if (all_times)
    for (std::size_t i = 1; i < meta.size(); ++i)
      if (!(meta[i].time_s > meta[i - 1].time_s))
        throw InputError(meta[i].file, "acquisition time", num(meta[i].time_s) + " s",
                         "not after the previous view's " + num(meta[i - 1].time_s) + " s");
  // Geometry.
  ProjectionStack& st = res.stack;
  const std::int64_t nu = m0.width / b, nv = m0.height / b;
  st.geometry.detector = DetectorGrid::centred(nu, nv, m0.pixel_u_mm * b, m0.pixel_v_mm * b);
  st.geometry.orientation = opt.orientation;
  for (const auto& m : meta) {
    ViewGeometry g;
    g.sid_mm = acq ? acq->sad_mm : m.sad_mm;
    g.sdd_mm = acq ? acq->sdd_mm : m.sdd_mm;
    if (!(g.sdd_mm > g.sid_mm && g.sid_mm > 0))
      throw InputError(m.file, "SAD/SID", num(g.sid_mm) + "/" + num(g.sdd_mm), "the detector must lie beyond the isocentre");
    g.gantry_angle_rad = (m.rtk_angle_deg + (m.format == "DICOM" ? opt.dicom_angle_offset_deg : 0.0)) * kPi / 180.0;
    if (m.format == "XIM") {
      // TrueBeam: the detector shifts come per view from KVDetectorLat/Lng.
      g.projection_offset_x_mm = std::isfinite(m.detector_lat_mm) ? m.detector_lat_mm : 0.0;
      g.projection_offset_y_mm = std::isfinite(m.detector_lng_mm) ? -m.detector_lng_mm : 0.0;
    } else if (acq) {
      g.projection_offset_x_mm = acq->offset_x_mm;
      // Rows are flipped at ingest, so a shift along the file's v is a shift along -v here.
      g.projection_offset_y_mm = -acq->offset_y_mm;
    } else if (m.format == "DICOM") {
      // RT Image Position / Receptor Translation: the receptor's centre in (X_r, Y_r);
      // after the row flip stack v runs along +Y_r.
      g.projection_offset_x_mm = std::isfinite(m.detector_lat_mm) ? m.detector_lat_mm : 0.0;
      g.projection_offset_y_mm = std::isfinite(m.detector_lng_mm) ? m.detector_lng_mm : 0.0;
    } else {
      g.projection_offset_x_mm = std::isfinite(m.detector_lat_mm) ? m.detector_lat_mm : 0.0;
    }
    st.geometry.views.push_back(g);
    res.view_files.push_back(m.file);
    res.gating_time_tag_s.push_back(m.time_s);
  }
  if (all_times)
    for (const auto& m : meta) st.time_s.push_back(m.time_s - m0.time_s);
  if (acq) res.acquisition = *acq;
  if (!opt.intensity.flood.empty() && opt.intensity.flood.size() != static_cast<std::size_t>(m0.width * m0.height))
    throw InputError(m0.file, "image size", std::to_string(m0.width) + " x " + std::to_string(m0.height),
                     "differs from the flood image (" + std::to_string(opt.intensity.flood.size()) + " pixels)");
  // Pass 2: pixels, in parallel, into the preallocated stack.
  std::vector<double> nc;
  for (const auto& m : meta) nc.push_back(m.norm_chamber);
  const double norm_ref = std::isfinite(opt.intensity.flood_norm_chamber) ? opt.intensity.flood_norm_chamber : median_of(nc);
  st.allocate(0.f);
  res.corrections.resize(meta.size());
  std::atomic<std::int64_t> done{0};
  std::mutex progress_mutex;
  const std::int64_t P = static_cast<std::int64_t>(meta.size());
  parallel_for(
      P,
      [&](std::int64_t lo, std::int64_t hi) {
        for (std::int64_t p = lo; p < hi; ++p) {
          RawProjection r = read_projection(meta[static_cast<std::size_t>(p)].file);
          if (r.width != m0.width || r.height != m0.height)
            throw InputError(r.file, "image size", std::to_string(r.width) + " x " + std::to_string(r.height), "changed between reads");
          res.corrections[static_cast<std::size_t>(p)] =
              detail::to_line_integrals_in_place(r.pixels.data(), r.width, r.height, opt.intensity, r.norm_chamber,
                                                 norm_ref, st.view(p));
          const std::int64_t d = ++done;
          if (opt.progress) {
            std::lock_guard<std::mutex> lock(progress_mutex);
            opt.progress(static_cast<double>(d) / static_cast<double>(P), "ingest: projections");
          }
        }
      },
      1);
  st.validate("ingest");
  check_corrections(res, opt.intensity);
  return res;
}

// ---------------------------------------------------------------------------------

namespace {

/// The folder of `file`, or one above it up to the acquisition root, holds the marker of
/// a `ct4d export`: its CT images are ct4d's own output, not a planning CT.
bool inside_ct4d_export(const fs::path& file, const fs::path& root, std::map<fs::path, bool>& cache) {
  std::error_code ec;
  const fs::path top = fs::weakly_canonical(root, ec);
  for (fs::path d = fs::weakly_canonical(file, ec).parent_path(); !d.empty(); d = d.parent_path()) {
    auto it = cache.find(d);
    if (it == cache.end()) {
      std::ifstream m(d / kOutputMarker);
      std::string text((std::istreambuf_iterator<char>(m)), std::istreambuf_iterator<char>());
      it = cache.emplace(d, text.find("\"ct4d export\"") != std::string::npos).first;
    }
    if (it->second) return true;
    if (d == top || d == d.parent_path()) break;
  }
  return false;
}

}  // namespace

Manifest discover_acquisition(const std::string& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw InputError(dir, "folder", dir, "is not a folder");
  Manifest man;
  man.root = dir;
  std::vector<fs::path> paths;
  for (auto it = fs::recursive_directory_iterator(dir, fs::directory_options::skip_permission_denied, ec);
       it != fs::recursive_directory_iterator(); it.increment(ec)) {
    if (ec) break;
    if (it->is_regular_file(ec)) paths.push_back(it->path());
  }
  if (ec) throw InputError(dir, "folder", dir, "cannot be listed: " + ec.message());
  std::sort(paths.begin(), paths.end());
  // Every file's SHA-256 (the manifest's provenance), the files on all CPU threads.
  std::vector<std::string> digests(paths.size());
  parallel_for(static_cast<std::int64_t>(paths.size()), [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t i = b; i < e; ++i) digests[static_cast<std::size_t>(i)] = sha256_file(paths[static_cast<std::size_t>(i)].string());
  }, 4);
  std::map<std::string, int> count;
  std::map<fs::path, bool> exports;
  for (std::size_t pi = 0; pi < paths.size(); ++pi) {
    const fs::path& p = paths[pi];
    ManifestEntry e;
    e.path = fs::relative(p, dir, ec).generic_string();
    std::uint64_t size = 0;
    const auto head = read_head(p.string(), 1024, size);
    e.size = size;
    e.sha256 = digests[pi];
    const Kind k = sniff(head.data(), head.size(), p.string());
    e.format = kind_name(k);
    const std::string name = detail::lower(p.filename().string());
    const std::string rel = detail::lower(e.path);
    switch (k) {
      case Kind::HND:
      case Kind::HNC:
      case Kind::XIM:
        e.role = is_air_scan(rel) ? "air-scan" : "projection";
        break;
      case Kind::VXP:
      case Kind::DAT: e.role = "trace"; break;
      case Kind::XML:
        e.role = (name == "projectioninfo.xml" || name == "acqui.xml" || name == "scan.xml") ? "acquisition-xml" : "other";
        break;
      case Kind::DICOM: {
        const std::string s(head.begin(), head.end());
        // A CT image carries its SOP Class UID in the file meta information.
        const bool ct = s.find("1.2.840.10008.5.1.4.1.1.2") != std::string::npos &&
                        s.find("1.2.840.10008.5.1.4.1.1.2.") == std::string::npos;
        const bool rt = s.find("1.2.840.10008.5.1.4.1.1.481.1") != std::string::npos;
        e.role = ct ? (rel.find("cine") != std::string::npos ? "cine-ct" : "planning-ct") : rt ? "projection" : "other";
        if (ct && inside_ct4d_export(p, dir, exports)) e.role = "ct4d-export";
        break;
      }
      default: e.role = "other";
    }
    ++count[e.role + "/" + e.format];
    man.files.push_back(std::move(e));
  }
  int proj = 0, xml = 0, trace = 0, ct = 0;
  for (const auto& [k, v] : count) {
    if (k.rfind("projection/", 0) == 0) proj += v;
    if (k.rfind("acquisition-xml/", 0) == 0) xml += v;
    if (k.rfind("trace/", 0) == 0) trace += v;
    if (k.rfind("planning-ct/", 0) == 0) ct += v;
    if (k.rfind("other/", 0) != 0) man.found.push_back(std::to_string(v) + " " + k);
  }
  std::set<std::string> formats;
  for (const auto& e : man.files)
    if (e.role == "projection") formats.insert(e.format);
  if (formats.size() > 1) man.warnings.push_back("projections of several formats; only the most frequent is ingested");
  if (proj == 0) man.missing.push_back("projections (HND, HNC, XIM or DICOM RT Image)");
  if (xml == 0) man.missing.push_back("acquisition XML (ProjectionInfo.xml, acqui.xml or Scan.xml): geometry from headers");
  if (xml > 1) man.warnings.push_back(std::to_string(xml) + " acquisition XML files: the first is used");
  if (trace == 0) man.missing.push_back("RPM trace (VXP or DAT)");
  if (trace > 1) man.warnings.push_back(std::to_string(trace) + " RPM traces: the first is used");
  if (ct == 0) man.missing.push_back("planning CT");
  int exported = 0;
  for (const auto& [k, v] : count)
    if (k.rfind("ct4d-export/", 0) == 0) exported += v;
  if (exported > 0)
    man.warnings.push_back(std::to_string(exported) +
                           " CT images of an earlier ct4d export: skipped, not taken for the planning CT");
  return man;
}

std::string Manifest::to_json() const {
  nlohmann::ordered_json j;
  j["root"] = utf8_from_bytes(root);
  j["found"] = found;
  j["missing"] = missing;
  j["warnings"] = warnings;
  auto& fl = j["files"] = nlohmann::ordered_json::array();
  for (const auto& e : files)
    fl.push_back({{"path", utf8_from_bytes(e.path)}, {"size", e.size}, {"sha256", e.sha256}, {"role", e.role}, {"format", e.format}});
  return j.dump(2, ' ', false, nlohmann::ordered_json::error_handler_t::replace);
}

IngestResult ingest_acquisition(const std::string& dir, const IngestOptions& opt) {
  Manifest man = discover_acquisition(dir);
  std::map<std::string, std::vector<std::string>> proj_by_format;
  std::vector<std::string> xmls, traces;
  for (const auto& e : man.files) {
    const std::string full = (fs::path(dir) / e.path).string();
    if (e.role == "projection") proj_by_format[e.format].push_back(full);
    if (e.role == "acquisition-xml") xmls.push_back(full);
    if (e.role == "trace") traces.push_back(full);
  }
  if (proj_by_format.empty()) throw InputError(dir, "projections", "0 files", "the folder holds no projection files");
  const std::vector<std::string>* files = nullptr;
  for (const auto& [f, v] : proj_by_format)
    if (!files || v.size() > files->size()) files = &v;
  std::optional<AcquisitionInfo> acq;
  if (!xmls.empty()) acq = read_acquisition_xml(xmls.front());
  IngestOptions o = opt;
  std::vector<std::string> air;
  for (const auto& e : man.files)
    if (e.role == "air-scan") air.push_back((fs::path(dir) / e.path).string());
  if (!air.empty() && o.intensity.flood.empty()) {
    // The flood image: the mean of the air scans, with their mean norm chamber reading.
    std::vector<double> sum;
    double nc = 0;
    int nnc = 0;
    std::int64_t w0 = 0, h0 = 0;
    for (const auto& f : air) {
      const RawProjection a = read_projection(f);
      if (sum.empty()) {
        sum.assign(a.pixels.size(), 0.0);
        w0 = a.width;
        h0 = a.height;
      }
      if (a.width != w0 || a.height != h0)
        throw InputError(f, "image size", std::to_string(a.width) + " x " + std::to_string(a.height),
                         "differs from the first air scan " + air.front());
      for (std::size_t i = 0; i < sum.size(); ++i) sum[i] += std::isfinite(a.pixels[i]) ? a.pixels[i] : 0.0;
      if (std::isfinite(a.norm_chamber) && a.norm_chamber > 0) {
        nc += a.norm_chamber;
        ++nnc;
      }
    }
    o.intensity.flood.resize(sum.size());
    for (std::size_t i = 0; i < sum.size(); ++i) o.intensity.flood[i] = static_cast<float>(sum[i] / air.size());
    o.intensity.flood_norm_chamber = nnc ? nc / nnc : NAN;
    man.found.push_back("flood image from " + std::to_string(air.size()) + " air scan(s)");
  }
  IngestResult res = ingest_projections(*files, o, acq ? &*acq : nullptr);
  if (!traces.empty()) {
    res.trace = read_rpm(traces.front());
    if (!res.stack.time_s.empty() || opt.trace_offset_s) {
      std::vector<double> t = res.stack.time_s;
      if (t.empty()) throw InputError(traces.front(), "coverage", "no view times", "the projections carry no times to sync");
      res.sync = sync_trace(*res.trace, t, opt.trace_offset_s);
    } else {
      man.warnings.push_back("the projections carry no times: the trace is not synced");
    }
  } else if (opt.require_trace) {
    throw InputError(dir, "trace", "(missing)", "an RPM trace is required");
  }
  if (acq && acq->number_of_projections > 0 &&
      res.stack.count() + res.skipped_empty_frames != acq->number_of_projections)
    man.warnings.push_back(std::to_string(res.stack.count() + res.skipped_empty_frames) + " views found but " +
                           acq->file + " says NumberOfProjections " + std::to_string(acq->number_of_projections) +
                           ": views are missing or extra");
  std::int64_t repaired = 0, pixels = 0;
  for (const auto& c : res.corrections) {
    repaired += c.repaired;
    pixels += c.pixels;
  }
  if (pixels > 0 && static_cast<double>(repaired) > kRepairedWarnFraction * static_cast<double>(pixels))
    man.warnings.push_back(std::to_string(repaired) + " of " + std::to_string(pixels) + " pixels repaired (" +
                           percent(static_cast<double>(repaired) / static_cast<double>(pixels)) + ", above " +
                           percent(kRepairedWarnFraction) + "): check ingest.dark, ingest.saturation and the detector");
  man.found.push_back(std::to_string(res.stack.count()) + " views ingested, " + std::to_string(repaired) +
                      " pixels repaired, " + std::to_string(res.skipped_empty_frames) + " empty frames skipped");
  res.manifest = std::move(man);
  return res;
}

// ---------------------------------------------------------------------------------

std::string describe_file_json(const std::string& path) {
  const auto b = detail::read_file_bytes(path);
  const Kind k = sniff(b.data(), b.size(), path);
  nlohmann::ordered_json j;
  j["file"] = path;
  j["format"] = kind_name(k);
  j["size"] = b.size();
  auto put_proj = [&](const RawProjection& r) {
    j["width"] = r.width;
    j["height"] = r.height;
    nlohmann::ordered_json g;
    auto f = [](double v) { return std::isfinite(v) ? nlohmann::ordered_json(v) : nlohmann::ordered_json(nullptr); };
    g["gantry_deg"] = f(r.gantry_deg);
    g["rtk_angle_deg"] = f(r.rtk_angle_deg);
    g["sad_mm"] = f(r.sad_mm);
    g["sdd_mm"] = f(r.sdd_mm);
    g["pixel_u_mm"] = f(r.pixel_u_mm);
    g["pixel_v_mm"] = f(r.pixel_v_mm);
    g["detector_lat_mm"] = f(r.detector_lat_mm);
    g["norm_chamber"] = f(r.norm_chamber);
    g["time_s"] = f(r.time_s);
    j["summary"] = g;
    if (!r.pixels.empty()) {
      double lo = r.pixels[0], hi = r.pixels[0];
      for (float v : r.pixels) {
        lo = std::min<double>(lo, v);
        hi = std::max<double>(hi, v);
      }
      j["pixel_min"] = lo;
      j["pixel_max"] = hi;
    }
    nlohmann::ordered_json h;
    for (const auto& [key, v] : r.header) h[utf8_from_bytes(key)] = utf8_from_bytes(v);
    j["header"] = h;
  };
  switch (k) {
    case Kind::HND: put_proj(parse_hnd(b.data(), b.size(), path)); break;
    case Kind::HNC: put_proj(parse_hnc(b.data(), b.size(), path)); break;
    case Kind::XIM: put_proj(parse_xim(b.data(), b.size(), path)); break;
    case Kind::DICOM: put_proj(parse_dicom_projection(b.data(), b.size(), path)); break;
    case Kind::VXP:
    case Kind::DAT: {
      const std::string text(b.begin(), b.end());
      const RpmTrace t = k == Kind::VXP ? parse_vxp(text, path) : parse_dat(text, path);
      j["version"] = t.version;
      j["patient_id"] = utf8_from_bytes(t.patient_id);
      j["date"] = t.date;
      j["samples"] = t.signal.size();
      j["samples_per_second"] = t.samples_per_second;
      j["scale_factor"] = t.scale_factor;
      j["columns"] = t.columns;
      j["time_first_s"] = t.signal.time_s.front();
      j["time_last_s"] = t.signal.time_s.back();
      j["invalid_samples"] = t.invalid_samples;
      j["marks"] = t.marks.size();
      auto& w = j["xray_windows"] = nlohmann::ordered_json::array();
      for (const auto& x : t.xray_windows) w.push_back({{"start_s", x.start_s}, {"end_s", x.end_s}});
      break;
    }
    case Kind::XML: {
      const AcquisitionInfo a = parse_acquisition_xml(std::string(b.begin(), b.end()), path);
      j["kind"] = a.kind;
      j["sad_mm"] = a.sad_mm;
      j["sdd_mm"] = a.sdd_mm;
      j["fan_type"] = a.fan_type;
      j["half_fan"] = a.half_fan;
      j["offset_x_mm"] = a.offset_x_mm;
      j["offset_y_mm"] = a.offset_y_mm;
      break;
    }
    default: throw InputError(path, "format", std::to_string(b.size()) + " bytes", "not a supported file");
  }
  return j.dump(2, ' ', false, nlohmann::ordered_json::error_handler_t::replace);
}

}  // namespace ct4d::ingest
