#pragma once
// The GPU FDK's decisions in plain C++ (tested on the CPU): which backprojection
// kernel the geometry allows, and how the volume and the views are split to fit the
// card's memory. fdk_cuda.cu only carries them out.
#include <array>
#include <cstdint>
#include <functional>
#include <vector>

#include "ct4d/core/volume.hpp"

namespace ct4d::recon::detail {

/// True when the view is axial: its detector row and depth do not depend on (i, j)
/// through the third axis beyond rounding (the packed kernels step v along the planes
/// linearly).
bool axial_view(const std::array<double, 12>& index_matrix, const Volume& vol);

/// True when the packed-view kernel applies: axial geometry, views k and k + P/2 a half
/// turn apart with equal parameters, a grid symmetric under that half turn. Only an
/// exactly equally spaced full turn passes; clinical angles and phase bins do not.
bool packable(const std::vector<std::array<double, 12>>& index_matrices, const Volume& vol);

/// Quad views: +1 or -1 when views k + cP/4 (c = 1, 2, 3) see R^c(x) where view k sees
/// x, R the quarter turn (i, j) -> (n-1-j, i) (+1) or (j, n-1-i) (-1) of a square grid
/// with an even side; 0 when no such turn exists (then only pairs, or nothing, apply).
int quad_direction(const std::vector<std::array<double, 12>>& index_matrices, const Volume& vol);

/// How the GPU FDK runs on `limit` bytes of device memory.
struct FdkMemoryPlan {
  bool packed = false;       ///< views resident in packed texels, one slab
  int batch = 0;             ///< views per batch (0 when packed: every view is resident)
  std::int64_t planes = 0;   ///< planes per slab
  int slabs = 1, batches = 1;
};

/// The plan for P views onto nz planes of `plane_bytes` each. `packable_geometry`: the
/// geometry allows packed views, which need `packed_bytes` beside the whole volume.
/// `batch_bytes(b)`: device bytes for a batch of b views. `views_per_batch` > 0 caps the
/// batch (and rules out packing). Prefers one slab with the largest batch (halving the
/// batch until the volume fits), then slabs of a multiple of `plane_step` planes; throws
/// DeviceOutOfMemory when not even plane_step planes and one view fit.
FdkMemoryPlan plan_fdk_memory(std::int64_t P, std::int64_t nz, std::uint64_t plane_bytes, std::uint64_t limit,
                              bool packable_geometry, std::uint64_t packed_bytes,
                              const std::function<std::uint64_t(int)>& batch_bytes, int views_per_batch, int plane_step,
                              int max_batch);

}  // namespace ct4d::recon::detail
