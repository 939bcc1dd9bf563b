#include "ct4d/hu_calibration.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"

namespace ct4d::exporter {

HuMap hu_map_fixed(double mu_water) {
  if (!(mu_water > 0)) throw InvalidArgument("hu map: mu_water = " + std::to_string(mu_water) + " must be > 0");
  HuMap m;
  m.method = "fixed";
  m.slope = 1000.0 / mu_water;
  m.intercept = -1000.0;
  m.air_mu = 0;
  m.tissue_mu = mu_water;
  m.tissue_hu = 0;
  return m;
}

HuMap hu_map_from_data(const Volume& mu, double mu_water, double tissue_hu, double min_fraction) {
  if (!(tissue_hu > -300 && tissue_hu < 300))
    throw InvalidArgument("hu map: tissue HU " + std::to_string(tissue_hu) + " must be in (-300, 300)");
  HuMap fixed = hu_map_fixed(mu_water);
  // Bins of 5 HU nominal from -1500 to +1500 HU nominal.
  const double lo = -0.5 * mu_water, width = 0.005 * mu_water;
  const int nb = 600;
  std::vector<double> h(nb, 0.0);
  double n = 0;
  for (float v : mu.data) {
    if (!std::isfinite(v)) continue;
    n += 1;
    const int b = static_cast<int>(std::floor((v - lo) / width));
    if (b >= 0 && b < nb) h[b] += 1;
  }
  if (n < 1000) {
    fixed.note = "too few finite voxels (" + std::to_string(static_cast<long long>(n)) + ") for a histogram";
    return fixed;
  }
  // Gaussian smoothing, sigma 2 bins (10 HU): noise splits no peak.
  std::vector<double> s(nb, 0.0);
  for (int b = 0; b < nb; ++b) {
    double acc = 0, wsum = 0;
    for (int d = -6; d <= 6; ++d) {
      if (b + d < 0 || b + d >= nb) continue;
      const double w = std::exp(-0.125 * d * d);
      acc += w * h[b + d], wsum += w;
    }
    s[b] = acc / wsum;
  }
  auto bin_of = [&](double hu_nominal) { return static_cast<int>(std::floor((mu_water * (1 + hu_nominal / 1000.0) - lo) / width)); };
  struct Peak {
    double mu = 0, fraction = 0;
    bool ok = false;
  };
  auto peak = [&](double from_hu, double to_hu) {
    Peak p;
    const int a = std::max(1, bin_of(from_hu)), z = std::min(nb - 2, bin_of(to_hu));
    int best = -1;
    for (int b = a; b <= z; ++b)
      if (s[b] >= s[b - 1] && s[b] >= s[b + 1] && (best < 0 || s[b] > s[best])) best = b;
    if (best < 0) return p;
    // Parabola through the three bins about the top.
    const double ym = s[best - 1], y0 = s[best], yp = s[best + 1], den = ym - 2 * y0 + yp;
    const double off = den < 0 ? std::clamp(0.5 * (ym - yp) / den, -0.5, 0.5) : 0.0;
    p.mu = lo + (best + 0.5 + off) * width;
    double mass = 0;
    for (int b = std::max(0, best - 3); b <= std::min(nb - 1, best + 3); ++b) mass += h[b];
    p.fraction = mass / n;
    p.ok = p.fraction >= min_fraction;
    return p;
  };
  const Peak air = peak(-1200, -880), tissue = peak(-300, 300);
  char buf[200];
  if (!air.ok || !tissue.ok) {
    std::snprintf(buf, sizeof buf, "no %s peak holding %.1f%% of the voxels (air %.2f%%, tissue %.2f%%)",
                  !air.ok ? "air" : "tissue", 100 * min_fraction, 100 * air.fraction, 100 * tissue.fraction);
    fixed.note = buf;
    return fixed;
  }
  HuMap m;
  m.method = "data";
  m.air_mu = air.mu;
  m.tissue_mu = tissue.mu;
  m.air_fraction = air.fraction;
  m.tissue_fraction = tissue.fraction;
  m.fixed_tissue_hu = fixed.hu(tissue.mu);
  m.tissue_hu = tissue_hu;
  m.slope = (1000.0 + tissue_hu) / (tissue.mu - air.mu);
  m.intercept = -1000.0 - m.slope * air.mu;
  return m;
}

HuMap hu_map_from_planning_ct(const Volume& mu, const Volume& ct, double mu_water, const Volume* ct_weight) {
  if (!(mu_water > 0)) throw InvalidArgument("hu map: mu_water = " + std::to_string(mu_water) + " must be > 0");
  if (!mu.same_grid(ct)) throw InvalidArgument("hu map: the aligned planning CT is not on the image's grid (run ct4d align)");
  if (ct_weight && !ct_weight->same_grid(ct))
    throw InvalidArgument("hu map: the aligned planning CT's weight is not on its grid (run ct4d align again)");
  std::vector<std::size_t> in;
  for (std::size_t q = 0; q < mu.data.size(); ++q) {
    const float c = ct.data[q], m = mu.data[q];
    if (!std::isfinite(c) || !std::isfinite(m) || c == 0.f) continue;  // 0: outside the CT's extent
    if (ct_weight && !(ct_weight->data[q] >= 1.f)) continue;          // filled from the cone-beam image
    // Inside the body by both images (the cone-beam one under the nominal water value):
    // what one of them misplaces (breathing, a set-up residue) stays out.
    if (1000.0 * (c - mu_water) / mu_water > -500 && 1000.0 * (m - mu_water) / mu_water > -500) in.push_back(q);
  }
  auto fit = [&](const std::vector<std::size_t>& idx, double& a, double& b) {
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (std::size_t q : idx) {
      const double x = mu.data[q], y = 1000.0 * (ct.data[q] - mu_water) / mu_water;
      sx += x, sy += y, sxx += x * x, sxy += x * y;
    }
    const double n = static_cast<double>(idx.size()), den = n * sxx - sx * sx;
    if (!(den > 0)) return false;
    a = (n * sxy - sx * sy) / den;
    b = (sy - a * sx) / n;
    return std::isfinite(a) && std::isfinite(b) && a > 0;
  };
  auto residual = [&](std::size_t q, double a, double b) {
    return 1000.0 * (ct.data[q] - mu_water) / mu_water - (a * mu.data[q] + b);
  };
  double a = 0, b = 0;
  if (in.size() < 1000 || !fit(in, a, b))
    throw InvalidArgument("hu map: " + std::to_string(in.size()) + " voxels inside the body of the planning CT give no positive slope");
  std::vector<double> r;
  r.reserve(in.size());
  for (std::size_t q : in) r.push_back(std::abs(residual(q, a, b)));
  std::nth_element(r.begin(), r.begin() + static_cast<std::ptrdiff_t>(r.size() / 2), r.end());
  const double cut = 3 * 1.4826 * r[r.size() / 2];
  std::vector<std::size_t> kept;
  for (std::size_t q : in)
    if (std::abs(residual(q, a, b)) <= cut) kept.push_back(q);
  if (kept.size() < 1000 || !fit(kept, a, b))
    throw InvalidArgument("hu map: the planning CT fit keeps " + std::to_string(kept.size()) + " voxels and no positive slope");
  HuMap m;
  m.method = "planning-ct";
  m.slope = a;
  m.intercept = b;
  m.air_mu = -(1000.0 + b) / a;
  m.tissue_mu = -b / a;  // where the map gives 0 HU (water)
  m.fit_voxels = static_cast<std::int64_t>(kept.size());
  double ss = 0;
  for (std::size_t q : kept) ss += residual(q, a, b) * residual(q, a, b);
  m.fit_rms_hu = std::sqrt(ss / static_cast<double>(kept.size()));
  m.fixed_tissue_hu = hu_map_fixed(mu_water).hu(m.tissue_mu);
  return m;
}

Volume apply_hu_map(const Volume& mu, const HuMap& map) {
  if (!(map.slope > 0) || !std::isfinite(map.intercept))
    throw InvalidArgument("hu map: slope " + std::to_string(map.slope) + " must be > 0");
  Volume out = mu.grid();  // its voxels written below (not copied first)
  out.data.resize(mu.data.size());
  const float* in = mu.data.data();
  float* o = out.data.data();
  parallel_for(static_cast<std::int64_t>(mu.data.size()), [&](std::int64_t a, std::int64_t b) {
    for (std::int64_t q = a; q < b; ++q) o[q] = static_cast<float>(map.slope * in[q] + map.intercept);
  }, 1 << 16);
  return out;
}

std::string describe(const HuMap& m) {
  char buf[320];
  if (m.method == "data")
    std::snprintf(buf, sizeof buf,
                  "HU map from the data: HU = %.6g mu %+.2f (air peak %.5f/mm -> -1000 HU, %.1f%% of voxels; tissue peak %.5f/mm "
                  "-> %+.0f HU, %.1f%%; the fixed constant would put that tissue at %+.1f HU)",
                  m.slope, m.intercept, m.air_mu, 100 * m.air_fraction, m.tissue_mu, m.tissue_hu, 100 * m.tissue_fraction,
                  m.fixed_tissue_hu);
  else if (m.method == "planning-ct")
    std::snprintf(buf, sizeof buf,
                  "HU map from the planning CT: HU = %.6g mu %+.2f (least squares over %lld voxels inside the body, residual "
                  "RMS %.1f HU; water at %.5f/mm, where the fixed constant gives %+.1f HU)",
                  m.slope, m.intercept, static_cast<long long>(m.fit_voxels), m.fit_rms_hu, m.tissue_mu, m.fixed_tissue_hu);
  else
    std::snprintf(buf, sizeof buf, "HU map fixed: HU = 1000 (mu - %.5f) / %.5f%s%s", m.tissue_mu, m.tissue_mu,
                  m.note.empty() ? "" : "; the data map was not used: ", m.note.c_str());
  return buf;
}

}  // namespace ct4d::exporter
