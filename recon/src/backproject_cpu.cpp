#include <cmath>

#include "ct4d/core/errors.hpp"
#include "recon_internal.hpp"

namespace ct4d::recon::detail {

namespace {
/// Bilinear sample of one view at pixel coordinates (u, v), zero outside.
inline float bilinear(const float* img, std::int64_t nu, std::int64_t nv, double u, double v) {
  const double fu = std::floor(u), fv = std::floor(v);
  const std::int64_t i = static_cast<std::int64_t>(fu), j = static_cast<std::int64_t>(fv);
  if (i < -1 || j < -1 || i >= nu || j >= nv) return 0.f;
  const float a = static_cast<float>(u - fu), b = static_cast<float>(v - fv);
  const bool i0 = i >= 0, i1 = i + 1 < nu, j0 = j >= 0, j1 = j + 1 < nv;
  const float p00 = (i0 && j0) ? img[j * nu + i] : 0.f;
  const float p10 = (i1 && j0) ? img[j * nu + i + 1] : 0.f;
  const float p01 = (i0 && j1) ? img[(j + 1) * nu + i] : 0.f;
  const float p11 = (i1 && j1) ? img[(j + 1) * nu + i + 1] : 0.f;
  return (1 - b) * ((1 - a) * p00 + a * p10) + b * ((1 - a) * p01 + a * p11);
}
}  // namespace

void fdk_backproject_cpu(const ProjectionStack& q, Volume& vol) {
  const auto mats = index_matrices(q.geometry, vol);
  const std::int64_t nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  const std::int64_t nu = q.nu(), nv = q.nv(), P = q.count();
  parallel_for(
      ny * nz,
      [&](std::int64_t b, std::int64_t e) {
        std::vector<float> acc(static_cast<std::size_t>(nx));
        for (std::int64_t row = b; row < e; ++row) {
          const double j = static_cast<double>(row % ny), k = static_cast<double>(row / ny);
          std::fill(acc.begin(), acc.end(), 0.f);
          for (std::int64_t p = 0; p < P; ++p) {
            const auto& m = mats[p];
            const float* img = q.view(p);
            double x0 = m[1] * j + m[2] * k + m[3], y0 = m[5] * j + m[6] * k + m[7], w0 = m[9] * j + m[10] * k + m[11];
            for (std::int64_t i = 0; i < nx; ++i) {
              const double di = static_cast<double>(i);
              const double w = w0 + m[8] * di;
              if (w <= 0) continue;
              const double iw = 1.0 / w;
              const float val = bilinear(img, nu, nv, (x0 + m[0] * di) * iw, (y0 + m[4] * di) * iw);
              acc[i] += static_cast<float>(iw * iw) * val;
            }
          }
          float* out = vol.data.data() + row * nx;
          for (std::int64_t i = 0; i < nx; ++i) out[i] += acc[i];
        }
      },
      1);
}

}  // namespace ct4d::recon::detail
