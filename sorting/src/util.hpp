#pragma once
// Small numeric helpers private to the sorting stage.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

namespace ct4d::sorting::detail {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kTwoPi = 6.283185307179586476925286766559;

inline double percentile(std::vector<double> v, double q) {
  v.erase(std::remove_if(v.begin(), v.end(), [](double x) { return !std::isfinite(x); }), v.end());
  if (v.empty()) return kNaN;
  // The order statistics i and i + 1 (selection, not a whole sort: the same values).
  const double pos = q * static_cast<double>(v.size() - 1);
  const std::size_t i = static_cast<std::size_t>(std::floor(pos));
  const std::size_t j = std::min(i + 1, v.size() - 1);
  const auto at = v.begin() + static_cast<std::ptrdiff_t>(i);
  std::nth_element(v.begin(), at, v.end());
  const double vi = *at;
  const double vj = j == i ? vi : *std::min_element(at + 1, v.end());
  return vi + (pos - static_cast<double>(i)) * (vj - vi);
}
inline double median(const std::vector<double>& v) {
  return percentile(v, 0.5);
}

/// Gaussian smoothing of a uniformly sampled sequence, sigma in samples, edges
/// renormalised.
inline std::vector<double> gaussian_smooth(const std::vector<double>& x, double sigma) {
  if (sigma < 0.5 || x.size() < 3) return x;
  const int r = static_cast<int>(std::ceil(3 * sigma));
  std::vector<double> k(2 * r + 1);
  for (int i = -r; i <= r; ++i) k[i + r] = std::exp(-0.5 * i * i / (sigma * sigma));
  const int n = static_cast<int>(x.size());
  std::vector<double> y(x.size());
  for (int i = 0; i < n; ++i) {
    double s = 0, w = 0;
    for (int d = -r; d <= r; ++d) {
      const int j = i + d;
      if (j < 0 || j >= n) continue;
      s += k[d + r] * x[j];
      w += k[d + r];
    }
    y[i] = s / w;
  }
  return y;
}

/// Centred moving mean over `w` samples (odd), truncated at the edges.
inline std::vector<double> moving_mean(const std::vector<double>& x, int w) {
  const int n = static_cast<int>(x.size());
  std::vector<double> c(n + 1, 0.0);
  for (int i = 0; i < n; ++i) c[i + 1] = c[i] + x[i];
  const int h = std::max(0, w / 2);
  std::vector<double> y(n);
  for (int i = 0; i < n; ++i) {
    const int a = std::max(0, i - h), b = std::min(n, i + h + 1);
    y[i] = (c[b] - c[a]) / (b - a);
  }
  return y;
}

/// Linear interpolation of (t, v) at time q; NaN outside [t.front(), t.back()].
inline double interp(const std::vector<double>& t, const std::vector<double>& v, double q) {
  if (t.empty() || !(q >= t.front() && q <= t.back())) return kNaN;
  auto it = std::upper_bound(t.begin(), t.end(), q);
  if (it == t.end()) return v.back();
  const std::size_t j = static_cast<std::size_t>(it - t.begin());
  if (j == 0) return v.front();
  const double t0 = t[j - 1], t1 = t[j];
  if (t1 <= t0) return v[j];
  const double a = (q - t0) / (t1 - t0);
  return v[j - 1] + a * (v[j] - v[j - 1]);
}

inline double pearson(const std::vector<double>& a, const std::vector<double>& b) {
  double sa = 0, sb = 0;
  std::size_t n = 0;
  for (std::size_t i = 0; i < a.size() && i < b.size(); ++i)
    if (std::isfinite(a[i]) && std::isfinite(b[i])) {
      sa += a[i];
      sb += b[i];
      ++n;
    }
  if (n < 3) return kNaN;
  sa /= n;
  sb /= n;
  double sab = 0, saa = 0, sbb = 0;
  for (std::size_t i = 0; i < a.size() && i < b.size(); ++i)
    if (std::isfinite(a[i]) && std::isfinite(b[i])) {
      sab += (a[i] - sa) * (b[i] - sb);
      saa += (a[i] - sa) * (a[i] - sa);
      sbb += (b[i] - sb) * (b[i] - sb);
    }
  if (saa <= 0 || sbb <= 0) return kNaN;
  return sab / std::sqrt(saa * sbb);
}

inline double wrap01(double p) {
  p = p - std::floor(p);
  return p >= 1.0 ? 0.0 : p;
}

}  // namespace ct4d::sorting::detail
