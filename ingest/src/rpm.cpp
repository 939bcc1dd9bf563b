// Varian RPM breathing traces: VXP 1.5/1.6 and DAT 1.4.

#include <algorithm>
#include <cmath>
#include <sstream>

#include "ct4d/ingest.hpp"
#include "util.hpp"

namespace ct4d::ingest {

using detail::lines_of;
using detail::split;
using detail::trim;

namespace {

constexpr std::size_t kMaxSamples = 50'000'000;

std::uint32_t flags_of(int validflag) {
  if (validflag >= 0) return kSignalValid;
  if (validflag == -1) return kSignalTrackingLost;
  return kSignalIrregular;
}

void finish(RpmTrace& t) {
  const std::size_t n = t.signal.time_s.size();
  for (std::size_t i = 1; i < n; ++i) {
    if (!(t.signal.time_s[i] > t.signal.time_s[i - 1]))
      throw InputError(t.file, "timestamp (sample " + std::to_string(i) + ")",
                       detail::num(t.signal.time_s[i] * 1000.0),
                       "not after the previous sample's " + detail::num(t.signal.time_s[i - 1] * 1000.0) + " ms");
  }
  t.invalid_samples = 0;
  for (int v : t.validflag)
    if (v < 0) ++t.invalid_samples;
  t.xray_windows.clear();
  if (!t.ttlin.empty()) {
    std::size_t i = 0;
    while (i < n) {
      if (t.ttlin[i] == 0) {
        std::size_t j = i;
        while (j + 1 < n && t.ttlin[j + 1] == 0) ++j;
        XrayWindow w;
        w.first_sample = i;
        w.last_sample = j;
        w.start_s = t.signal.time_s[i];
        w.end_s = t.signal.time_s[j];
        t.xray_windows.push_back(w);
        i = j + 1;
      } else {
        ++i;
      }
    }
  }
  t.signal.source = "rpm";
  t.signal.unit = "mm";
  t.signal.clock = "RPM program clock (s since the RPM program started)";
  t.signal.validate(t.file.c_str());
}

}  // namespace

std::optional<XrayWindow> RpmTrace::main_xray_window() const {
  if (xray_windows.empty()) return std::nullopt;
  const XrayWindow* best = &xray_windows.front();
  for (const auto& w : xray_windows)
    if (w.end_s - w.start_s > best->end_s - best->start_s) best = &w;
  return *best;
}

RpmTrace parse_vxp(const std::string& text, const std::string& source) {
  RpmTrace t;
  t.file = source;
  t.format = "VXP";
  t.scale_factor = 10.0;
  const auto lines = lines_of(text);
  std::size_t i = 0;
  while (i < lines.size() && trim(lines[i]).empty()) ++i;
  if (i >= lines.size() || trim(lines[i]) != "[Header]")
    throw InputError(source, "line 1", i < lines.size() ? "'" + trim(lines[i]).substr(0, 40) + "'" : "(empty)",
                     "a VXP file starts with [Header]");
  ++i;
  bool have_data = false;
  std::string layout;
  for (; i < lines.size(); ++i) {
    const std::string l = trim(lines[i]);
    if (l.empty()) continue;
    if (l == "[Data]") {
      have_data = true;
      ++i;
      break;
    }
    const auto eq = l.find('=');
    if (eq == std::string::npos)
      throw InputError(source, "header line " + std::to_string(i + 1), "'" + l.substr(0, 40) + "'", "not KEY=VALUE");
    const std::string key = trim(l.substr(0, eq)), val = trim(l.substr(eq + 1));
    if (key == "Version") {
      t.version = val;
      if (val != "1.5" && val != "1.6") throw InputError(source, "Version", val, "only VXP 1.5 and 1.6 are supported");
    } else if (key == "Data_layout") {
      layout = val;
    } else if (key == "Patient_ID") {
      t.patient_id = val;
    } else if (key == "Date") {
      t.date = val;
    } else if (key == "Total_study_time") {
      t.total_study_time_s = detail::to_double(val, source, key);
    } else if (key == "Samples_per_second") {
      t.samples_per_second = detail::to_double(val, source, key);
      if (!(t.samples_per_second > 0)) throw InputError(source, key, val, "must be positive");
    } else if (key == "Scale_factor") {
      t.scale_factor = detail::to_double(val, source, key);
      if (!(t.scale_factor > 0)) throw InputError(source, key, val, "must be positive");
    }
  }
  if (t.version.empty()) throw InputError(source, "Version", "(missing)", "the header has no Version");
  if (!have_data) throw InputError(source, "[Data]", "(missing)", "no [Data] section");
  if (layout.empty())
    layout = t.version == "1.5" ? "amplitude,phase,timestamp,validflag,ttlin,mark"
                                : "amplitude,phase,timestamp,validflag,ttlin,mark,ttlout";
  for (auto& c : split(layout, ',')) t.columns.push_back(trim(c));
  auto col = [&](const char* name) -> int {
    for (std::size_t k = 0; k < t.columns.size(); ++k)
      if (t.columns[k] == name) return static_cast<int>(k);
    return -1;
  };
  const int ca = col("amplitude"), cp = col("phase"), ct = col("timestamp"), cv = col("validflag"),
            ci = col("ttlin"), cm = col("mark"), co = col("ttlout");
  if (ca < 0 || ct < 0) throw InputError(source, "Data_layout", layout, "needs amplitude and timestamp columns");
  const std::size_t ncol = t.columns.size();
  for (; i < lines.size(); ++i) {
    const std::string l = trim(lines[i]);
    if (l.empty()) continue;
    if (t.signal.time_s.size() >= kMaxSamples) throw InputError(source, "samples", ">50M", "too many samples");
    const auto f = split(l, ',');
    const std::string where = "line " + std::to_string(i + 1);
    if (f.size() != ncol)
      throw InputError(source, where, "'" + l.substr(0, 60) + "'",
                       "has " + std::to_string(f.size()) + " fields, the layout " + std::to_string(ncol));
    const double amp = detail::to_double(f[ca], source, where + " amplitude");
    const double ph = cp >= 0 ? detail::to_double(f[cp], source, where + " phase") : NAN;
    const double ts = detail::to_double(f[ct], source, where + " timestamp");
    const int vf = cv >= 0 ? static_cast<int>(detail::to_int(f[cv], source, where + " validflag")) : 0;
    t.amplitude_cm.push_back(amp);
    t.signal.value.push_back(amp * t.scale_factor);
    if (cp >= 0) t.signal.device_phase.push_back(ph);
    t.signal.time_s.push_back(ts / 1000.0);
    t.validflag.push_back(vf);
    t.signal.flags.push_back(flags_of(vf));
    if (ci >= 0) t.ttlin.push_back(static_cast<int>(detail::to_int(f[ci], source, where + " ttlin")));
    if (co >= 0) t.ttlout.push_back(static_cast<int>(detail::to_int(f[co], source, where + " ttlout")));
    if (cm >= 0) {
      const std::string m = trim(f[cm]);
      if (m == "Z" || m == "P") {
        t.marks.push_back({t.signal.time_s.size() - 1, ts / 1000.0, m[0]});
      } else if (!m.empty()) {
        throw InputError(source, where + " mark", "'" + m.substr(0, 20) + "'", "a mark is Z, P or empty");
      }
    }
  }
  if (t.signal.time_s.empty()) throw InputError(source, "[Data]", "0 samples", "the trace is empty");
  finish(t);
  return t;
}

RpmTrace parse_dat(const std::string& text, const std::string& source) {
  RpmTrace t;
  t.file = source;
  t.format = "DAT";
  t.scale_factor = 10.0;
  const auto lines = lines_of(text);
  if (lines.size() < 10) throw InputError(source, "header", std::to_string(lines.size()) + " lines", "DAT has 10 header lines");
  if (trim(lines[0]).rfind("CRC", 0) != 0)
    throw InputError(source, "line 1", "'" + trim(lines[0]).substr(0, 40) + "'", "a DAT file starts with CRC");
  const std::string vline = trim(lines[1]);
  const auto eq = vline.find('=');
  if (eq == std::string::npos || detail::lower(trim(vline.substr(0, eq))) != "version")
    throw InputError(source, "line 2", "'" + vline.substr(0, 40) + "'", "expected VERSION = 1.4");
  t.version = trim(vline.substr(eq + 1));
  if (t.version != "1.4") throw InputError(source, "VERSION", t.version, "only DAT 1.4 is supported");
  t.reference_position = trim(lines[2]);
  for (std::size_t k = 2; k < 10; ++k) {
    const std::string l = trim(lines[k]);
    if (l.find("#TRUE#") != std::string::npos) {
      t.phase_gating = true;
      if (k + 1 < 10) t.gate_window = trim(lines[k + 1]);
    } else if (l.find("#FALSE#") != std::string::npos) {
      t.phase_gating = false;
      if (k + 1 < 10) t.gate_window = trim(lines[k + 1]);
    }
  }
  t.columns = {"signal", "phase", "timestamp", "valid", "video_idx", "ttl_in", "beam_on"};
  for (std::size_t i = 10; i < lines.size(); ++i) {
    std::string l = trim(lines[i]);
    if (l.empty()) continue;
    if (t.signal.time_s.size() >= kMaxSamples) throw InputError(source, "samples", ">50M", "too many samples");
    for (auto& c : l)
      if (c == ',' || c == '\t') c = ' ';
    std::vector<std::string> f;
    std::istringstream ss(l);
    std::string w;
    while (ss >> w) f.push_back(w);
    const std::string where = "line " + std::to_string(i + 1);
    if (f.size() != 7)
      throw InputError(source, where, "'" + l.substr(0, 60) + "'", "has " + std::to_string(f.size()) + " fields, DAT 1.4 has 7");
    const double amp = detail::to_double(f[0], source, where + " signal");
    const double ph = detail::to_double(f[1], source, where + " phase");
    const double ts = detail::to_double(f[2], source, where + " timestamp");
    const int vf = static_cast<int>(detail::to_int(f[3], source, where + " valid"));
    detail::to_int(f[4], source, where + " video_idx");
    const int ttl = static_cast<int>(detail::to_int(f[5], source, where + " ttl_in"));
    const int beam = static_cast<int>(detail::to_int(f[6], source, where + " beam_on"));
    t.amplitude_cm.push_back(amp);
    t.signal.value.push_back(amp * t.scale_factor);
    t.signal.device_phase.push_back(ph);
    t.signal.time_s.push_back(ts / 1000.0);
    t.validflag.push_back(vf);
    t.signal.flags.push_back(flags_of(vf));
    t.ttlin.push_back(ttl);
    t.ttlout.push_back(beam);
  }
  if (t.signal.time_s.empty()) throw InputError(source, "data", "0 samples", "the trace is empty");
  finish(t);
  return t;
}

RpmTrace read_rpm(const std::string& path) {
  const std::string text = detail::read_file_text(path);
  std::size_t a = 0;
  while (a < text.size() && (text[a] == ' ' || text[a] == '\r' || text[a] == '\n' || text[a] == '\t')) ++a;
  if (text.compare(a, 8, "[Header]") == 0) return parse_vxp(text, path);
  if (text.compare(a, 3, "CRC") == 0) return parse_dat(text, path);
  throw InputError(path, "format", "'" + trim(text.substr(a, 16)) + "'", "neither VXP ([Header]) nor DAT (CRC)");
}

TraceSync sync_trace(const RpmTrace& trace, const std::vector<double>& view_time_s, std::optional<double> offset_s) {
  TraceSync s;
  if (offset_s) {
    s.method = "offset";
    s.offset_s = *offset_s;
  } else {
    const auto w = trace.main_xray_window();
    if (!w)
      throw InputError(trace.file, "ttlin", "no x-ray window",
                       "cannot align the trace with the projections: give a trace offset");
    s.method = "xray-window";
    double t0 = 0;
    for (double v : view_time_s)
      if (std::isfinite(v)) {
        t0 = v;
        break;
      }
    for (double v : view_time_s)
      if (std::isfinite(v)) t0 = std::min(t0, v);
    s.offset_s = w->start_s - t0;
  }
  if (trace.signal.time_s.empty()) throw InputError(trace.file, "samples", "0", "the trace is empty");
  const double lo = trace.signal.time_s.front(), hi = trace.signal.time_s.back();
  s.view_trace_time_s.reserve(view_time_s.size());
  for (std::size_t k = 0; k < view_time_s.size(); ++k) {
    const double tt = view_time_s[k] + s.offset_s;
    if (!std::isfinite(tt) || tt < lo || tt > hi)
      throw InputError(trace.file, "coverage (view " + std::to_string(k) + ")", detail::num(tt) + " s",
                       "outside the trace [" + detail::num(lo) + ", " + detail::num(hi) + "] s");
    s.view_trace_time_s.push_back(tt);
  }
  return s;
}

void write_trace_csv(const std::string& path, const RpmTrace& t) {
  std::ostringstream o;
  o.precision(10);
  o << "time_s,amplitude_mm,phase_rad,validflag,ttlin,mark\n";
  std::size_t m = 0;
  for (std::size_t i = 0; i < t.signal.size(); ++i) {
    char mark = 0;
    while (m < t.marks.size() && t.marks[m].sample < i) ++m;
    if (m < t.marks.size() && t.marks[m].sample == i) mark = t.marks[m].kind;
    o << t.signal.time_s[i] << ',' << t.signal.value[i] << ','
      << (t.signal.device_phase.empty() ? NAN : t.signal.device_phase[i]) << ',' << t.validflag[i] << ','
      << (t.ttlin.empty() ? -1 : t.ttlin[i]) << ',';
    if (mark) o << mark;
    o << '\n';
  }
  detail::write_file_atomic(path, o.str());
}

}  // namespace ct4d::ingest
