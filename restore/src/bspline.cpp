#include "bspline.hpp"

#include <algorithm>
#include <cmath>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"

namespace ct4d::restore::detail {

AxisBasis axis_basis(std::int64_t n_vox, double origin, double h, int n_ctrl) {
  AxisBasis b;
  b.base.resize(static_cast<std::size_t>(n_vox));
  b.w.resize(static_cast<std::size_t>(4 * n_vox));
  b.lo.assign(static_cast<std::size_t>(n_ctrl), 0);
  b.hi.assign(static_cast<std::size_t>(n_ctrl), 0);
  for (std::int64_t i = 0; i < n_vox; ++i) {
    const double s = (static_cast<double>(i) - origin) / h + 1.0;
    const double m = std::floor(s);
    const double u = s - m;
    const int base = static_cast<int>(m) - 1;
    if (base < 0 || base + 3 >= n_ctrl)
      throw InvalidArgument("restore: voxel " + std::to_string(i) + " lies outside the control grid of " + std::to_string(n_ctrl) +
                            " points");
    b.base[static_cast<std::size_t>(i)] = base;
    double wd[4];
    cubic_weights(u, wd);
    float* w = &b.w[static_cast<std::size_t>(4 * i)];
    for (int t = 0; t < 4; ++t) w[t] = static_cast<float>(wd[t]);
  }
  // base is non-decreasing in i: each control's voxels are one run.
  for (int q = 0; q < n_ctrl; ++q) {
    std::int64_t lo = n_vox, hi = 0;
    for (std::int64_t i = 0; i < n_vox; ++i) {
      const int bq = b.base[static_cast<std::size_t>(i)];
      if (bq <= q && q <= bq + 3) {
        lo = std::min(lo, i);
        hi = std::max(hi, i + 1);
      }
    }
    b.lo[static_cast<std::size_t>(q)] = static_cast<int>(lo < hi ? lo : 0);
    b.hi[static_cast<std::size_t>(q)] = static_cast<int>(lo < hi ? hi : 0);
  }
  return b;
}

Vec3 bspline_eval_at(const ControlGrid& g, const float* phi, const Vec3& c) {
  int m[3];
  double w[3][4];
  for (int a = 0; a < 3; ++a) {
    const double sa = (c[a] - g.origin[a]) / g.h[a] + 1, fl = std::floor(sa);
    m[a] = static_cast<int>(fl);
    cubic_weights(sa - fl, w[a]);
  }
  const std::size_t np = g.points();
  Vec3 d{0, 0, 0};
  for (int k = 0; k < 4; ++k)
    for (int j = 0; j < 4; ++j)
      for (int i = 0; i < 4; ++i) {
        const int qi = m[0] - 1 + i, qj = m[1] - 1 + j, qk = m[2] - 1 + k;
        if (qi < 0 || qj < 0 || qk < 0 || qi >= g.n[0] || qj >= g.n[1] || qk >= g.n[2]) continue;
        const double wt = w[0][i] * w[1][j] * w[2][k];
        const std::size_t q = static_cast<std::size_t>(qi) + static_cast<std::size_t>(g.n[0]) * (qj + static_cast<std::size_t>(g.n[1]) * qk);
        for (int a = 0; a < 3; ++a) d[a] += wt * phi[a * np + q];
      }
  return d;
}

int control_count(std::int64_t n_vox, double spacing_mm, double h_mm) {
  const double h = h_mm / spacing_mm;
  return static_cast<int>(std::floor(static_cast<double>(n_vox - 1) / h + 1e-9)) + 4;
}

ControlGrid make_control_grid(const Volume& grid, double h_mm, const Vec3& origin, const std::array<int, 3>& n) {
  ControlGrid g;
  g.vox = grid.size;
  g.n = n;
  g.origin = origin;
  for (int a = 0; a < 3; ++a) {
    g.h_mm[a] = h_mm;
    g.h[a] = h_mm / grid.spacing_mm[a];
    g.axis[a] = axis_basis(grid.size[a], origin[a], g.h[a], n[a]);
  }
  return g;
}

void bspline_eval_cpu(const ControlGrid& g, const float* phi, float* const out[3]) {
  const std::int64_t nx = g.vox[0], ny = g.vox[1], nz = g.vox[2];
  const int cx = g.n[0], cy = g.n[1], cz = g.n[2];
  const std::size_t np = g.points();
  const auto& X = g.axis[0];
  const auto& Y = g.axis[1];
  const auto& Z = g.axis[2];
  for (int c = 0; c < 3; ++c) {
    const float* p = phi + c * np;
    // x: A[i, qy, qz]
    std::vector<float> A(static_cast<std::size_t>(nx) * cy * cz);
    parallel_for(static_cast<std::int64_t>(cy) * cz, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t r = b; r < e; ++r) {
        const float* row = p + r * cx;
        float* o = A.data() + r * nx;
        for (std::int64_t i = 0; i < nx; ++i) {
          const float* w = &X.w[static_cast<std::size_t>(4 * i)];
          const float* q = row + X.base[static_cast<std::size_t>(i)];
          o[i] = w[0] * q[0] + w[1] * q[1] + w[2] * q[2] + w[3] * q[3];
        }
      }
    });
    // y: Bq[i, j, qz]
    std::vector<float> Bq(static_cast<std::size_t>(nx) * ny * cz);
    parallel_for(static_cast<std::int64_t>(cz) * ny, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t t = b; t < e; ++t) {
        const std::int64_t qz = t / ny, j = t % ny;
        const float* w = &Y.w[static_cast<std::size_t>(4 * j)];
        const int by = Y.base[static_cast<std::size_t>(j)];
        float* o = Bq.data() + (qz * ny + j) * nx;
        const float* a0 = A.data() + (qz * cy + by) * nx;
        for (std::int64_t i = 0; i < nx; ++i)
          o[i] = w[0] * a0[i] + w[1] * a0[i + nx] + w[2] * a0[i + 2 * nx] + w[3] * a0[i + 3 * nx];
      }
    });
    // z: out[i, j, k]
    const std::int64_t plane = nx * ny;
    parallel_for(nz, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t k = b; k < e; ++k) {
        const float* w = &Z.w[static_cast<std::size_t>(4 * k)];
        const int bz = Z.base[static_cast<std::size_t>(k)];
        float* o = out[c] + k * plane;
        const float* b0 = Bq.data() + bz * plane;
        for (std::int64_t q = 0; q < plane; ++q)
          o[q] = w[0] * b0[q] + w[1] * b0[q + plane] + w[2] * b0[q + 2 * plane] + w[3] * b0[q + 3 * plane];
      }
    });
  }
}

void bspline_adjoint_cpu(const ControlGrid& g, const float* const G[3], float* grad) {
  const std::int64_t nx = g.vox[0], ny = g.vox[1];
  const int cx = g.n[0], cy = g.n[1], cz = g.n[2];
  const std::size_t np = g.points();
  const auto& X = g.axis[0];
  const auto& Y = g.axis[1];
  const auto& Z = g.axis[2];
  const std::int64_t plane = nx * ny;
  for (int c = 0; c < 3; ++c) {
    // z: Bq[qz][i, j] = sum_k wz(k, qz) G[i, j, k]  (double sums: many terms)
    std::vector<float> Bq(static_cast<std::size_t>(plane) * cz);
    parallel_for(cz, [&](std::int64_t b, std::int64_t e) {
      std::vector<double> acc(static_cast<std::size_t>(plane));
      for (std::int64_t qz = b; qz < e; ++qz) {
        std::fill(acc.begin(), acc.end(), 0.0);
        for (int k = Z.lo[static_cast<std::size_t>(qz)]; k < Z.hi[static_cast<std::size_t>(qz)]; ++k) {
          const float w = Z.w[static_cast<std::size_t>(4 * k + (qz - Z.base[static_cast<std::size_t>(k)]))];
          const float* src = G[c] + k * plane;
          for (std::int64_t q = 0; q < plane; ++q) acc[static_cast<std::size_t>(q)] += w * src[q];
        }
        float* o = Bq.data() + qz * plane;
        for (std::int64_t q = 0; q < plane; ++q) o[q] = static_cast<float>(acc[static_cast<std::size_t>(q)]);
      }
    });
    // y: A[qz][qy][i] = sum_j wy(j, qy) Bq[qz][j][i]
    std::vector<float> A(static_cast<std::size_t>(nx) * cy * cz);
    parallel_for(static_cast<std::int64_t>(cz) * cy, [&](std::int64_t b, std::int64_t e) {
      std::vector<double> acc(static_cast<std::size_t>(nx));
      for (std::int64_t t = b; t < e; ++t) {
        const std::int64_t qz = t / cy, qy = t % cy;
        std::fill(acc.begin(), acc.end(), 0.0);
        for (int j = Y.lo[static_cast<std::size_t>(qy)]; j < Y.hi[static_cast<std::size_t>(qy)]; ++j) {
          const float w = Y.w[static_cast<std::size_t>(4 * j + (qy - Y.base[static_cast<std::size_t>(j)]))];
          const float* src = Bq.data() + qz * plane + j * nx;
          for (std::int64_t i = 0; i < nx; ++i) acc[static_cast<std::size_t>(i)] += w * src[i];
        }
        float* o = A.data() + t * nx;
        for (std::int64_t i = 0; i < nx; ++i) o[i] = static_cast<float>(acc[static_cast<std::size_t>(i)]);
      }
    });
    // x: grad[qz][qy][qx] = sum_i wx(i, qx) A[qz][qy][i]
    float* out = grad + c * np;
    parallel_for(static_cast<std::int64_t>(cz) * cy, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t t = b; t < e; ++t) {
        const float* src = A.data() + t * nx;
        for (int qx = 0; qx < cx; ++qx) {
          double s = 0;
          for (int i = X.lo[static_cast<std::size_t>(qx)]; i < X.hi[static_cast<std::size_t>(qx)]; ++i)
            s += static_cast<double>(X.w[static_cast<std::size_t>(4 * i + (qx - X.base[static_cast<std::size_t>(i)]))]) * src[i];
          out[t * cx + qx] = static_cast<float>(s);
        }
      }
    });
  }
}

namespace {

/// Subdivides along one axis: `in` has n_in controls along the axis (stride `stride`,
/// `count` lines, each line at offsets given by line_offset), `out` n_out.
std::vector<float> refine_axis(const std::vector<float>& in, const std::array<int, 3>& n_in, int axis, int n_out) {
  std::array<int, 3> no = n_in;
  no[axis] = n_out;
  std::vector<float> out(static_cast<std::size_t>(no[0]) * no[1] * no[2] * 3);
  const std::size_t pin = static_cast<std::size_t>(n_in[0]) * n_in[1] * n_in[2];
  const std::size_t pout = static_cast<std::size_t>(no[0]) * no[1] * no[2];
  const int nc = n_in[axis];
  for (int c = 0; c < 3; ++c)
    for (int z = 0; z < no[2]; ++z)
      for (int y = 0; y < no[1]; ++y)
        for (int x = 0; x < no[0]; ++x) {
          const int idx[3] = {x, y, z};
          const int p = idx[axis];
          auto at = [&](int q) {
            q = std::clamp(q, 0, nc - 1);
            int ii[3] = {x, y, z};
            ii[axis] = q;
            return static_cast<double>(in[c * pin + static_cast<std::size_t>(ii[0]) +
                                          static_cast<std::size_t>(n_in[0]) * (ii[1] + static_cast<std::size_t>(n_in[1]) * ii[2])]);
          };
          double v;
          if (p % 2 == 1) {
            const int q = (p + 1) / 2;
            v = (at(q - 1) + 6 * at(q) + at(q + 1)) / 8.0;
          } else {
            const int q = p / 2;
            v = (at(q) + at(q + 1)) / 2.0;
          }
          out[c * pout + static_cast<std::size_t>(x) + static_cast<std::size_t>(no[0]) * (y + static_cast<std::size_t>(no[1]) * z)] =
              static_cast<float>(v);
        }
  return out;
}

}  // namespace

std::vector<float> refine(const std::array<int, 3>& n_coarse, const std::vector<float>& phi, const std::array<int, 3>& n_fine) {
  std::vector<float> cur = phi;
  std::array<int, 3> n = n_coarse;
  for (int a = 0; a < 3; ++a) {
    cur = refine_axis(cur, n, a, n_fine[a]);
    n[a] = n_fine[a];
  }
  return cur;
}

}  // namespace ct4d::restore::detail
