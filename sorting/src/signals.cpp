// Breathing signals: the RPM trace and its sync, the body-area surrogate from the
// projections, the Amsterdam shroud.

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/sorting.hpp"
#include "util.hpp"

namespace ct4d::sorting {

using detail::kNaN;

bool ttlin_window(const std::vector<double>& time_s, const std::vector<int>& ttlin, int active_level, double* start_s,
                  double* end_s) {
  std::size_t best_a = 0, best_n = 0;
  for (std::size_t i = 0; i < ttlin.size() && i < time_s.size();) {
    if (ttlin[i] != active_level) {
      ++i;
      continue;
    }
    std::size_t j = i;
    while (j < ttlin.size() && j < time_s.size() && ttlin[j] == active_level) ++j;
    if (j - i > best_n) {
      best_n = j - i;
      best_a = i;
    }
    i = j;
  }
  if (best_n < 2) return false;
  *start_s = time_s[best_a];
  *end_s = time_s[best_a + best_n - 1];
  return true;
}

SyncReport sync_rpm(const std::vector<double>& rpm_time_s, const std::vector<int>& ttlin,
                    const std::vector<double>& projection_time_s, const std::vector<double>& tags_rpm_s,
                    double fixed_offset_s, double tolerance_s) {
  if (projection_time_s.empty()) throw InvalidArgument("sync_rpm: no projection times");
  SyncReport r;
  const double p0 = *std::min_element(projection_time_s.begin(), projection_time_s.end());
  const double p1 = *std::max_element(projection_time_s.begin(), projection_time_s.end());
  r.projection_span_s = p1 - p0;
  r.window_start_s = r.window_end_s = kNaN;
  double ws, we;
  const bool have_window = ttlin_window(rpm_time_s, ttlin, 0, &ws, &we);
  if (have_window) {
    r.window_start_s = ws;
    r.window_end_s = we;
  }
  char buf[300];
  if (std::isfinite(fixed_offset_s)) {
    r.method = "offset";
    r.offset_s = fixed_offset_s;
    if (have_window) {
      r.disagreement_s = std::abs((p0 + r.offset_s) - ws);
      std::snprintf(buf, sizeof buf, "configured offset; first projection %.3f s from the ttlin window start",
                    r.disagreement_s);
      r.note = buf;
    }
  } else if (!tags_rpm_s.empty()) {
    if (tags_rpm_s.size() != projection_time_s.size())
      throw InvalidArgument("sync_rpm: " + std::to_string(tags_rpm_s.size()) + " time tags for " +
                            std::to_string(projection_time_s.size()) + " projections");
    std::vector<double> off;
    for (std::size_t i = 0; i < tags_rpm_s.size(); ++i) off.push_back(tags_rpm_s[i] - projection_time_s[i]);
    r.method = "time-tags";
    r.offset_s = detail::median(off);
    double spread = 0;
    for (double o : off)
      if (std::isfinite(o)) spread = std::max(spread, std::abs(o - r.offset_s));
    r.disagreement_s = spread;
    if (have_window) {
      // The tags must also agree with the x-ray window: its length against the span.
      r.disagreement_s = std::max(spread, std::abs((we - ws) - r.projection_span_s));
      std::snprintf(buf, sizeof buf,
                    "time tags; their first projection lies %.3f s from the ttlin window start; x-ray window %.3f s "
                    "long, projections span %.3f s",
                    (p0 + r.offset_s) - ws, we - ws, r.projection_span_s);
      r.note = buf;
    }
  } else if (have_window) {
    r.method = "ttlin";
    r.offset_s = ws - p0;
    r.disagreement_s = std::abs((we - ws) - r.projection_span_s);
    std::snprintf(buf, sizeof buf, "x-ray window %.3f s long, projections span %.3f s", we - ws, r.projection_span_s);
    r.note = buf;
  } else {
    throw InputError("rpm trace", "ttlin", "no x-ray window",
                     "cannot sync the trace with the projections; give time tags or an offset");
  }
  r.ok = r.disagreement_s <= tolerance_s;
  return r;
}

int rpm_inhale_sign(const BreathingSignal& rpm, double* agreement) {
  if (agreement) *agreement = kNaN;
  if (rpm.device_phase.size() != rpm.size() || rpm.size() < 3) return 0;
  std::vector<double> a, c;
  for (std::size_t i = 0; i < rpm.size(); ++i) {
    if (!rpm.flags.empty() && rpm.flags[i]) continue;
    if (!std::isfinite(rpm.value[i]) || !std::isfinite(rpm.device_phase[i])) continue;
    a.push_back(rpm.value[i]);
    c.push_back(std::cos(rpm.device_phase[i]));
  }
  const double r = detail::pearson(a, c);
  if (!std::isfinite(r)) return 0;
  if (agreement) *agreement = std::abs(r);
  return r < 0 ? -1 : 1;
}

BreathingSignal rpm_signal(const BreathingSignal& rpm, int sign) {
  rpm.validate("rpm_signal");
  if (sign == 0) sign = rpm_inhale_sign(rpm);
  if (sign == 0) sign = 1;
  BreathingSignal s = rpm;
  if (s.source.empty()) s.source = "rpm";
  for (auto& v : s.value) v *= sign;
  return s;
}

std::vector<double> remove_angle_trend(const std::vector<double>& value, const std::vector<double>& angle_rad,
                                       int harmonics) {
  if (value.size() != angle_rad.size()) throw InvalidArgument("remove_angle_trend: lengths differ");
  const int k = std::max(0, harmonics);
  const int m = 1 + 2 * k;
  std::vector<double> ata(m * m, 0.0), atb(m, 0.0), row(m);
  std::size_t used = 0;
  for (std::size_t i = 0; i < value.size(); ++i) {
    if (!std::isfinite(value[i]) || !std::isfinite(angle_rad[i])) continue;
    row[0] = 1;
    for (int h = 1; h <= k; ++h) {
      row[2 * h - 1] = std::cos(h * angle_rad[i]);
      row[2 * h] = std::sin(h * angle_rad[i]);
    }
    for (int a = 0; a < m; ++a) {
      atb[a] += row[a] * value[i];
      for (int b = 0; b < m; ++b) ata[a * m + b] += row[a] * row[b];
    }
    ++used;
  }
  if (used < static_cast<std::size_t>(2 * m)) throw InvalidArgument("remove_angle_trend: too few samples");
  for (int a = 0; a < m; ++a) ata[a * m + a] += 1e-9 * (ata[0] + 1.0);
  // Gaussian elimination with partial pivoting.
  std::vector<double> A = ata, x = atb;
  for (int c = 0; c < m; ++c) {
    int p = c;
    for (int r = c + 1; r < m; ++r)
      if (std::abs(A[r * m + c]) > std::abs(A[p * m + c])) p = r;
    for (int j = 0; j < m; ++j) std::swap(A[c * m + j], A[p * m + j]);
    std::swap(x[c], x[p]);
    for (int r = c + 1; r < m; ++r) {
      const double f = A[r * m + c] / A[c * m + c];
      for (int j = c; j < m; ++j) A[r * m + j] -= f * A[c * m + j];
      x[r] -= f * x[c];
    }
  }
  for (int c = m - 1; c >= 0; --c) {
    for (int j = c + 1; j < m; ++j) x[c] -= A[c * m + j] * x[j];
    x[c] /= A[c * m + c];
  }
  std::vector<double> out(value.size(), kNaN);
  for (std::size_t i = 0; i < value.size(); ++i) {
    if (!std::isfinite(value[i]) || !std::isfinite(angle_rad[i])) continue;
    double f = x[0];
    for (int h = 1; h <= k; ++h) f += x[2 * h - 1] * std::cos(h * angle_rad[i]) + x[2 * h] * std::sin(h * angle_rad[i]);
    out[i] = value[i] - f;
  }
  return out;
}

namespace {

// Otsu's threshold of values histogrammed in 256 bins over [lo, hi] (values outside
// fall in the end bins); NaN when the range is empty.
template <typename T>
double otsu_in_range(const std::vector<T>& v, double lo, double hi) {
  if (!(hi > lo)) return kNaN;
  const int nb = 256;
  std::vector<double> hist(nb, 0.0);
  for (T x : v) hist[std::clamp(static_cast<int>((x - lo) / (hi - lo) * nb), 0, nb - 1)] += 1;
  double total = static_cast<double>(v.size()), sum = 0;
  for (int i = 0; i < nb; ++i) sum += i * hist[i];
  double wb = 0, sb = 0, best = -1;
  int best_i = nb / 2;
  for (int i = 0; i < nb; ++i) {
    wb += hist[i];
    if (wb <= 0) continue;
    const double wf = total - wb;
    if (wf <= 0) break;
    sb += i * hist[i];
    const double mb = sb / wb, mf = (sum - sb) / wf;
    const double between = wb * wf * (mb - mf) * (mb - mf);
    if (between > best) {
      best = between;
      best_i = i;
    }
  }
  return lo + (best_i + 1.0) / nb * (hi - lo);
}

// Otsu's threshold over a sample of the stack's finite pixels.
double otsu_threshold(const ProjectionStack& st, std::int64_t r0, std::int64_t r1) {
  std::vector<double> v;
  const std::size_t step = std::max<std::size_t>(1, st.data.size() / 2000000);
  const std::size_t npix = st.pixels_per_view();
  for (std::size_t i = 0; i < st.data.size(); i += step) {
    const std::int64_t j = static_cast<std::int64_t>((i % npix) / st.nu());
    if (j < r0 || j >= r1) continue;
    if (std::isfinite(st.data[i])) v.push_back(st.data[i]);
  }
  if (v.empty()) return kNaN;
  return otsu_in_range(v, detail::percentile(v, 0.0), detail::percentile(v, 0.999));
}

cv::Mat disk(int r) {
  return cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1));
}

}  // namespace

namespace {

// Otsu threshold of a list of values (256 bins between their extremes).
double otsu_of(const std::vector<float>& v) {
  if (v.size() < 2) return kNaN;
  const auto [mn, mx] = std::minmax_element(v.begin(), v.end());
  return otsu_in_range(v, *mn, *mx);
}

}  // namespace

namespace {

// The row-attenuation surrogate (BodyRegion::kRows) over rows [r0, r1).
BreathingSignal rows_signal(const ProjectionStack& stack, const BodyAreaOptions& opt, std::int64_t r0, std::int64_t r1,
                            const std::vector<double>& ang, std::vector<double>* raw_total) {
  const std::int64_t P = stack.count(), nu = stack.nu();
  const std::int64_t rows = r1 - r0;
  // Row sums per view (P x rows, row fastest); a row with fewer than half its pixels
  // finite is NaN (its finite mean scaled to the row otherwise, so that a dead pixel
  // does not make a step).
  std::vector<double> rs(static_cast<std::size_t>(P * rows), kNaN);
  std::vector<std::int64_t> bad(P, 0);
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p) {
      const float* v = stack.view(p);
      for (std::int64_t j = 0; j < rows; ++j) {
        const float* row = v + (r0 + j) * nu;
        double sum = 0;
        std::int64_t n = 0;
        for (std::int64_t i = 0; i < nu; ++i)
          if (std::isfinite(row[i])) {
            sum += row[i];
            ++n;
          }
        bad[p] += nu - n;
        if (2 * n >= nu) rs[p * rows + j] = sum * static_cast<double>(nu) / static_cast<double>(n);
      }
    }
  });
  // A row missing in more than a tenth of the views (a dead row) is left out; a view
  // missing a kept row is left out.
  std::vector<std::int64_t> keep;
  for (std::int64_t j = 0; j < rows; ++j) {
    std::int64_t miss = 0;
    for (std::int64_t p = 0; p < P; ++p) miss += std::isfinite(rs[p * rows + j]) ? 0 : 1;
    if (10 * miss <= P) keep.push_back(j);
  }
  if (keep.size() < 3)
    throw InvalidArgument("body_area_signal: " + std::to_string(keep.size()) +
                          " detector rows hold finite values in most views, at least 3 needed");
  const std::size_t n = keep.size();
  std::vector<double> x(static_cast<std::size_t>(P) * n, kNaN);  // angle-detrended rows, view-major
  std::vector<char> view_ok(P, 1);
  parallel_for(static_cast<std::int64_t>(n), [&](std::int64_t b, std::int64_t e) {
    std::vector<double> col(P);
    for (std::int64_t k = b; k < e; ++k) {
      for (std::int64_t p = 0; p < P; ++p) col[p] = rs[p * rows + keep[k]];
      const auto d = remove_angle_trend(col, ang, opt.angle_harmonics);
      for (std::int64_t p = 0; p < P; ++p) x[p * n + k] = d[p];
    }
  });
  // The common mode (the same change on every row) is not breathing, which moves
  // attenuation between rows at the diaphragm: it is the body's width as the angle
  // turns, sharp where a body wider than the field starts to be cut by the detector
  // edge, and the exposure of the view. Each view loses its mean over the rows.
  for (std::int64_t p = 0; p < P; ++p) {
    double mean = 0;
    for (std::size_t k = 0; k < n; ++k) {
      if (!std::isfinite(x[p * n + k])) view_ok[p] = 0;
      mean += x[p * n + k];
    }
    if (!view_ok[p]) continue;
    mean /= static_cast<double>(n);
    for (std::size_t k = 0; k < n; ++k) x[p * n + k] -= mean;
  }
  // First principal component of the rows by power iteration on X^T X.
  std::vector<double> w(n, 1.0 / std::sqrt(static_cast<double>(n))), xw(P, 0.0), w2(n);
  for (int it = 0; it < 300; ++it) {
    for (std::int64_t p = 0; p < P; ++p) {
      double acc = 0;
      if (view_ok[p])
        for (std::size_t k = 0; k < n; ++k) acc += x[p * n + k] * w[k];
      xw[p] = acc;
    }
    std::fill(w2.begin(), w2.end(), 0.0);
    for (std::int64_t p = 0; p < P; ++p)
      if (view_ok[p])
        for (std::size_t k = 0; k < n; ++k) w2[k] += x[p * n + k] * xw[p];
    double norm = 0, change = 0;
    for (double q : w2) norm += q * q;
    norm = std::sqrt(norm);
    if (!(norm > 0)) throw InvalidArgument("body_area_signal: the detector rows do not change from view to view");
    for (std::size_t k = 0; k < n; ++k) {
      w2[k] /= norm;
      change = std::max(change, std::abs(w2[k] - w[k]));
    }
    w.swap(w2);
    if (change < 1e-10) break;
  }
  // Sign: the row of largest weight is the diaphragm's, whose attenuation falls on
  // inhale (lung replaces liver), so value = -(X w) with that weight positive.
  std::size_t kmax = 0;
  for (std::size_t k = 1; k < n; ++k)
    if (std::abs(w[k]) > std::abs(w[kmax])) kmax = k;
  const double sign = w[kmax] < 0 ? 1.0 : -1.0;
  BreathingSignal s;
  s.source = "row-pca";
  s.unit = "line integral x pixels (rows)";
  s.clock = "scan";
  s.time_s = stack.time_s;
  s.value.assign(P, kNaN);
  s.flags.assign(P, 0);
  if (raw_total) raw_total->assign(P, kNaN);
  for (std::int64_t p = 0; p < P; ++p) {
    if (raw_total) {
      double tot = 0;
      for (std::int64_t j = 0; j < rows; ++j)
        if (std::isfinite(rs[p * rows + j])) tot += rs[p * rows + j];
      (*raw_total)[p] = tot;
    }
    if (!view_ok[p]) {
      s.flags[p] |= kSignalTrackingLost;
      continue;
    }
    double acc = 0;
    for (std::size_t k = 0; k < n; ++k) acc += x[p * n + k] * w[k];
    s.value[p] = sign * acc;
    if (bad[p] > rows * nu / 10) s.flags[p] |= kSignalTrackingLost;
  }
  try {
    s.quality = find_extrema(s).quality;
  } catch (const Error&) {
    s.quality = 0;
  }
  return s;
}

}  // namespace

BreathingSignal body_area_signal(const ProjectionStack& stack, const BodyAreaOptions& opt,
                                 std::vector<double>* raw_area) {
  stack.validate("body_area_signal");
  const std::int64_t P = stack.count(), nu = stack.nu(), nv = stack.nv();
  if (static_cast<std::int64_t>(stack.time_s.size()) != P)
    throw InvalidArgument("body_area_signal: the stack has no acquisition time per view");
  if (P < 8) throw InvalidArgument("body_area_signal: " + std::to_string(P) + " views, at least 8 needed");
  const std::int64_t r0 = std::clamp<std::int64_t>(opt.row_begin, 0, nv);
  const std::int64_t r1 = opt.row_end < 0 ? nv : std::clamp<std::int64_t>(opt.row_end, r0, nv);
  if (r1 - r0 < 1) throw InvalidArgument("body_area_signal: empty row range");
  std::vector<double> ang(P);
  for (std::int64_t p = 0; p < P; ++p) ang[p] = stack.geometry.views[p].gantry_angle_rad;
  // Over a part arc the harmonics of the angle are nearly polynomials in time and would
  // follow the breathing itself: their number scales with the arc (a 40 degree arc keeps
  // the constant only, a full turn all of them).
  BodyAreaOptions o = opt;
  {
    const ScanArc arc = scan_arc(ang);
    const double f = arc.full ? 1.0 : std::clamp(arc.arc_rad / detail::kTwoPi, 0.0, 1.0);
    o.angle_harmonics = std::max(0, static_cast<int>(std::lround(std::max(0, opt.angle_harmonics) * f)));
  }
  if (o.region == BodyRegion::kRows) return rows_signal(stack, o, r0, r1, ang, raw_area);
  double thr = opt.threshold;
  if (!(thr >= 0)) thr = 0.25 * otsu_threshold(stack, r0, r1);
  if (!std::isfinite(thr)) throw InvalidArgument("body_area_signal: projections hold no finite contrast");
  const int rows = static_cast<int>(r1 - r0), cols = static_cast<int>(nu);
  std::vector<double> outline(P, kNaN), lung(P, kNaN), tin(P, kNaN);
  std::vector<std::int64_t> bad(P, 0);
  // The filled body outline of view p (the largest outer contour after morphology).
  auto body_mask = [&](std::int64_t p, std::int64_t* nbad) {
    const float* v = stack.view(p) + r0 * nu;
    cv::Mat mask(rows, cols, CV_8U);
    for (int j = 0; j < rows; ++j) {
      auto* m = mask.ptr<unsigned char>(j);
      for (int i = 0; i < cols; ++i) {
        const float x = v[j * nu + i];
        if (!std::isfinite(x)) ++*nbad;
        m[i] = (std::isfinite(x) && x > thr) ? 255 : 0;
      }
    }
    if (opt.open_radius_px > 0) cv::morphologyEx(mask, mask, cv::MORPH_OPEN, disk(opt.open_radius_px));
    if (opt.close_radius_px > 0) cv::morphologyEx(mask, mask, cv::MORPH_CLOSE, disk(opt.close_radius_px));
    std::vector<std::vector<cv::Point>> contours;
    cv::findContours(mask, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
    cv::Mat body = cv::Mat::zeros(mask.size(), CV_8U);
    if (!contours.empty()) {
      std::size_t best = 0;
      double ba = -1;
      for (std::size_t c = 0; c < contours.size(); ++c) {
        const double ar = std::abs(cv::contourArea(contours[c]));
        if (ar > ba) {
          ba = ar;
          best = c;
        }
      }
      cv::drawContours(body, contours, static_cast<int>(best), cv::Scalar(255), cv::FILLED);
    }
    return body;
  };
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p) {
      const float* v = stack.view(p) + r0 * nu;
      std::int64_t nbad = 0;
      const cv::Mat body = body_mask(p, &nbad);
      // Outline count with its row ends interpolated to sub-pixel.
      double area = cv::countNonZero(body);
      std::vector<float> inside;
      for (int j = 0; j < rows; ++j) {
        const auto* m = body.ptr<unsigned char>(j);
        const float* row = v + j * nu;
        for (int i = 0; i < cols; ++i) {
          if (m[i]) inside.push_back(std::isfinite(row[i]) ? row[i] : 0.f);
          if (i > 0 && !m[i - 1] && m[i] && row[i - 1] < thr && row[i] >= thr)
            area += (i - 0.5) - ((i - 1) + (thr - row[i - 1]) / (row[i] - row[i - 1]));
          if (i + 1 < cols && m[i] && !m[i + 1] && row[i + 1] < thr && row[i] >= thr)
            area += (i + (row[i] - thr) / (row[i] - row[i + 1])) - (i + 0.5);
        }
      }
      // A body wider than the detector touches both side edges on most rows: its
      // outline count says nothing about breathing there (the view is truncated).
      int both = 0;
      for (int j = 0; j < rows; ++j) {
        const auto* m = body.ptr<unsigned char>(j);
        if (m[0] && m[cols - 1]) ++both;
      }
      outline[p] = 2 * both > rows ? kNaN : area;
      tin[p] = otsu_of(inside);
      bad[p] = nbad;
    }
  });
  if (opt.region != BodyRegion::kOutline) {
    // Lungs: inside the outline, below an inner threshold that follows the angle
    // smoothly (each view's Otsu threshold, fitted on harmonics of the angle, so that
    // the threshold does not jump from view to view).
    const auto res = remove_angle_trend(tin, ang, o.angle_harmonics);
    std::vector<double> tin_s(P, kNaN);
    for (std::int64_t p = 0; p < P; ++p) tin_s[p] = tin[p] - res[p];
    parallel_for(P, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t p = b; p < e; ++p) {
        if (!std::isfinite(tin_s[p])) continue;
        const float* v = stack.view(p) + r0 * nu;
        std::int64_t nbad = 0;
        const cv::Mat body = body_mask(p, &nbad);
        cv::Mat lm = cv::Mat::zeros(body.size(), CV_8U);
        for (int j = 0; j < rows; ++j) {
          const auto* m = body.ptr<unsigned char>(j);
          auto* l = lm.ptr<unsigned char>(j);
          for (int i = 0; i < cols; ++i) {
            const float x = v[j * nu + i];
            l[i] = (m[i] && std::isfinite(x) && x < tin_s[p]) ? 255 : 0;
          }
        }
        if (opt.open_radius_px > 0) cv::morphologyEx(lm, lm, cv::MORPH_OPEN, disk(opt.open_radius_px));
        lung[p] = cv::countNonZero(lm);
      }
    });
  }
  auto make = [&](const std::vector<double>& a, const char* unit) {
    BreathingSignal s;
    s.source = "body-area";
    s.unit = unit;
    s.clock = "scan";
    s.time_s = stack.time_s;
    s.value = remove_angle_trend(a, ang, o.angle_harmonics);
    if (opt.equalise_angle_gain) {
      // The breathing swing of a count depends on the angle too (an AP chest-wall motion
      // barely changes an AP view's outline): divide by the swing's smooth angular
      // envelope, sqrt of the mean square fitted on harmonics 0..2 of the angle.
      std::vector<double> sq(P);
      for (std::int64_t p = 0; p < P; ++p) sq[p] = std::isfinite(s.value[p]) ? s.value[p] * s.value[p] : kNaN;
      const auto res = remove_angle_trend(sq, ang, 2);
      double emax = 0;
      std::vector<double> env(P, kNaN);
      for (std::int64_t p = 0; p < P; ++p)
        if (std::isfinite(sq[p]) && std::isfinite(res[p])) {
          env[p] = sq[p] - res[p];
          emax = std::max(emax, env[p]);
        }
      std::vector<double> first = s.value;
      for (std::int64_t p = 0; p < P; ++p)
        if (std::isfinite(first[p]) && std::isfinite(env[p]) && emax > 0)
          first[p] /= std::sqrt(std::max(env[p], 0.05 * emax) / emax);
      // Signed gain: with a first phase from the equalised signal, fit value ~ g(angle) *
      // cos(2 pi phase) on harmonics 0..2 of the angle (the gain may change sign: a body
      // moving toward the source magnifies, away from it shrinks); then weight by
      // g / (g^2 + lambda), so views that see no breathing add no noise.
      try {
        BreathingSignal tmp = s;
        tmp.value = first;
        tmp.flags.assign(P, 0);
        const BreathingModel m0 = find_extrema(tmp);
        const int K = 2, nb = 1 + 2 * K;
        std::vector<double> ata(nb * nb, 0.0), atb(nb, 0.0), row(nb);
        std::vector<double> c(P, 0.0);
        for (std::int64_t p = 0; p < P; ++p) {
          const double ph = phase_at(m0, s.time_s[p], PhaseMethod::kLinear);
          if (!std::isfinite(ph) || !std::isfinite(s.value[p])) continue;
          c[p] = std::cos(detail::kTwoPi * ph);
          row[0] = c[p];
          for (int h = 1; h <= K; ++h) {
            row[2 * h - 1] = std::cos(h * ang[p]) * c[p];
            row[2 * h] = std::sin(h * ang[p]) * c[p];
          }
          for (int i = 0; i < nb; ++i) {
            atb[i] += row[i] * s.value[p];
            for (int j = 0; j < nb; ++j) ata[i * nb + j] += row[i] * row[j];
          }
        }
        for (int i = 0; i < nb; ++i) ata[i * nb + i] += 1e-9 * (ata[0] + 1.0);
        // Solve (small, symmetric positive): Gaussian elimination.
        for (int col = 0; col < nb; ++col) {
          int piv = col;
          for (int r = col + 1; r < nb; ++r)
            if (std::abs(ata[r * nb + col]) > std::abs(ata[piv * nb + col])) piv = r;
          for (int j = 0; j < nb; ++j) std::swap(ata[col * nb + j], ata[piv * nb + j]);
          std::swap(atb[col], atb[piv]);
          for (int r = col + 1; r < nb; ++r) {
            const double f = ata[r * nb + col] / ata[col * nb + col];
            for (int j = col; j < nb; ++j) ata[r * nb + j] -= f * ata[col * nb + j];
            atb[r] -= f * atb[col];
          }
        }
        for (int col = nb - 1; col >= 0; --col) {
          for (int j = col + 1; j < nb; ++j) atb[col] -= ata[col * nb + j] * atb[j];
          atb[col] /= ata[col * nb + col];
        }
        std::vector<double> g(P, 0.0);
        double gmax = 0;
        for (std::int64_t p = 0; p < P; ++p) {
          g[p] = atb[0];
          for (int h = 1; h <= K; ++h)
            g[p] += atb[2 * h - 1] * std::cos(h * ang[p]) + atb[2 * h] * std::sin(h * ang[p]);
          gmax = std::max(gmax, std::abs(g[p]));
        }
        if (gmax > 0) {
          const double lambda = 0.04 * gmax * gmax;
          for (std::int64_t p = 0; p < P; ++p)
            if (std::isfinite(s.value[p])) s.value[p] = s.value[p] * g[p] / (g[p] * g[p] + lambda) * gmax;
        } else {
          s.value = first;
        }
      } catch (const Error&) {
        s.value = first;
      }
    }
    s.flags.assign(P, 0);
    for (std::int64_t p = 0; p < P; ++p) {
      if (bad[p] > (r1 - r0) * nu / 10 || !std::isfinite(a[p]) || !std::isfinite(s.value[p]))
        s.flags[p] |= kSignalTrackingLost;
    }
    try {
      s.quality = find_extrema(s).quality;
    } catch (const Error&) {
      s.quality = 0;
    }
    return s;
  };
  BreathingSignal chosen;
  const std::vector<double>* raw = &outline;
  if (opt.region == BodyRegion::kOutline) {
    chosen = make(outline, "pixels (outline)");
  } else if (opt.region == BodyRegion::kLung) {
    chosen = make(lung, "pixels (lung)");
    raw = &lung;
  } else {
    auto a = make(outline, "pixels (outline)");
    auto b = make(lung, "pixels (lung)");
    if (b.quality > a.quality) {
      chosen = std::move(b);
      raw = &lung;
    } else {
      chosen = std::move(a);
    }
    std::vector<double> raw_rows;
    try {
      auto c = rows_signal(stack, o, r0, r1, ang, &raw_rows);
      if (c.quality >= chosen.quality) {
        if (raw_area) *raw_area = raw_rows;
        return c;
      }
    } catch (const Error&) {
      // No row signal: keep the better region count.
    }
  }
  if (raw_area) *raw_area = *raw;
  return chosen;
}

BreathingSignal amsterdam_shroud_signal(const ProjectionStack& stack, const ShroudOptions& opt,
                                        std::vector<float>* shroud) {
  stack.validate("amsterdam_shroud_signal");
  const std::int64_t P = stack.count(), nu = stack.nu(), nv = stack.nv();
  if (static_cast<std::int64_t>(stack.time_s.size()) != P)
    throw InvalidArgument("amsterdam_shroud_signal: the stack has no acquisition time per view");
  if (nv < 8) throw InvalidArgument("amsterdam_shroud_signal: too few detector rows");
  std::vector<double> prof(static_cast<std::size_t>(P * nv), 0.0);
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p) {
      const float* v = stack.view(p);
      double* out = prof.data() + p * nv;
      for (std::int64_t j = 1; j + 1 < nv; ++j) {
        double s = 0;
        for (std::int64_t i = 0; i < nu; ++i) {
          const float a = v[(j + 1) * nu + i], c = v[(j - 1) * nu + i];
          if (!std::isfinite(a) || !std::isfinite(c)) continue;
          s += std::max(0.0, -0.5 * (static_cast<double>(a) - c));
        }
        out[j] = s;
      }
      double mean = 0;
      for (std::int64_t j = 0; j < nv; ++j) mean += out[j];
      mean /= nv;
      for (std::int64_t j = 0; j < nv; ++j) out[j] -= mean;
    }
  });
  if (shroud) {
    shroud->resize(prof.size());
    for (std::size_t i = 0; i < prof.size(); ++i) (*shroud)[i] = static_cast<float>(prof[i]);
  }
  const int S = std::max(1, opt.max_shift_rows);
  BreathingSignal s;
  s.source = "shroud";
  s.unit = "mm";
  s.clock = "scan";
  s.time_s = stack.time_s;
  s.value.assign(P, kNaN);
  s.flags.assign(P, 0);
  const double sv = stack.geometry.detector.spacing_v_mm;
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    std::vector<double> ref(nv);
    for (std::int64_t p = b; p < e; ++p) {
      std::fill(ref.begin(), ref.end(), 0.0);
      int cnt = 0;
      for (std::int64_t q = 0; q < P; ++q)
        if (std::abs(stack.time_s[q] - stack.time_s[p]) <= 0.5 * opt.reference_window_s) {
          const double* pr = prof.data() + q * nv;
          for (std::int64_t j = 0; j < nv; ++j) ref[j] += pr[j];
          ++cnt;
        }
      const double* cur = prof.data() + p * nv;
      std::vector<double> cc(2 * S + 1, -1e300);
      for (int sh = -S; sh <= S; ++sh) {
        double num = 0, n1 = 0, n2 = 0;
        for (std::int64_t j = 0; j < nv; ++j) {
          const std::int64_t k = j + sh;
          if (k < 0 || k >= nv) continue;
          num += ref[j] * cur[k];
          n1 += ref[j] * ref[j];
          n2 += cur[k] * cur[k];
        }
        if (n1 > 0 && n2 > 0) cc[sh + S] = num / std::sqrt(n1 * n2);
      }
      int best = 0;
      for (int i = 1; i < 2 * S + 1; ++i)
        if (cc[i] > cc[best]) best = i;
      double frac = 0;
      if (best > 0 && best < 2 * S) {
        const double ym = cc[best - 1], y0 = cc[best], yp = cc[best + 1];
        const double den = ym - 2 * y0 + yp;
        if (den < 0) frac = std::clamp(0.5 * (ym - yp) / den, -0.5, 0.5);
      }
      if (cc[best] <= -1e299 || cnt == 0) {
        s.flags[p] |= kSignalTrackingLost;
        continue;
      }
      if (best == 0 || best == 2 * S) s.flags[p] |= kSignalTrackingLost;
      s.value[p] = -(best - S + frac) * sv;
    }
  });
  for (std::int64_t p = 0; p < P; ++p)
    if (!std::isfinite(s.value[p])) s.value[p] = 0.0;
  return s;
}

std::vector<std::uint32_t> flags_at(const BreathingSignal& s, const std::vector<double>& t) {
  std::vector<std::uint32_t> out(t.size(), 0);
  for (std::size_t i = 0; i < t.size(); ++i) {
    if (s.size() == 0 || !(t[i] >= s.time_s.front() && t[i] <= s.time_s.back())) {
      out[i] = kSignalGap;
      continue;
    }
    if (s.flags.empty()) continue;
    const auto it = std::lower_bound(s.time_s.begin(), s.time_s.end(), t[i]);
    const std::size_t j = static_cast<std::size_t>(it - s.time_s.begin());
    out[i] = s.flags[std::min(j, s.size() - 1)] | (j > 0 ? s.flags[j - 1] : 0u);
  }
  return out;
}

std::vector<double> interpolate(const BreathingSignal& s, const std::vector<double>& t) {
  std::vector<double> tt, vv;
  for (std::size_t i = 0; i < s.size(); ++i)
    if (std::isfinite(s.value[i]) && std::isfinite(s.time_s[i])) {
      tt.push_back(s.time_s[i]);
      vv.push_back(s.value[i]);
    }
  std::vector<double> out(t.size());
  for (std::size_t i = 0; i < t.size(); ++i) out[i] = detail::interp(tt, vv, t[i]);
  return out;
}

double signal_correlation(const BreathingSignal& a, const BreathingSignal& b, double highpass_s) {
  auto hp = [highpass_s](const BreathingSignal& s) {
    std::vector<double> v = s.value;
    if (highpass_s <= 0) return v;
    // The mean over |t_j - t_i| <= highpass_s / 2 as a sliding window over the samples in
    // time order: linear in the trace length (a 100k-sample trace takes milliseconds).
    const std::vector<double>& t = s.time_s;
    std::vector<std::size_t> order(v.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
    if (!std::is_sorted(t.begin(), t.end()))
      std::stable_sort(order.begin(), order.end(), [&t](std::size_t x, std::size_t y) { return t[x] < t[y]; });
    std::vector<double> out(v.size(), kNaN);
    const double half = 0.5 * highpass_s;
    double sum = 0;
    long n = 0;
    std::size_t lo = 0, hi = 0;  // window [lo, hi) in `order`
    for (std::size_t k = 0; k < order.size(); ++k) {
      const double ti = t[order[k]];
      for (; hi < order.size() && t[order[hi]] - ti <= half; ++hi)
        if (std::isfinite(v[order[hi]])) sum += v[order[hi]], ++n;
      for (; lo < hi && ti - t[order[lo]] > half; ++lo)
        if (std::isfinite(v[order[lo]])) sum -= v[order[lo]], --n;
      const std::size_t i = order[k];
      if (n > 0 && std::isfinite(v[i])) out[i] = v[i] - sum / static_cast<double>(n);
    }
    return out;
  };
  BreathingSignal bb = b;
  bb.value = hp(b);
  const auto bi = interpolate(bb, a.time_s);
  return detail::pearson(hp(a), bi);
}

}  // namespace ct4d::sorting
