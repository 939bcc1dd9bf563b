// Outputs of the sorting stage: the per-projection CSV, the PNG plot, the JSON summary.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/sorting.hpp"
#include "util.hpp"

namespace ct4d::sorting {

using detail::kTwoPi;

namespace {

std::string num(double v, const char* fmt = "%.6g") {
  if (!std::isfinite(v)) return "null";
  char b[64];
  std::snprintf(b, sizeof b, fmt, v);
  return b;
}

std::string jstr(const std::string& s) {
  std::string o = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') {
      o += '\\';
      o += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      o += ' ';
    } else {
      o += c;
    }
  }
  return o + "\"";
}

cv::Scalar bin_colour(int b, int n) {
  if (b < 0) return cv::Scalar(170, 170, 170);
  cv::Mat hsv(1, 1, CV_8UC3, cv::Scalar(static_cast<int>(170.0 * b / std::max(1, n)), 230, 210)), bgr;
  cv::cvtColor(hsv, bgr, cv::COLOR_HSV2BGR);
  const auto c = bgr.at<cv::Vec3b>(0, 0);
  return cv::Scalar(c[0], c[1], c[2]);
}

double nice_step(double range, int ticks) {
  const double raw = range / std::max(1, ticks);
  const double p = std::pow(10.0, std::floor(std::log10(raw)));
  for (double m : {1.0, 2.0, 5.0, 10.0})
    if (m * p >= raw) return m * p;
  return 10 * p;
}

void text(cv::Mat& img, const std::string& s, cv::Point at, double scale = 0.5, cv::Scalar c = {0, 0, 0},
          int thick = 1) {
  cv::putText(img, s, at, cv::FONT_HERSHEY_SIMPLEX, scale, c, thick, cv::LINE_AA);
}

}  // namespace

void write_phase_csv(const std::string& path, const PhaseTable& t) {
  std::string out = "index,time_s,angle_deg,signal,phase,amplitude,bin,flags\n";
  char b[256];
  for (const auto& r : t.rows) {
    std::snprintf(b, sizeof b, "%lld,%.4f,%.4f,%.6g,%.5f,%.5f,%d,%u\n", static_cast<long long>(r.index), r.time_s,
                  r.angle_rad * 360.0 / kTwoPi, r.signal, r.phase, r.amplitude, r.bin, r.flags);
    out += b;
  }
  write_file_atomic(path, out);
}

PhaseTable read_phase_csv(const std::string& path) {
  std::ifstream f(path);
  if (!f) throw InputError(path, "file", "", "cannot open");
  PhaseTable t;
  std::string line;
  std::getline(f, line);
  if (line.rfind("index,time_s,angle_deg", 0) != 0) throw InputError(path, "header", line, "not a ct4d phase table");
  int maxbin = -1;
  std::size_t ln = 1;
  while (std::getline(f, line)) {
    ++ln;
    if (line.empty() || line == "\r") continue;
    PhaseRow r;
    long long idx;
    double ang;
    unsigned flags;
    if (std::sscanf(line.c_str(), "%lld,%lf,%lf,%lf,%lf,%lf,%d,%u", &idx, &r.time_s, &ang, &r.signal, &r.phase,
                    &r.amplitude, &r.bin, &flags) != 8)
      throw InputError(path, "line " + std::to_string(ln), line, "expected 8 comma-separated numbers");
    r.index = idx;
    r.angle_rad = ang * kTwoPi / 360.0;
    r.flags = flags;
    maxbin = std::max(maxbin, r.bin);
    t.rows.push_back(r);
  }
  t.bins = std::max(1, maxbin + 1);
  return t;
}

void write_sort_png(const std::string& path, const BreathingSignal& signal, const BreathingModel& m,
                    const SortResult& r) {
  const int N = r.table.bins;
  const int W = 1600, L = 90, R = 30;
  const int trace_top = 50, trace_h = 380, strip_h = 40;
  const int cov_top = trace_top + trace_h + strip_h + 100, row_h = 26;
  // No angular panel when the views carry no angles (a cine curve, a bare trace).
  double a_lo = 1e300, a_hi = -1e300;
  for (const auto& row : r.table.rows) {
    a_lo = std::min(a_lo, row.angle_rad);
    a_hi = std::max(a_hi, row.angle_rad);
  }
  const bool angles = a_hi > a_lo;
  const int H = angles ? cov_top + N * row_h + 40 : cov_top - 40;
  cv::Mat img(H, W, CV_8UC3, cv::Scalar(255, 255, 255));
  // Time range: the views' times, widened to the signal's when it is shorter.
  double t0 = 1e300, t1 = -1e300;
  for (const auto& row : r.table.rows) {
    t0 = std::min(t0, row.time_s);
    t1 = std::max(t1, row.time_s);
  }
  if (!(t1 > t0)) {
    t0 = signal.time_s.empty() ? 0 : signal.time_s.front();
    t1 = signal.time_s.empty() ? 1 : signal.time_s.back();
  }
  const double pad = 0.02 * (t1 - t0 + 1e-9);
  t0 -= pad;
  t1 += pad;
  std::vector<double> vals;
  for (std::size_t i = 0; i < signal.size(); ++i)
    if (signal.time_s[i] >= t0 && signal.time_s[i] <= t1 && std::isfinite(signal.value[i]))
      vals.push_back(signal.value[i]);
  double y0 = vals.empty() ? 0 : *std::min_element(vals.begin(), vals.end());
  double y1 = vals.empty() ? 1 : *std::max_element(vals.begin(), vals.end());
  if (!(y1 > y0)) y1 = y0 + 1;
  const double yp = 0.08 * (y1 - y0);
  y0 -= yp;
  y1 += yp;
  auto X = [&](double t) { return L + static_cast<int>((t - t0) / (t1 - t0) * (W - L - R)); };
  auto Y = [&](double v) { return trace_top + trace_h - static_cast<int>((v - y0) / (y1 - y0) * trace_h); };
  // Excluded (irregular) cycles shaded.
  for (const auto& c : m.cycles)
    if (c.flags && c.end_s > t0 && c.start_s < t1)
      cv::rectangle(img, cv::Point(X(std::max(c.start_s, t0)), trace_top),
                    cv::Point(X(std::min(c.end_s, t1)), trace_top + trace_h), cv::Scalar(205, 205, 255), cv::FILLED);
  // Axes and grid.
  cv::rectangle(img, cv::Point(L, trace_top), cv::Point(W - R, trace_top + trace_h), cv::Scalar(0, 0, 0), 1);
  const double ts = nice_step(t1 - t0, 12);
  for (double t = std::ceil(t0 / ts) * ts; t <= t1; t += ts) {
    cv::line(img, cv::Point(X(t), trace_top), cv::Point(X(t), trace_top + trace_h), cv::Scalar(230, 230, 230), 1);
    text(img, num(t, "%g"), cv::Point(X(t) - 12, trace_top + trace_h + strip_h + 22), 0.45);
  }
  const double vs = nice_step(y1 - y0, 6);
  for (double v = std::ceil(y0 / vs) * vs; v <= y1; v += vs) {
    cv::line(img, cv::Point(L, Y(v)), cv::Point(W - R, Y(v)), cv::Scalar(230, 230, 230), 1);
    text(img, num(v, "%g"), cv::Point(5, Y(v) + 5), 0.45);
  }
  text(img, "time (s)", cv::Point(W / 2 - 30, trace_top + trace_h + strip_h + 45), 0.55);
  text(img, signal.unit.empty() ? "signal" : signal.unit, cv::Point(5, trace_top - 8), 0.5);
  // The trace.
  std::vector<cv::Point> pts;
  auto flush = [&]() {
    if (pts.size() > 1) cv::polylines(img, pts, false, cv::Scalar(60, 60, 60), 1, cv::LINE_AA);
    pts.clear();
  };
  double prev_t = -1e300;
  for (std::size_t i = 0; i < signal.size(); ++i) {
    const double t = signal.time_s[i], v = signal.value[i];
    if (t < t0 || t > t1 || !std::isfinite(v)) continue;
    if (t - prev_t > 0.75 * std::max(m.median_period_s, 1e-3) ||
        (!signal.flags.empty() && (signal.flags[i] & kSignalGap)))
      flush();
    pts.emplace_back(X(t), Y(v));
    prev_t = t;
  }
  flush();
  // End inhale (red, up triangle) and end exhale (blue, down triangle) at the signal value.
  const auto sig_at = [&](double t) {
    const auto v = interpolate(signal, std::vector<double>{t});
    return v[0];
  };
  for (const auto& e : m.extrema) {
    if (e.time_s < t0 || e.time_s > t1) continue;
    const double v = sig_at(e.time_s);
    if (!std::isfinite(v)) continue;
    const cv::Point c(X(e.time_s), Y(v));
    std::vector<cv::Point> tri =
        e.peak ? std::vector<cv::Point>{c + cv::Point(0, -9), c + cv::Point(-6, 1), c + cv::Point(6, 1)}
               : std::vector<cv::Point>{c + cv::Point(0, 9), c + cv::Point(-6, -1), c + cv::Point(6, -1)};
    cv::fillConvexPoly(img, tri, e.peak ? cv::Scalar(0, 0, 220) : cv::Scalar(220, 80, 0), cv::LINE_AA);
  }
  // Views: one tick per projection in its bin's colour in the strip under the trace.
  for (const auto& row : r.table.rows) {
    const int x = X(row.time_s);
    cv::line(img, cv::Point(x, trace_top + trace_h + 6), cv::Point(x, trace_top + trace_h + strip_h - 6),
             bin_colour(row.bin, N), 1);
  }
  text(img, "view ticks: colour = bin, grey = excluded", cv::Point(W - 420, trace_top + trace_h + strip_h + 45), 0.45);
  text(img, "views", cv::Point(20, trace_top + trace_h + strip_h / 2 + 5), 0.45);
  char title[400];
  std::snprintf(title, sizeof title,
                "signal %s (quality %.2f, median period %.2f s, %zu cycles, %zu irregular shaded) | %d bins, %lld of "
                "%zu views excluded (grey)",
                m.source.c_str(), m.quality, m.median_period_s, m.cycles.size(),
                static_cast<std::size_t>(
                    std::count_if(m.cycles.begin(), m.cycles.end(), [](const Cycle& c) { return c.flags != 0; })),
                N, static_cast<long long>(r.excluded_views), r.table.rows.size());
  text(img, title, cv::Point(L, 25), 0.55, cv::Scalar(0, 0, 0), 1);
  text(img, "red: end inhale (phase 0)   blue: end exhale", cv::Point(W - 470, trace_top + 20), 0.5,
       cv::Scalar(0, 0, 160));
  // Angular coverage per bin.
  if (angles) {
    text(img, "angular coverage per bin (gantry angle, deg)", cv::Point(L, cov_top - 30), 0.55);
    const int cx0 = L + 60, cx1 = W - 420;
    auto A = [&](double deg) { return cx0 + static_cast<int>(deg / 360.0 * (cx1 - cx0)); };
    for (int d = 0; d <= 360; d += 45) {
      cv::line(img, cv::Point(A(d), cov_top - 12), cv::Point(A(d), cov_top + N * row_h), cv::Scalar(225, 225, 225), 1);
      text(img, std::to_string(d), cv::Point(A(d) - 10, cov_top - 14), 0.4);
    }
    for (int b = 0; b < N; ++b) {
      const int y = cov_top + b * row_h + row_h / 2;
      text(img, "bin " + std::to_string(b), cv::Point(L - 20, y + 5), 0.45);
      cv::line(img, cv::Point(cx0, y), cv::Point(cx1, y), cv::Scalar(200, 200, 200), 1);
      for (const auto& row : r.table.rows)
        if (row.bin == b) {
          double deg = std::fmod(row.angle_rad * 360.0 / kTwoPi, 360.0);
          if (deg < 0) deg += 360;
          cv::line(img, cv::Point(A(deg), y - 9), cv::Point(A(deg), y + 9), bin_colour(b, N), 2);
        }
      if (b < static_cast<int>(r.bin_reports.size())) {
        const auto& br = r.bin_reports[b];
        char s[200];
        std::snprintf(s, sizeof s, "%4lld views, cover %5.1f, gap %5.1f deg%s", static_cast<long long>(br.views),
                      br.coverage_rad * 360 / kTwoPi, br.largest_gap_rad * 360 / kTwoPi,
                      br.usable ? "" : "  NOT USABLE");
        text(img, s, cv::Point(cx1 + 15, y + 5), 0.45, br.usable ? cv::Scalar(0, 0, 0) : cv::Scalar(0, 0, 220),
             br.usable ? 1 : 2);
      }
    }
  }
  // Encoded in memory, then written by the checked writer (imwrite reports no full disk).
  std::vector<unsigned char> png;
  bool ok = false;
  try {
    ok = cv::imencode(".png", img, png);
  } catch (const cv::Exception& e) {
    ok = false;
  }
  if (!ok) throw InputError(path, "file", "", "cannot encode the PNG");
  write_file_atomic(path, std::string_view(reinterpret_cast<const char*>(png.data()), png.size()));
}

namespace {
std::string summary(const BreathingModel& m, const SortResult& r, const SyncReport* sync,
                    const std::vector<std::pair<std::string, double>>& correlations, const SortRun* run) {
  std::ostringstream o;
  std::size_t irregular = 0;
  for (const auto& c : m.cycles) irregular += c.flags ? 1 : 0;
  o << "{\n  \"signal\": " << jstr(m.source);
  if (run) {
    o << ",\n  \"signal_unit\": " << jstr(run->signal.unit) << ",\n  \"phase_method\": " << jstr(run->phase_method)
      << ",\n  \"signal_quality\": {";
    for (std::size_t i = 0; i < run->signal_quality.size(); ++i)
      o << (i ? ", " : "") << jstr(run->signal_quality[i].first) << ": " << num(run->signal_quality[i].second);
    o << "}";
  }
  o << ",\n  \"quality\": " << num(m.quality)
    << ",\n  \"median_period_s\": " << num(m.median_period_s) << ",\n  \"cycles\": " << m.cycles.size()
    << ",\n  \"irregular_cycles\": " << irregular << ",\n  \"views\": " << r.table.rows.size()
    << ",\n  \"excluded_views\": " << r.excluded_views << ",\n  \"unphased_views\": " << r.unphased_views << ",\n  \"bins\": " << r.table.bins << ",\n  \"mode\": " << (r.mode == BinMode::kAmplitude ? "\"amplitude\"" : "\"phase\"")
    << ",\n  \"scan_arc_deg\": " << num(r.scan_arc_rad * 360 / kTwoPi);
  if (sync) {
    o << ",\n  \"sync\": {\"method\": " << jstr(sync->method) << ", \"offset_s\": " << num(sync->offset_s, "%.4f")
      << ", \"window_start_s\": " << num(sync->window_start_s, "%.4f")
      << ", \"window_end_s\": " << num(sync->window_end_s, "%.4f")
      << ", \"projection_span_s\": " << num(sync->projection_span_s, "%.4f")
      << ", \"disagreement_s\": " << num(sync->disagreement_s, "%.4f") << ", \"ok\": " << (sync->ok ? "true" : "false")
      << ", \"note\": " << jstr(sync->note) << "}";
  }
  o << ",\n  \"irregular\": [";
  bool first_irregular = true;
  for (const auto& c : m.cycles) {
    if (!c.flags && c.reason.empty()) continue;
    o << (first_irregular ? "" : ", ") << "{\"start_s\": " << num(c.start_s, "%.3f") << ", \"end_s\": " << num(c.end_s, "%.3f")
      << ", \"excluded\": " << (c.flags ? "true" : "false") << ", \"reason\": " << jstr(c.reason) << "}";
    first_irregular = false;
  }
  o << "]";
  o << ",\n  \"correlations\": {";
  for (std::size_t i = 0; i < correlations.size(); ++i)
    o << (i ? ", " : "") << jstr(correlations[i].first) << ": " << num(correlations[i].second, "%.4f");
  o << "},\n  \"bin_reports\": [";
  for (std::size_t i = 0; i < r.bin_reports.size(); ++i) {
    const auto& b = r.bin_reports[i];
    o << (i ? "," : "") << "\n    {\"bin\": " << b.bin << ", \"views\": " << b.views
      << ", \"coverage_deg\": " << num(b.coverage_rad * 360 / kTwoPi, "%.2f")
      << ", \"largest_gap_deg\": " << num(b.largest_gap_rad * 360 / kTwoPi, "%.2f")
      << ", \"mean_phase\": " << num(b.mean_phase, "%.4f") << ", \"mean_amplitude\": " << num(b.mean_amplitude, "%.4f")
      << ", \"usable\": " << (b.usable ? "true" : "false") << ", \"problem\": " << jstr(b.problem)
      << ", \"kept\": " << b.views << ", \"dropped\": " << b.dropped_views() << ", \"dropped_by_reason\": {";
    for (std::size_t k = 0; k < b.dropped.size(); ++k)
      o << (k ? ", " : "") << jstr(b.dropped[k].first) << ": " << b.dropped[k].second;
    o << "}}";
  }
  o << "\n  ],\n  \"warnings\": [";
  for (std::size_t i = 0; i < r.warnings.size(); ++i) o << (i ? ", " : "") << jstr(r.warnings[i]);
  o << "]\n}\n";
  return o.str();
}
}  // namespace

std::string summary_json(const BreathingModel& m, const SortResult& r, const SyncReport* sync,
                         const std::vector<std::pair<std::string, double>>& correlations) {
  return summary(m, r, sync, correlations, nullptr);
}

std::string summary_json(const SortRun& run) {
  return summary(run.model, run.result, run.sync ? &*run.sync : nullptr, run.correlations, &run);
}

}  // namespace ct4d::sorting
