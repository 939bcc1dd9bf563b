#pragma once
/// @file pointwise.hpp
/// Per-voxel arithmetic shared by the CPU and CUDA engines (host and device code):
/// trilinear sampling with clamped borders, the prior's central-difference gradient, the
/// TV_eta terms and the mass-preserving warp's Jacobian.

#include "bending.hpp"

namespace ct4d::restore::detail {

struct Dims {
  int nx, ny, nz;
  float sx, sy, sz;  ///< spacing (mm)
};

CT4D_RESTORE_HD inline long vindex(const Dims& d, int i, int j, int k) {
  return i + static_cast<long>(d.nx) * (j + static_cast<long>(d.ny) * k);
}

CT4D_RESTORE_HD inline float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

/// The trilinear cell of continuous index (x, y, z), each clamped to [0, n - 1]: its
/// eight corners v[0], v[1] (+x), v[2] (+y), v[3] (+x +y), v[4..7] the same one plane up,
/// and the fractions a, b, c (an axis of one voxel has both corners at that voxel).
struct Cell {
  float v[8];
  float a, b, c;
};
CT4D_RESTORE_HD inline Cell cell_at(const float* v, const Dims& d, float x, float y, float z) {
  x = clampf(x, 0.f, static_cast<float>(d.nx - 1));
  y = clampf(y, 0.f, static_cast<float>(d.ny - 1));
  z = clampf(z, 0.f, static_cast<float>(d.nz - 1));
  int i = static_cast<int>(x), j = static_cast<int>(y), k = static_cast<int>(z);
  if (i > d.nx - 2) i = d.nx > 1 ? d.nx - 2 : 0;
  if (j > d.ny - 2) j = d.ny > 1 ? d.ny - 2 : 0;
  if (k > d.nz - 2) k = d.nz > 1 ? d.nz - 2 : 0;
  const int di = d.nx > 1 ? 1 : 0;
  const long sy = d.ny > 1 ? d.nx : 0, sz = d.nz > 1 ? static_cast<long>(d.nx) * d.ny : 0;
  const float* p = v + vindex(d, i, j, k);
  return Cell{{p[0], p[di], p[sy], p[sy + di], p[sz], p[sz + di], p[sz + sy], p[sz + sy + di]}, x - i, y - j, z - k};
}

/// Trilinear value of v at continuous index (x, y, z), each clamped to [0, n - 1] (the
/// border voxels extend outward: a body that goes on past the slab stays there).
CT4D_RESTORE_HD inline float sample(const float* v, const Dims& d, float x, float y, float z) {
  const Cell q = cell_at(v, d, x, y, z);
  const float a = q.a, b = q.b, c = q.c;
  const float c00 = q.v[0] + a * (q.v[1] - q.v[0]);
  const float c01 = q.v[2] + a * (q.v[3] - q.v[2]);
  const float c10 = q.v[4] + a * (q.v[5] - q.v[4]);
  const float c11 = q.v[6] + a * (q.v[7] - q.v[6]);
  const float c0 = c00 + b * (c01 - c00), c1 = c10 + b * (c11 - c10);
  return c0 + c * (c1 - c0);
}

/// True when the continuous index lies outside [0, n - 1] along axis a.
CT4D_RESTORE_HD inline bool clamped(const Dims& d, int a, float x) {
  const int n = a == 0 ? d.nx : (a == 1 ? d.ny : d.nz);
  return x < 0.f || x > static_cast<float>(n - 1);
}

/// d sample(v, x, y, z) / d(x, y, z) per mm (the exact derivative of the trilinear
/// interpolation; 0 along an axis where the position is clamped).
CT4D_RESTORE_HD inline void sample_derivative(const float* v, const Dims& d, float x, float y, float z, float g[3]) {
  const Cell q = cell_at(v, d, x, y, z);
  const float a = q.a, b = q.b, c = q.c;
  const float v000 = q.v[0], v100 = q.v[1], v010 = q.v[2], v110 = q.v[3];
  const float v001 = q.v[4], v101 = q.v[5], v011 = q.v[6], v111 = q.v[7];
  const float dx = (1 - b) * (1 - c) * (v100 - v000) + b * (1 - c) * (v110 - v010) + (1 - b) * c * (v101 - v001) + b * c * (v111 - v011);
  const float dy = (1 - a) * (1 - c) * (v010 - v000) + a * (1 - c) * (v110 - v100) + (1 - a) * c * (v011 - v001) + a * c * (v111 - v101);
  const float dz = (1 - a) * (1 - b) * (v001 - v000) + a * (1 - b) * (v101 - v100) + (1 - a) * b * (v011 - v010) + a * b * (v111 - v110);
  g[0] = clamped(d, 0, x) || d.nx < 2 ? 0.f : dx / d.sx;
  g[1] = clamped(d, 1, y) || d.ny < 2 ? 0.f : dy / d.sy;
  g[2] = clamped(d, 2, z) || d.nz < 2 ? 0.f : dz / d.sz;
}

/// The warp's derivative: d sample(v) / d(x, y, z) per mm, the exact derivative of the
/// trilinear interpolation except on a grid plane (a fractional index of 0 along an axis,
/// where every sample sits at D = 0), where the one-sided derivative is replaced by the
/// mean of the two sides (the central difference). Finite differences of the cost see
/// this derivative wherever a sample is off the grid planes.
CT4D_RESTORE_HD inline void warp_derivative(const float* v, const Dims& d, float x, float y, float z, float g[3]) {
  sample_derivative(v, d, x, y, z, g);
  const float p[3] = {x, y, z};
  const int n[3] = {d.nx, d.ny, d.nz};
  for (int a = 0; a < 3; ++a) {
    const float f = p[a] - floorf(p[a]);
    if (f != 0.f || p[a] < 1.f || p[a] > static_cast<float>(n[a] - 2)) continue;
    float q[3] = {x, y, z}, h[3];
    q[a] -= 0.5f;
    sample_derivative(v, d, q[0], q[1], q[2], h);
    g[a] = 0.5f * (g[a] + h[a]);
  }
}


/// Central difference of v along axis `a` at voxel (i, j, k), per mm (one-sided at the
/// border).
CT4D_RESTORE_HD inline float central_difference(const float* v, const Dims& d, int i, int j, int k, int a) {
  const int n = a == 0 ? d.nx : (a == 1 ? d.ny : d.nz);
  const int q = a == 0 ? i : (a == 1 ? j : k);
  const float s = a == 0 ? d.sx : (a == 1 ? d.sy : d.sz);
  if (n < 2) return 0.f;
  const long st = a == 0 ? 1 : (a == 1 ? static_cast<long>(d.nx) : static_cast<long>(d.nx) * d.ny);
  const long c = vindex(d, i, j, k);
  const int lo = q > 0 ? 1 : 0, hi = q < n - 1 ? 1 : 0;
  return (v[c + hi * st] - v[c - lo * st]) / (static_cast<float>(lo + hi) * s);
}

/// The deformation's gradient at voxel (i, j, k): A[3m + n] = delta_mn + dD_m/dx_n, D
/// the displacement (mm along the index axes, planar), its derivatives by
/// central_difference.
CT4D_RESTORE_HD inline void deformation_gradient(const float* D0, const float* D1, const float* D2, const Dims& d, int i,
                                                 int j, int k, float A[9]) {
  const float* D[3] = {D0, D1, D2};
  for (int m = 0; m < 3; ++m)
    for (int n = 0; n < 3; ++n) A[3 * m + n] = (m == n ? 1.f : 0.f) + central_difference(D[m], d, i, j, k, n);
}

/// Cofactors of a 3 x 3 matrix: C[3m + n] = d det(A) / d A[3m + n]; returns det(A).
CT4D_RESTORE_HD inline float cofactors3(const float A[9], float C[9]) {
  C[0] = A[4] * A[8] - A[5] * A[7];
  C[1] = A[5] * A[6] - A[3] * A[8];
  C[2] = A[3] * A[7] - A[4] * A[6];
  C[3] = A[2] * A[7] - A[1] * A[8];
  C[4] = A[0] * A[8] - A[2] * A[6];
  C[5] = A[1] * A[6] - A[0] * A[7];
  C[6] = A[1] * A[5] - A[2] * A[4];
  C[7] = A[2] * A[3] - A[0] * A[5];
  C[8] = A[0] * A[4] - A[1] * A[3];
  return A[0] * C[0] + A[1] * C[1] + A[2] * C[2];
}

/// The Jacobian determinant of x -> x + D(x) at voxel (i, j, k).
CT4D_RESTORE_HD inline float jacobian(const float* D0, const float* D1, const float* D2, const Dims& d, int i, int j, int k) {
  float A[9], C[9];
  deformation_gradient(D0, D1, D2, d, i, j, k, A);
  return cofactors3(A, C);
}

/// The distance (mm) central_difference divides by at index r of an axis of N voxels.
CT4D_RESTORE_HD inline float difference_span(int r, int N, float h) {
  return static_cast<float>((r > 0 ? 1 : 0) + (r < N - 1 ? 1 : 0)) * h;
}

/// The mass-preserving warp's second part of the gradient: with f = (f0 o phi) J and s =
/// dE/df (f0 o phi) per voxel, dE/dD_m at voxel (i, j, k) through J, i.e. sum over n of
/// the transpose of central_difference along n applied to s C_mn (C the cofactors of the
/// deformation gradient at each voxel), into out[m].
CT4D_RESTORE_HD inline void jacobian_gradient(const float* s, const float* D0, const float* D1, const float* D2, const Dims& d,
                                              int i, int j, int k, float out[3]) {
  out[0] = out[1] = out[2] = 0.f;
  const int q[3] = {i, j, k};
  const int nn[3] = {d.nx, d.ny, d.nz};
  const float sp[3] = {d.sx, d.sy, d.sz};
  for (int n = 0; n < 3; ++n) {
    const int N = nn[n], t = q[n];
    if (N < 2) continue;
    // central_difference along n at index r: (v[r + hi] - v[r - lo]) / ((lo + hi) h),
    // lo = r > 0, hi = r < N - 1. Voxel t enters it as v[r + hi] (weight +) for r = t - 1
    // and for r = t = N - 1, and as v[r - lo] (weight -) for r = t + 1 and r = t = 0.
    int rs[4], nr = 0;
    float ws[4];
    if (t >= 1) rs[nr] = t - 1, ws[nr++] = 1.f / difference_span(t - 1, N, sp[n]);
    if (t == N - 1) rs[nr] = t, ws[nr++] = 1.f / difference_span(t, N, sp[n]);
    if (t + 1 <= N - 1) rs[nr] = t + 1, ws[nr++] = -1.f / difference_span(t + 1, N, sp[n]);
    if (t == 0) rs[nr] = t, ws[nr++] = -1.f / difference_span(t, N, sp[n]);
    for (int r = 0; r < nr; ++r) {
      int p[3] = {i, j, k};
      p[n] = rs[r];
      float A[9], C[9];
      deformation_gradient(D0, D1, D2, d, p[0], p[1], p[2], A);
      cofactors3(A, C);
      const float w = ws[r] * s[vindex(d, p[0], p[1], p[2])];
      for (int m = 0; m < 3; ++m) out[m] += w * C[3 * m + n];
    }
  }
}

/// The forward differences at (i, j, k), per mm (0 past the last voxel); inv: the
/// reciprocal spacings.
CT4D_RESTORE_HD inline void forward_differences(const float* f, const Dims& d, int i, int j, int k, const float inv[3], float g[3]) {
  const long c = vindex(d, i, j, k);
  const float v = f[c];
  g[0] = i + 1 < d.nx ? (f[c + 1] - v) * inv[0] : 0.f;
  g[1] = j + 1 < d.ny ? (f[c + d.nx] - v) * inv[1] : 0.f;
  g[2] = k + 1 < d.nz ? (f[c + static_cast<long>(d.nx) * d.ny] - v) * inv[2] : 0.f;
}

/// TV_eta term at a voxel: sqrt(|forward differences|^2 + eta).
CT4D_RESTORE_HD inline float tv_term(const float* f, const Dims& d, int i, int j, int k, float eta) {
  const float inv[3] = {1.f / d.sx, 1.f / d.sy, 1.f / d.sz};
  float g[3];
  forward_differences(f, d, i, j, k, inv, g);
  return sqrtf(g[0] * g[0] + g[1] * g[1] + g[2] * g[2] + eta);
}

/// d(sum TV_eta) / d f at voxel (i, j, k): its own term and the terms of its three
/// lower neighbours. Seven divisions a voxel (three reciprocal spacings, one reciprocal
/// a term), not eighteen: the TV gradient's cost on the card is its divisions.
CT4D_RESTORE_HD inline float tv_gradient(const float* f, const Dims& d, int i, int j, int k, float eta) {
  const float inv[3] = {1.f / d.sx, 1.f / d.sy, 1.f / d.sz};
  float g[3];
  forward_differences(f, d, i, j, k, inv, g);
  float out = 0.f;
  {  // g[a] is 0 where the voxel is the last along a
    const float r = 1.f / sqrtf(g[0] * g[0] + g[1] * g[1] + g[2] * g[2] + eta);
    out -= (g[0] * inv[0] + g[1] * inv[1] + g[2] * inv[2]) * r;
  }
  const int lo[3][3] = {{i - 1, j, k}, {i, j - 1, k}, {i, j, k - 1}};
  for (int a = 0; a < 3; ++a) {
    const int ii = lo[a][0], jj = lo[a][1], kk = lo[a][2];
    if (ii < 0 || jj < 0 || kk < 0) continue;
    float h[3];
    forward_differences(f, d, ii, jj, kk, inv, h);
    out += h[a] * inv[a] / sqrtf(h[0] * h[0] + h[1] * h[1] + h[2] * h[2] + eta);
  }
  return out;
}

}  // namespace ct4d::restore::detail
