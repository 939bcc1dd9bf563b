#include "ct4d/core/projections.hpp"

#include <string>

#include "ct4d/core/errors.hpp"

namespace ct4d {

void ProjectionStack::allocate(float fill) { fill_parallel(data, pixels_per_view() * static_cast<std::size_t>(count()), fill); }

ProjectionStack ProjectionStack::subset(const std::vector<std::int64_t>& views) const {
  ProjectionStack out;
  out.geometry.detector = geometry.detector;
  out.geometry.orientation = geometry.orientation;
  const std::size_t ppv = pixels_per_view();
  out.data.resize(ppv * views.size());
  for (std::size_t n = 0; n < views.size(); ++n) {
    const std::int64_t p = views[n];
    if (p < 0 || p >= count()) throw InvalidArgument("ProjectionStack::subset: view " + std::to_string(p) + " out of range");
    out.geometry.views.push_back(geometry.views[static_cast<std::size_t>(p)]);
    if (!time_s.empty()) out.time_s.push_back(time_s[static_cast<std::size_t>(p)]);
    std::copy(view(p), view(p) + ppv, out.data.begin() + static_cast<std::ptrdiff_t>(n * ppv));
  }
  return out;
}

void ProjectionStack::validate(const char* what) const {
  const auto& d = geometry.detector;
  if (d.nu <= 0 || d.nv <= 0) throw InvalidArgument(std::string(what) + ": detector size must be positive");
  if (!(d.spacing_u_mm > 0) || !(d.spacing_v_mm > 0))
    throw InvalidArgument(std::string(what) + ": detector spacing must be positive");
  if (data.size() != pixels_per_view() * static_cast<std::size_t>(count()))
    throw InvalidArgument(std::string(what) + ": projection data holds " + std::to_string(data.size()) +
                          " values for " + std::to_string(count()) + " views of " + std::to_string(d.nu) + "x" +
                          std::to_string(d.nv));
  if (!time_s.empty() && time_s.size() != geometry.views.size())
    throw InvalidArgument(std::string(what) + ": time_s has " + std::to_string(time_s.size()) + " entries for " +
                          std::to_string(count()) + " views");
}

}  // namespace ct4d
