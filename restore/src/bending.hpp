#pragma once
/// @file bending.hpp
/// The bending penalty on the control grid, one definition for both engines (host and
/// device code). For each component and control point q: the pure second differences
/// (phi[q - e_a] - 2 phi[q] + phi[q + e_a]) / h_a (1 <= q_a <= n_a - 2, weight 1) and the
/// mixed ones (phi[q + e_a + e_b] - phi[q + e_a] - phi[q + e_b] + phi[q]) / sqrt(h_a h_b)
/// (q_a <= n_a - 2, q_b <= n_b - 2, a < b, weight 2). R = sum weight * difference^2 / N,
/// N the count of differences: the mean squared curvature times h^2, dimensionless.

#include <cmath>

#if defined(__CUDACC__)
#define CT4D_RESTORE_HD __host__ __device__
#else
#define CT4D_RESTORE_HD
#endif

namespace ct4d::restore::detail {

struct BendGrid {
  int n[3];
  float inv_h[3];       ///< 1 / h_mm per axis
  float inv_hab[3];     ///< 1 / sqrt(h_a h_b) for (0,1), (0,2), (1,2)
};

CT4D_RESTORE_HD inline long bend_index(const BendGrid& g, int x, int y, int z) {
  return x + static_cast<long>(g.n[0]) * (y + static_cast<long>(g.n[1]) * z);
}

/// Number of differences (all three components).
CT4D_RESTORE_HD inline double bend_count(const BendGrid& g) {
  double c = 0;
  for (int a = 0; a < 3; ++a) {
    double m = 1;
    for (int b = 0; b < 3; ++b) m *= b == a ? (g.n[b] > 2 ? g.n[b] - 2 : 0) : g.n[b];
    c += m;
  }
  const int pa[3] = {0, 0, 1}, pb[3] = {1, 2, 2};
  for (int t = 0; t < 3; ++t) {
    double m = 1;
    for (int b = 0; b < 3; ++b) m *= (b == pa[t] || b == pb[t]) ? (g.n[b] > 1 ? g.n[b] - 1 : 0) : g.n[b];
    c += m;
  }
  return 3 * c;
}

/// Sum of weight * difference^2 of the differences anchored at q (one component `phi`).
CT4D_RESTORE_HD inline double bend_energy_at(const BendGrid& g, const float* phi, int x, int y, int z) {
  const int q[3] = {x, y, z};
  const long c = bend_index(g, x, y, z);
  const long st[3] = {1, static_cast<long>(g.n[0]), static_cast<long>(g.n[0]) * g.n[1]};
  double e = 0;
  for (int a = 0; a < 3; ++a) {
    if (q[a] >= 1 && q[a] <= g.n[a] - 2) {
      const double d = (static_cast<double>(phi[c - st[a]]) - 2.0 * phi[c] + phi[c + st[a]]) * g.inv_h[a];
      e += d * d;
    }
  }
  const int pa[3] = {0, 0, 1}, pb[3] = {1, 2, 2};
  for (int t = 0; t < 3; ++t) {
    const int a = pa[t], b = pb[t];
    if (q[a] <= g.n[a] - 2 && q[b] <= g.n[b] - 2) {
      const double d = (static_cast<double>(phi[c + st[a] + st[b]]) - phi[c + st[a]] - phi[c + st[b]] + phi[c]) * g.inv_hab[t];
      e += 2.0 * d * d;
    }
  }
  return e;
}

/// d(sum over all differences of weight * difference^2) / d phi[p] (one component).
CT4D_RESTORE_HD inline double bend_gradient_at(const BendGrid& g, const float* phi, int x, int y, int z) {
  const int p[3] = {x, y, z};
  const long c = bend_index(g, x, y, z);
  const long st[3] = {1, static_cast<long>(g.n[0]), static_cast<long>(g.n[0]) * g.n[1]};
  double gr = 0;
  for (int a = 0; a < 3; ++a) {
    // Pure differences anchored at p - e_a, p, p + e_a; p's coefficient 1, -2, 1.
    for (int o = -1; o <= 1; ++o) {
      const int qa = p[a] + o;
      if (qa < 1 || qa > g.n[a] - 2) continue;
      const long q = c + o * st[a];
      const double d = (static_cast<double>(phi[q - st[a]]) - 2.0 * phi[q] + phi[q + st[a]]) * g.inv_h[a];
      gr += 2.0 * d * (o == 0 ? -2.0 : 1.0) * g.inv_h[a];
    }
  }
  const int pa[3] = {0, 0, 1}, pb[3] = {1, 2, 2};
  for (int t = 0; t < 3; ++t) {
    const int a = pa[t], b = pb[t];
    // Mixed differences anchored at p - oa e_a - ob e_b; p's coefficient (-1)^(oa + ob).
    for (int oa = 0; oa <= 1; ++oa)
      for (int ob = 0; ob <= 1; ++ob) {
        const int qa = p[a] - oa, qb = p[b] - ob;
        if (qa < 0 || qb < 0 || qa > g.n[a] - 2 || qb > g.n[b] - 2) continue;
        const long q = c - oa * st[a] - ob * st[b];
        const double d = (static_cast<double>(phi[q + st[a] + st[b]]) - phi[q + st[a]] - phi[q + st[b]] + phi[q]) * g.inv_hab[t];
        gr += 2.0 * 2.0 * d * ((oa + ob) % 2 ? -1.0 : 1.0) * g.inv_hab[t];
      }
  }
  return gr;
}

}  // namespace ct4d::restore::detail
