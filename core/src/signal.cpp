#include "ct4d/core/signal.hpp"

#include <string>

#include "ct4d/core/errors.hpp"

namespace ct4d {

void BreathingSignal::validate(const char* what) const {
  const std::size_t n = time_s.size();
  if (value.size() != n) throw InvalidArgument(std::string(what) + ": signal value and time lengths differ");
  if (!device_phase.empty() && device_phase.size() != n)
    throw InvalidArgument(std::string(what) + ": signal device_phase length differs from time");
  if (!flags.empty() && flags.size() != n) throw InvalidArgument(std::string(what) + ": signal flags length differs");
  for (std::size_t i = 1; i < n; ++i)
    if (time_s[i] < time_s[i - 1])
      throw InvalidArgument(std::string(what) + ": signal time decreases at sample " + std::to_string(i));
}

std::vector<std::int64_t> PhaseTable::views_in_bin(int b) const {
  std::vector<std::int64_t> v;
  for (const auto& r : rows)
    if (r.bin == b) v.push_back(r.index);
  return v;
}

}  // namespace ct4d
