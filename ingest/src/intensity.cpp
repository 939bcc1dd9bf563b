// Raw intensities to line integrals: bad-pixel repair, I0, norm chamber, 2x2 binning.

#include <algorithm>
#include <cmath>
#include <vector>

#include "ct4d/ingest.hpp"
#include "util.hpp"

namespace ct4d::ingest {

namespace {

/// Replaces the listed bad pixels by the mean of their good 8-neighbours (`good` tells
/// a good value), growing inwards over clusters; pixels never reached get `fallback`.
template <class Good>
void repair(float* img, std::vector<std::int64_t> todo, std::int64_t w, std::int64_t h, float fallback, Good good) {
  std::vector<std::pair<std::int64_t, float>> done;
  for (int pass = 0; pass < 64 && !todo.empty(); ++pass) {
    done.clear();
    std::vector<std::int64_t> left;
    for (std::int64_t i : todo) {
      const std::int64_t x = i % w, y = i / w;
      double s = 0;
      int c = 0;
      for (std::int64_t dy = -1; dy <= 1; ++dy)
        for (std::int64_t dx = -1; dx <= 1; ++dx) {
          const std::int64_t xx = x + dx, yy = y + dy;
          if ((dx == 0 && dy == 0) || xx < 0 || yy < 0 || xx >= w || yy >= h) continue;
          const float v = img[xx + w * yy];
          if (good(v)) {
            s += v;
            ++c;
          }
        }
      if (c > 0)
        done.emplace_back(i, static_cast<float>(s / c));
      else
        left.push_back(i);
    }
    if (done.empty()) break;
    for (const auto& [i, v] : done) img[i] = v;
    todo.swap(left);
  }
  for (std::int64_t i : todo) img[i] = fallback;
}

double percentile(const float* v, std::size_t n, double pct) {
  std::vector<float> s;
  const std::size_t step = std::max<std::size_t>(1, n / 16384);
  s.reserve(n / step + 1);
  for (std::size_t i = 0; i < n; i += step) s.push_back(v[i]);
  const double q = std::clamp(pct, 0.0, 100.0) / 100.0;
  const std::size_t k = std::min(s.size() - 1, static_cast<std::size_t>(q * static_cast<double>(s.size() - 1) + 0.5));
  std::nth_element(s.begin(), s.begin() + static_cast<std::ptrdiff_t>(k), s.end());
  return s[k];
}

std::vector<float> bin2(const float* in, std::int64_t w, std::int64_t h) {
  const std::int64_t wb = w / 2, hb = h / 2;
  std::vector<float> out(static_cast<std::size_t>(wb * hb));
  for (std::int64_t y = 0; y < hb; ++y) {
    const float* r0 = in + (2 * y) * w;
    const float* r1 = r0 + w;
    float* o = out.data() + y * wb;
    for (std::int64_t x = 0; x < wb; ++x) o[x] = 0.25f * (r0[2 * x] + r0[2 * x + 1] + r1[2 * x] + r1[2 * x + 1]);
  }
  return out;
}

}  // namespace

namespace {

/// The conversion; `scratch` (may be null) is the pixels themselves, writable, so that
/// a repair needs no copy.
ViewCorrection convert(const float* pixels, float* scratch, std::int64_t width, std::int64_t height,
                       const IntensityOptions& opt, double norm_chamber, double norm_reference, float* out) {
  if (width <= 0 || height <= 0) throw InvalidArgument("to_line_integrals: empty image");
  if (opt.binning != 1 && opt.binning != 2)
    throw ConfigError("ingest.binning", std::to_string(opt.binning), "must be 1 or 2");
  if (opt.binning == 2 && (width < 2 || height < 2)) throw InvalidArgument("to_line_integrals: image too small to bin");
  const std::size_t n = static_cast<std::size_t>(width * height);
  if (!opt.flood.empty() && opt.flood.size() != n)
    throw InvalidArgument("to_line_integrals: flood image size differs from the projection");
  ViewCorrection c;
  const float dark = static_cast<float>(opt.dark);
  const bool sat = std::isfinite(opt.saturation);
  const float satv = sat ? static_cast<float>(opt.saturation) : 0.f;
  auto good = [&](float v) { return std::isfinite(v) && v > dark && v != 0.f && !(sat && v >= satv); };
  std::vector<std::int64_t> bad;
  for (std::size_t i = 0; i < n; ++i)
    if (!good(pixels[i])) bad.push_back(static_cast<std::int64_t>(i));
  const std::int64_t nbad = static_cast<std::int64_t>(bad.size());
  double i0 = opt.i0;
  const bool estimate = opt.flood.empty() && !std::isfinite(opt.i0);
  std::vector<float> img;
  const float* src_img = pixels;
  if (nbad > 0) {
    float* work = scratch;
    if (!work) {
      img.assign(pixels, pixels + n);
      work = img.data();
    }
    for (std::int64_t i : bad) {
      const float v = work[i];
      if (!std::isfinite(v)) ++c.non_finite;
      else if (v == 0.f) ++c.dead;
      else if (v <= dark) ++c.below_dark;
      else ++c.saturated;
    }
    float fallback = dark + 1.f;
    if (std::isfinite(i0)) fallback = static_cast<float>(i0);
    if (nbad == static_cast<std::int64_t>(n)) {
      std::fill(work, work + n, fallback);
    } else {
      repair(work, std::move(bad), width, height, fallback, good);
    }
    src_img = work;
  }
  c.repaired = nbad;
  c.pixels = static_cast<std::int64_t>(n);
  std::int64_t w = width, h = height;
  std::vector<float> binned, binned_flood;
  const float* flood = opt.flood.empty() ? nullptr : opt.flood.data();
  if (opt.binning == 2) {
    binned = bin2(src_img, w, h);
    src_img = binned.data();
    if (flood) {
      binned_flood = bin2(flood, w, h);
      flood = binned_flood.data();
    }
    w /= 2;
    h /= 2;
  }
  if (opt.use_norm_chamber && !estimate && std::isfinite(norm_chamber) && norm_chamber > 0 &&
      std::isfinite(norm_reference) && norm_reference > 0)
    c.norm_factor = norm_chamber / norm_reference;
  if (estimate) {
    i0 = percentile(src_img, static_cast<std::size_t>(w * h), opt.i0_percentile);
    if (!(i0 > dark)) i0 = dark + 1.0;
  }
  c.i0 = !flood ? i0 : percentile(flood, static_cast<std::size_t>(w * h), 50.0);
  const float minv = 1e-3f;
  const float nf = static_cast<float>(c.norm_factor);
  for (std::int64_t y = 0; y < h; ++y) {
    const float* src = src_img + (h - 1 - y) * w;
    const float* fl = flood ? flood + (h - 1 - y) * w : nullptr;
    float* dst = out + y * w;
    const float a0 = static_cast<float>(i0) * nf - dark;
    for (std::int64_t x = 0; x < w; ++x) {
      const float a = fl ? std::max(minv, fl[x] * nf - dark) : std::max(minv, a0);
      const float b = std::max(minv, src[x] - dark);
      const float li = std::log(a / b);
      dst[x] = std::isfinite(li) ? li : 0.f;
      c.negative += dst[x] < -0.05f ? 1 : 0;
    }
  }
  return c;
}

}  // namespace

ViewCorrection to_line_integrals(const float* pixels, std::int64_t width, std::int64_t height,
                                 const IntensityOptions& opt, double norm_chamber, double norm_reference,
                                 float* out) {
  return convert(pixels, nullptr, width, height, opt, norm_chamber, norm_reference, out);
}

namespace detail {
ViewCorrection to_line_integrals_in_place(float* pixels, std::int64_t width, std::int64_t height,
                                          const IntensityOptions& opt, double norm_chamber, double norm_reference,
                                          float* out) {
  return convert(pixels, pixels, width, height, opt, norm_chamber, norm_reference, out);
}
}  // namespace detail

}  // namespace ct4d::ingest
