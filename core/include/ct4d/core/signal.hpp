#pragma once
/// @file signal.hpp
/// Breathing signals and the per-projection phase table.

#include <cstdint>
#include <string>
#include <vector>

namespace ct4d {

/// Per-sample flags of a breathing signal (bit set).
enum SignalFlag : std::uint32_t {
  kSignalValid = 0,
  kSignalTrackingLost = 1u << 0,    ///< RPM validflag -1
  kSignalIrregular = 1u << 1,       ///< RPM validflag -2 or detected outlier cycle
  kSignalGap = 1u << 2,             ///< no data near this time
  kSignalExcluded = 1u << 3,        ///< excluded by policy
  kSignalExtrapolated = 1u << 4,    ///< phase extrapolated before the first / after the last end inhale
};

/// A sampled breathing signal. Time in seconds on the signal's own clock (`clock`
/// names it); value in `unit` (mm for RPM amplitude, pixels for body area, a.u.).
struct BreathingSignal {
  std::string source;                 ///< "rpm", "body-area", "shroud", "truth", ...
  std::string unit;                   ///< unit of value
  std::string clock;                  ///< what time 0 is
  std::vector<double> time_s;
  std::vector<double> value;
  std::vector<double> device_phase;   ///< phase from the device (radians), may be empty
  std::vector<std::uint32_t> flags;   ///< SignalFlag bits per sample, may be empty
  double quality = 0.0;               ///< 0..1, signal-specific quality figure
  std::size_t size() const { return time_s.size(); }
  /// Throws InvalidArgument when the vectors disagree in length or time decreases.
  void validate(const char* what) const;
};

/// One row per projection: its breathing phase, amplitude and bin.
struct PhaseRow {
  std::int64_t index = 0;   ///< projection index
  double time_s = 0;        ///< scan-relative time
  double angle_rad = 0;     ///< gantry angle (RTK)
  double signal = 0;        ///< signal value at the projection's time
  double phase = 0;         ///< breathing phase in [0, 1) (0 = end inhale)
  double amplitude = 0;     ///< normalised amplitude in [0, 1]
  int bin = -1;             ///< assigned bin, -1 when excluded
  std::uint32_t flags = 0;  ///< SignalFlag bits
};

/// The per-projection phase table and its binning.
struct PhaseTable {
  int bins = 10;
  std::string signal_source;
  std::vector<PhaseRow> rows;
  /// Indices of the projections assigned to bin b.
  std::vector<std::int64_t> views_in_bin(int b) const;
};

}  // namespace ct4d
