#include "fdk_plan.hpp"

#include <algorithm>
#include <cmath>

#include "ct4d/core/errors.hpp"

namespace ct4d::recon::detail {

namespace {

/// A map of the grid's index plane onto itself: (i, j) -> (ai i + bi j + ci, aj i + bj j + cj).
struct GridMap {
  double ai, bi, ci, aj, bj, cj;
};

/// True when view b (index matrix rows) sees voxel map(x) at the detector point and
/// depth where view a sees x, for every voxel x.
bool sees_mapped(const std::array<double, 12>& a, const std::array<double, 12>& b, const GridMap& g, const Volume& vol) {
  const double span = static_cast<double>(vol.size[0] + vol.size[1] + vol.size[2] - 1);
  for (int r = 0; r < 3; ++r) {
    const double* x = &b[4 * r];
    const double sc = std::abs(a[4 * r]) + std::abs(a[4 * r + 1]) + std::abs(a[4 * r + 2]) + 1e-300;
    const double tol = 1e-7 * sc * span;
    if (std::abs(x[0] * g.ai + x[1] * g.aj - a[4 * r]) > tol || std::abs(x[0] * g.bi + x[1] * g.bj - a[4 * r + 1]) > tol ||
        std::abs(x[2] - a[4 * r + 2]) > tol || std::abs(x[0] * g.ci + x[1] * g.cj + x[3] - a[4 * r + 3]) > tol)
      return false;
  }
  return true;
}

}  // namespace

bool axial_view(const std::array<double, 12>& a, const Volume& vol) {
  const double nx1 = static_cast<double>(vol.size[0] - 1), ny1 = static_cast<double>(vol.size[1] - 1);
  const double nz = static_cast<double>(vol.size[2]);
  const double wc = std::abs(a[8] * 0.5 * nx1 + a[9] * 0.5 * ny1 + a[10] * 0.5 * nz + a[11]);
  return std::abs(a[2]) * nz <= 1e-4 * wc && std::abs(a[10]) * nz <= 1e-7 * wc;
}

bool packable(const std::vector<std::array<double, 12>>& m, const Volume& vol) {
  const std::size_t P = m.size();
  if (P < 2 || P % 2 || vol.size[1] % 2) return false;
  const double nx1 = static_cast<double>(vol.size[0] - 1), ny1 = static_cast<double>(vol.size[1] - 1);
  const GridMap half{-1, 0, nx1, 0, -1, ny1};
  for (std::size_t k = 0; k < P / 2; ++k)
    if (!sees_mapped(m[k], m[k + P / 2], half, vol) || !axial_view(m[k], vol)) return false;
  return true;
}

int quad_direction(const std::vector<std::array<double, 12>>& m, const Volume& vol) {
  const std::size_t P = m.size();
  if (P < 4 || P % 4 || vol.size[0] != vol.size[1] || vol.size[0] % 2) return 0;
  const double n1 = static_cast<double>(vol.size[0] - 1);
  const GridMap plus{0, -1, n1, 1, 0, 0}, minus{0, 1, 0, -1, 0, n1}, half{-1, 0, n1, 0, -1, n1};
  for (int dir : {1, -1}) {
    const GridMap& r1 = dir > 0 ? plus : minus;
    const GridMap& r3 = dir > 0 ? minus : plus;
    bool ok = true;
    for (std::size_t k = 0; ok && k < P / 4; ++k)
      ok = axial_view(m[k], vol) && sees_mapped(m[k], m[k + P / 4], r1, vol) && sees_mapped(m[k], m[k + P / 2], half, vol) &&
           sees_mapped(m[k], m[k + 3 * P / 4], r3, vol);
    if (ok) return dir;
  }
  return 0;
}

FdkMemoryPlan plan_fdk_memory(std::int64_t P, std::int64_t nz, std::uint64_t plane, std::uint64_t limit,
                              bool packable_geometry, std::uint64_t packed_bytes,
                              const std::function<std::uint64_t(int)>& batch_bytes, int views_per_batch, int plane_step,
                              int max_batch) {
  FdkMemoryPlan pl;
  pl.planes = nz;
  if (packable_geometry && views_per_batch == 0 && packed_bytes + static_cast<std::uint64_t>(nz) * plane < limit) {
    pl.packed = true;
    return pl;
  }
  int batch = static_cast<int>(views_per_batch > 0 ? std::min<std::int64_t>(views_per_batch, P) : P);
  batch = std::max(1, std::min(batch, max_batch));
  auto fit = [&](int b) -> std::int64_t {
    const std::uint64_t need = batch_bytes(b);
    return need < limit ? static_cast<std::int64_t>((limit - need) / plane) : 0;
  };
  int chosen = 0;
  for (int b = batch;; b = std::max(1, b / 2)) {
    if (fit(b) >= nz) {
      chosen = b;
      pl.planes = nz;
      break;
    }
    if (b == 1) break;
  }
  if (!chosen)
    for (int b = batch;; b = std::max(1, b / 2)) {
      if (fit(b) >= plane_step) {
        chosen = b;
        pl.planes = fit(b) / plane_step * plane_step;
        break;
      }
      if (b == 1) break;
    }
  if (!chosen)
    throw DeviceOutOfMemory("fdk: " + std::to_string(plane_step) + " planes of the volume plus one view",
                            batch_bytes(1) + plane * static_cast<std::uint64_t>(plane_step), limit);
  pl.batch = chosen;
  pl.slabs = static_cast<int>((nz + pl.planes - 1) / pl.planes);
  pl.batches = static_cast<int>((P + chosen - 1) / chosen);
  return pl;
}

}  // namespace ct4d::recon::detail
