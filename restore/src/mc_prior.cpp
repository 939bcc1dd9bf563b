// The motion-compensated prior: every phase image brought back to the prior's state
// through the inverse of its restored field, and averaged.
#include <cmath>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/restore.hpp"
#include "pointwise.hpp"

namespace ct4d::restore {

Volume motion_compensated_prior(const std::vector<const Volume*>& phases, const std::vector<const std::vector<float>*>& fields,
                                const std::vector<double>& weights, int inverse_iterations) {
  if (phases.empty() || phases.size() != fields.size() || phases.size() != weights.size())
    throw InvalidArgument("motion-compensated prior: one field and one weight per phase image are needed");
  if (inverse_iterations < 1 || inverse_iterations > 50)
    throw InvalidArgument("motion-compensated prior: inverse_iterations must be 1..50");
  const Volume& g = *phases.front();
  double wsum = 0;
  for (std::size_t k = 0; k < phases.size(); ++k) {
    if (!phases[k]->same_grid(g)) throw InvalidArgument("motion-compensated prior: phase " + std::to_string(k) + " is on another grid");
    if (fields[k]->size() != 3 * g.voxel_count())
      throw InvalidArgument("motion-compensated prior: the field of phase " + std::to_string(k) + " is not on the phases' grid");
    if (!(weights[k] >= 0) || !std::isfinite(weights[k]))
      throw InvalidArgument("motion-compensated prior: weight " + std::to_string(weights[k]) + " of phase " + std::to_string(k));
    wsum += weights[k];
  }
  if (!(wsum > 0)) throw InvalidArgument("motion-compensated prior: the weights sum to 0");
  const detail::Dims d{static_cast<int>(g.size[0]), static_cast<int>(g.size[1]), static_cast<int>(g.size[2]),
                       static_cast<float>(g.spacing_mm[0]), static_cast<float>(g.spacing_mm[1]), static_cast<float>(g.spacing_mm[2])};
  // Fields are patient LPS mm; their components along the index axes are M^T D.
  const Mat3& M = g.direction;
  Volume out = g;
  std::fill(out.data.begin(), out.data.end(), 0.f);
  std::vector<float> comp[3];
  for (auto& c : comp) c.resize(g.voxel_count());
  for (std::size_t k = 0; k < phases.size(); ++k) {
    if (weights[k] == 0) continue;
    const std::vector<float>& D = *fields[k];
    for (std::size_t q = 0; q < g.voxel_count(); ++q)
      for (int a = 0; a < 3; ++a)
        comp[a][q] = static_cast<float>((M[a] * D[3 * q] + M[3 + a] * D[3 * q + 1] + M[6 + a] * D[3 * q + 2]) / g.spacing_mm[a]);
    const float w = static_cast<float>(weights[k] / wsum);
    const float* img = phases[k]->data.data();
    parallel_for(g.size[2], [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t kk = b; kk < e; ++kk)
        for (int j = 0; j < d.ny; ++j)
          for (int i = 0; i < d.nx; ++i) {
            // The phase point x with x + D(x) = the prior voxel, by fixed-point iteration
            // (a contraction wherever the field's gradient stays below 1).
            float x = static_cast<float>(i), y = static_cast<float>(j), z = static_cast<float>(kk);
            for (int it = 0; it < inverse_iterations; ++it) {
              const float dx = detail::sample(comp[0].data(), d, x, y, z), dy = detail::sample(comp[1].data(), d, x, y, z),
                          dz = detail::sample(comp[2].data(), d, x, y, z);
              x = i - dx, y = j - dy, z = static_cast<float>(kk) - dz;
            }
            out.data[detail::vindex(d, i, j, static_cast<int>(kk))] += w * detail::sample(img, d, x, y, z);
          }
    });
  }
  return out;
}

}  // namespace ct4d::restore
