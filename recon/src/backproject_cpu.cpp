#include <algorithm>
#include <cmath>

#include "ct4d/core/errors.hpp"
#include "recon_internal.hpp"

namespace ct4d::recon::detail {

namespace {

/// Narrows [lo, hi] to the i with a + b*i >= 0.
void keep_nonneg(double a, double b, double& lo, double& hi) {
  if (b == 0) {
    if (a < 0) hi = lo - 1;
    return;
  }
  const double r = -a / b;
  if (b > 0) lo = std::max(lo, r);
  else hi = std::min(hi, r);
}

}  // namespace

void fdk_backproject_cpu(const ProjectionStack& q, Volume& vol) {
  const auto mats = index_matrices(q.geometry, vol);
  const std::int64_t nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  const std::int64_t nu = q.nu(), nv = q.nv(), P = q.count();
  // Views with a one-pixel zero border: bilinear reads need no bounds test.
  const std::int64_t pu = nu + 2, pv = nv + 2;
  std::vector<float> pad(static_cast<std::size_t>(P * pu * pv), 0.f);
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p)
      for (std::int64_t j = 0; j < nv; ++j)
        std::copy_n(q.view(p) + j * nu, nu, pad.data() + (p * pv + j + 1) * pu + 1);
  });
  parallel_for(
      ny * nz,
      [&](std::int64_t b, std::int64_t e) {
        std::vector<float> acc(static_cast<std::size_t>(nx));
        for (std::int64_t row = b; row < e; ++row) {
          const double j = static_cast<double>(row % ny), k = static_cast<double>(row / ny);
          std::fill(acc.begin(), acc.end(), 0.f);
          for (std::int64_t p = 0; p < P; ++p) {
            const auto& m = mats[p];
            const float* img = pad.data() + p * pu * pv;
            const double x0 = m[1] * j + m[2] * k + m[3], y0 = m[5] * j + m[6] * k + m[7], w0 = m[9] * j + m[10] * k + m[11];
            // Voxels i with w > 0 and -1 <= u < nu, -1 <= v < nv form one interval.
            double lo = 0, hi = static_cast<double>(nx - 1);
            keep_nonneg(w0 - 1e-9, m[8], lo, hi);
            keep_nonneg(x0 + w0, m[0] + m[8], lo, hi);
            keep_nonneg(static_cast<double>(nu) * w0 - x0, static_cast<double>(nu) * m[8] - m[0], lo, hi);
            keep_nonneg(y0 + w0, m[4] + m[8], lo, hi);
            keep_nonneg(static_cast<double>(nv) * w0 - y0, static_cast<double>(nv) * m[8] - m[4], lo, hi);
            const std::int64_t i0 = static_cast<std::int64_t>(std::ceil(lo)), i1 = static_cast<std::int64_t>(std::floor(hi));
            const float fx0 = static_cast<float>(x0), fy0 = static_cast<float>(y0), fw0 = static_cast<float>(w0);
            const float fm0 = static_cast<float>(m[0]), fm4 = static_cast<float>(m[4]), fm8 = static_cast<float>(m[8]);
            for (std::int64_t i = i0; i <= i1; ++i) {
              const float fi = static_cast<float>(i);
              const float iw = 1.0f / (fw0 + fm8 * fi);
              const float u = (fx0 + fm0 * fi) * iw + 1.0f, v = (fy0 + fm4 * fi) * iw + 1.0f;
              // Clamped so that float rounding at the interval ends cannot leave the border.
              const float cu = std::min(std::max(u, 0.0f), static_cast<float>(nu) + 0.999f);
              const float cv = std::min(std::max(v, 0.0f), static_cast<float>(nv) + 0.999f);
              const std::int64_t iu = static_cast<std::int64_t>(cu), iv = static_cast<std::int64_t>(cv);
              const float a = cu - static_cast<float>(iu), bb = cv - static_cast<float>(iv);
              const float* r0 = img + iv * pu + iu;
              const float* r1 = r0 + pu;
              const float val = (1 - bb) * (r0[0] + a * (r0[1] - r0[0])) + bb * (r1[0] + a * (r1[1] - r1[0]));
              acc[i] += iw * iw * val;
            }
          }
          float* out = vol.data.data() + row * nx;
          for (std::int64_t i = 0; i < nx; ++i) out[i] += acc[i];
        }
      },
      1);
}

}  // namespace ct4d::recon::detail
