#include "project_split.hpp"

#include <algorithm>
#include <limits>
#include <sstream>

#include "ct4d/core/errors.hpp"

namespace ct4d::recon::detail {

ProjectorPlan plan_projector(std::uint64_t limit, std::int64_t nx, std::int64_t ny, std::int64_t nz,
                             std::int64_t pixels_per_view, std::int64_t views, const char* what) {
  const std::uint64_t plane = static_cast<std::uint64_t>(nx) * static_cast<std::uint64_t>(ny) * 4;
  const std::uint64_t view = static_cast<std::uint64_t>(pixels_per_view) * 4;
  const std::uint64_t P = static_cast<std::uint64_t>(std::max<std::int64_t>(views, 1));
  const std::uint64_t whole = plane * static_cast<std::uint64_t>(nz) + kProjectorReserveBytes;
  ProjectorPlan p;
  p.limit = limit;
  if (whole + view <= limit) {
    p.planes = nz;
    const std::uint64_t b = (limit - whole) / std::max<std::uint64_t>(view, 1);
    p.batch = static_cast<std::int64_t>(std::min<std::uint64_t>({b, static_cast<std::uint64_t>(kProjectorViewsPerLaunch), P}));
  } else {
    const std::uint64_t least = kProjectorReserveBytes + 2 * plane + view;
    if (least > limit)
      throw DeviceOutOfMemory(std::string(what) + ": two planes of the volume plus one view", least, limit);
    const std::uint64_t avail = limit - kProjectorReserveBytes;
    const std::uint64_t want = static_cast<std::uint64_t>(std::min<std::int64_t>(kProjectorSlabPlanes, nz)) + 1;
    // All views resident is best (the volume then goes up once in forward, the views
    // once in back); halve the batch until a useful slab fits beside it.
    std::uint64_t b = P;
    while (b > 1 && (b * view > avail || (avail - b * view) / plane < want)) b = std::max<std::uint64_t>(1, b / 2);
    // Owned planes: what fits less the halo (>= 1, since two planes and a view fit);
    // fewer than nz, since the whole volume and a view do not fit.
    const std::uint64_t held = (avail - b * view) / plane;
    p.planes = std::min<std::int64_t>(static_cast<std::int64_t>(held) - 1, nz);
    p.batch = static_cast<std::int64_t>(b);
  }
  p.slabs = static_cast<int>((nz + p.planes - 1) / p.planes);
  p.batches = static_cast<int>((static_cast<std::int64_t>(P) + p.batch - 1) / p.batch);
  return p;
}

std::string describe(const ProjectorPlan& p) {
  if (p.slabs == 1 && p.batches == 1) return {};
  std::ostringstream os;
  os << "GPU memory (" << (p.limit >> 20) << " MiB usable): volume in " << p.slabs << " slab(s) of up to " << p.planes
     << " planes, views in " << p.batches << " batch(es) of up to " << p.batch << "; ";
  return os.str();
}

SlabBounds slab_bounds(const ProjectorPlan& p, int slab, std::int64_t nz) {
  const std::int64_t k0 = static_cast<std::int64_t>(slab) * p.planes, k1 = std::min(nz, k0 + p.planes);
  constexpr float inf = std::numeric_limits<float>::infinity();
  SlabBounds b;
  b.lo = slab == 0 ? -inf : static_cast<float>(k0);
  b.hi = k1 >= nz ? inf : static_cast<float>(k1);
  b.k0 = static_cast<int>(k0);
  // The halo plane k1 where it exists; the last slab reads none past nz - 1.
  b.planes_held = static_cast<int>(std::min(nz, k1 + (p.slabs > 1 ? 1 : 0)) - k0);
  return b;
}

}  // namespace ct4d::recon::detail
