#include <algorithm>
#include <atomic>
#include <cmath>
#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define CT4D_RECON_X86 1
#endif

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


/// One column of the axial backprojection: out[k] += wt * bilinear(v = vb + k*dv) over
/// the transposed, zero-bordered view (columns c0 and c1 = c0 + pv, weight a between).
inline void column_scalar(const float* c0, const float* c1, float a, float wt, float fvb, float fdv, float vmax, float* out,
                          std::int64_t k0, std::int64_t k1) {
  for (std::int64_t k = k0; k <= k1; ++k) {
    // Clamped so that float rounding at the interval ends cannot leave the border.
    const float v = std::min(std::max(fvb + fdv * static_cast<float>(k), 0.0f), vmax);
    const std::int64_t iv = static_cast<std::int64_t>(v);
    const float bb = v - static_cast<float>(iv);
    const float t0 = c0[iv] + a * (c1[iv] - c0[iv]);
    const float t1 = c0[iv + 1] + a * (c1[iv + 1] - c0[iv + 1]);
    out[k] += wt * (t0 + bb * (t1 - t0));
  }
}

#ifdef CT4D_RECON_X86
/// The same with AVX2: the column pair is first blended along u into h (contiguous,
/// vectorised), then each voxel needs two gathers from h. `h` holds pv floats.
__attribute__((target("avx2,fma"))) void column_avx2(const float* c0, const float* c1, float a, float wt, float fvb, float fdv,
                                                       float vmax, float* out, std::int64_t k0, std::int64_t k1, float* h) {
  const float va_ = std::min(std::max(fvb + fdv * static_cast<float>(k0), 0.0f), vmax);
  const float vb_ = std::min(std::max(fvb + fdv * static_cast<float>(k1), 0.0f), vmax);
  const std::int64_t r0 = static_cast<std::int64_t>(std::min(va_, vb_));
  const std::int64_t r1 = static_cast<std::int64_t>(std::max(va_, vb_)) + 1;
  for (std::int64_t r = r0; r <= r1; ++r) h[r] = c0[r] + a * (c1[r] - c0[r]);
  const __m256 vw = _mm256_set1_ps(wt), vb = _mm256_set1_ps(fvb), vd = _mm256_set1_ps(fdv);
  const __m256 vmx = _mm256_set1_ps(vmax), zero = _mm256_setzero_ps(), eight = _mm256_set1_ps(8.f);
  __m256 kf = _mm256_add_ps(_mm256_set1_ps(static_cast<float>(k0)), _mm256_setr_ps(0, 1, 2, 3, 4, 5, 6, 7));
  std::int64_t k = k0;
  for (; k + 7 <= k1; k += 8) {
    const __m256 v = _mm256_min_ps(_mm256_max_ps(_mm256_fmadd_ps(vd, kf, vb), zero), vmx);
    const __m256i iv = _mm256_cvttps_epi32(v);
    const __m256 bb = _mm256_sub_ps(v, _mm256_cvtepi32_ps(iv));
    const __m256 g0 = _mm256_i32gather_ps(h, iv, 4), g1 = _mm256_i32gather_ps(h + 1, iv, 4);
    const __m256 val = _mm256_fmadd_ps(bb, _mm256_sub_ps(g1, g0), g0);
    _mm256_storeu_ps(out + k, _mm256_fmadd_ps(vw, val, _mm256_loadu_ps(out + k)));
    kf = _mm256_add_ps(kf, eight);
  }
  for (; k <= k1; ++k) {
    const float v = std::min(std::max(fvb + fdv * static_cast<float>(k), 0.0f), vmax);
    const std::int64_t iv = static_cast<std::int64_t>(v);
    const float bb = v - static_cast<float>(iv);
    out[k] += wt * (h[iv] + bb * (h[iv + 1] - h[iv]));
  }
}

bool have_avx2() {
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return ok;
}
#endif

std::atomic<bool> g_force_scalar{false};

}  // namespace

bool cpu_has_avx2() {
#ifdef CT4D_RECON_X86
  return have_avx2();
#else
  return false;
#endif
}

bool force_scalar_backprojection(bool on) { return g_force_scalar.exchange(on); }

void fdk_backproject_cpu(const ProjectionStack& q, Volume& vol) {
  const auto mats = index_matrices(q.geometry, vol);
  const std::int64_t nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  const std::int64_t nu = q.nu(), nv = q.nv(), P = q.count();
  const std::int64_t pu = nu + 2, pv = nv + 2;
  // Axial geometry (the third index axis is the rotation axis): along k only v moves, so
  // u, w and the horizontal interpolation weight are set once per column and view. A
  // row of columns (fixed j) is accumulated together so each view is read while cached.
  bool axial = true;
  for (const auto& m : mats) {
    const double wc = std::abs(m[8] * 0.5 * nx + m[9] * 0.5 * ny + m[10] * 0.5 * nz + m[11]);
    if (std::abs(m[2]) * nz > 1e-4 * wc || std::abs(m[10]) * nz > 1e-7 * wc) axial = false;
  }
  if (axial) {
    // Views transposed (v fastest, zero border): the walk along k reads two columns
    // sequentially.
    std::vector<float> tr(static_cast<std::size_t>(P * pu * pv), 0.f);
    parallel_for(P, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t p = b; p < e; ++p) {
        const float* src = q.view(p);
        float* dst = tr.data() + p * pu * pv;
        for (std::int64_t j = 0; j < nv; ++j)
          for (std::int64_t i = 0; i < nu; ++i) dst[(i + 1) * pv + j + 1] = src[j * nu + i];
      }
    });
#ifdef CT4D_RECON_X86
    const bool avx2 = have_avx2() && !g_force_scalar.load();
#endif
    parallel_for(ny, [&](std::int64_t b, std::int64_t e) {
      std::vector<float> acc(static_cast<std::size_t>(nx * nz)), hbuf(static_cast<std::size_t>(pv));
      for (std::int64_t j = b; j < e; ++j) {
        std::fill(acc.begin(), acc.end(), 0.f);
        const double dj = static_cast<double>(j);
        for (std::int64_t p = 0; p < P; ++p) {
          const auto& m = mats[p];
          const float* img = tr.data() + p * pu * pv;
          for (std::int64_t i = 0; i < nx; ++i) {
            const double di = static_cast<double>(i);
            const double w = m[8] * di + m[9] * dj + m[11];
            if (w <= 0) continue;
            const double iw = 1.0 / w;
            const double u = (m[0] * di + m[1] * dj + m[3]) * iw;
            if (!(u >= -1.0 && u < static_cast<double>(nu))) continue;
            const double vb = (m[4] * di + m[5] * dj + m[7]) * iw, dv = m[6] * iw;
            double lo = 0, hi = static_cast<double>(nz - 1);
            keep_nonneg(vb + 1.0, dv, lo, hi);
            keep_nonneg(static_cast<double>(nv) - vb, -dv, lo, hi);
            const std::int64_t k0 = static_cast<std::int64_t>(std::ceil(lo)), k1 = static_cast<std::int64_t>(std::floor(hi));
            if (k1 < k0) continue;
            const float cu = std::min(static_cast<float>(u + 1.0), static_cast<float>(nu) + 0.999f);
            const std::int64_t iu = static_cast<std::int64_t>(cu);
            const float a = cu - static_cast<float>(iu), wt = static_cast<float>(iw * iw);
            const float* c0 = img + iu * pv;
            const float* c1 = c0 + pv;
            const float fvb = static_cast<float>(vb + 1.0), fdv = static_cast<float>(dv);
            const float vmax = static_cast<float>(nv) + 0.999f;
            float* out = acc.data() + i * nz;
#ifdef CT4D_RECON_X86
            if (avx2) column_avx2(c0, c1, a, wt, fvb, fdv, vmax, out, k0, k1, hbuf.data());
            else column_scalar(c0, c1, a, wt, fvb, fdv, vmax, out, k0, k1);
#else
            column_scalar(c0, c1, a, wt, fvb, fdv, vmax, out, k0, k1);
#endif
          }
        }
        for (std::int64_t i = 0; i < nx; ++i)
          for (std::int64_t k = 0; k < nz; ++k) vol.data[static_cast<std::size_t>(i + nx * (j + ny * k))] += acc[i * nz + k];
      }
    });
    return;
  }
  // Views with a one-pixel zero border: bilinear reads need no bounds test.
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

void fdk_backproject_warped_cpu(const ProjectionStack& q, Volume& vol, const std::vector<int>& field_of_view,
                                const std::vector<const float*>& fields) {
  const auto mats = index_matrices(q.geometry, vol);
  const std::int64_t nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  const std::int64_t nu = q.nu(), nv = q.nv(), P = q.count();
  const std::int64_t pu = nu + 2, pv = nv + 2;
  // Views with a one-pixel zero border, as in the plain path.
  std::vector<float> pad(static_cast<std::size_t>(P * pu * pv), 0.f);
  parallel_for(P, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t p = b; p < e; ++p)
      for (std::int64_t j = 0; j < nv; ++j)
        std::copy_n(q.view(p) + j * nu, nu, pad.data() + (p * pv + j + 1) * pu + 1);
  });
  const float umax = static_cast<float>(nu) + 1.f, vmax = static_cast<float>(nv) + 1.f;
  parallel_for(
      ny * nz,
      [&](std::int64_t b, std::int64_t e) {
        std::vector<float> acc(static_cast<std::size_t>(nx));
        for (std::int64_t row = b; row < e; ++row) {
          const std::int64_t j = row % ny, k = row / ny;
          std::fill(acc.begin(), acc.end(), 0.f);
          for (std::int64_t p = 0; p < P; ++p) {
            const auto& m = mats[static_cast<std::size_t>(p)];
            const int fi = field_of_view[static_cast<std::size_t>(p)];
            const float* d = fi >= 0 ? fields[static_cast<std::size_t>(fi)] : nullptr;
            if (d) d += 3 * static_cast<std::size_t>(nx * row);
            const float* img = pad.data() + p * pu * pv;
            for (std::int64_t i = 0; i < nx; ++i) {
              double x = static_cast<double>(i), y = static_cast<double>(j), z = static_cast<double>(k);
              if (d) x += d[3 * i], y += d[3 * i + 1], z += d[3 * i + 2];
              const double w = m[8] * x + m[9] * y + m[10] * z + m[11];
              if (!(w > 1e-9)) continue;
              const double iw = 1.0 / w;
              const float u = static_cast<float>((m[0] * x + m[1] * y + m[2] * z + m[3]) * iw) + 1.0f;
              const float v = static_cast<float>((m[4] * x + m[5] * y + m[6] * z + m[7]) * iw) + 1.0f;
              if (!(u >= 0.f && u < umax && v >= 0.f && v < vmax)) continue;  // also rejects NaN
              const std::int64_t iu = std::min(static_cast<std::int64_t>(u), nu), iv = std::min(static_cast<std::int64_t>(v), nv);
              const float a = u - static_cast<float>(iu), bb = v - static_cast<float>(iv);
              const float* r0 = img + iv * pu + iu;
              const float* r1 = r0 + pu;
              const float val = (1 - bb) * (r0[0] + a * (r0[1] - r0[0])) + bb * (r1[0] + a * (r1[1] - r1[0]));
              acc[static_cast<std::size_t>(i)] += static_cast<float>(iw * iw) * val;
            }
          }
          float* out = vol.data.data() + row * nx;
          for (std::int64_t i = 0; i < nx; ++i) out[i] += acc[static_cast<std::size_t>(i)];
        }
      },
      1);
}

}  // namespace ct4d::recon::detail
