#pragma once
// Synthetic breathing traces with a known phase, for the sorting tests.

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "ct4d/core/geometry.hpp"
#include "ct4d/core/signal.hpp"

namespace ct4d::sorting::testing {

struct SynthOptions {
  double duration_s = 120;
  double dt_s = 0.04;
  double period_min_s = 3.5, period_max_s = 4.5;
  double amp_variation = 0.15;   ///< relative +-
  int n = 2;                     ///< cos^(2n)
  double drift_per_s = 0;        ///< in amplitude units
  double noise_sd = 0;           ///< in amplitude units
  double deep_breath_at_s = -1;  ///< cycle containing it doubles its amplitude
  double pause_at_s = -1;        ///< cycle containing it gets a 5 s end-exhale pause
  unsigned seed = 7;
};

struct Synth {
  BreathingSignal signal;
  std::vector<double> phase;    ///< true phase per sample, 0 = end inhale
  std::vector<bool> irregular;  ///< sample inside an irregular cycle
  std::vector<double> cycle_start;
};

inline Synth make_synth(const SynthOptions& o) {
  std::mt19937 rng(o.seed);
  std::uniform_real_distribution<double> up(o.period_min_s, o.period_max_s),
      ua(1 - o.amp_variation, 1 + o.amp_variation);
  std::normal_distribution<double> nz(0, 1);
  struct C {
    double t0, T, pause, A;
    bool irr;
  };
  std::vector<C> cyc;
  double t = -2.1;
  while (t < o.duration_s + 10) {
    C c{t, up(rng), 0, ua(rng), false};
    if (o.deep_breath_at_s >= 0 && o.deep_breath_at_s >= c.t0 && o.deep_breath_at_s < c.t0 + c.T) {
      c.A *= 2.0;
      c.irr = true;
    }
    if (o.pause_at_s >= 0 && o.pause_at_s >= c.t0 && o.pause_at_s < c.t0 + c.T) {
      c.pause = 5.0;
      c.irr = true;
    }
    cyc.push_back(c);
    t += c.T + c.pause;
  }
  Synth s;
  s.signal.source = "synthetic";
  s.signal.unit = "a.u.";
  const double pi = ct4d::kPi;
  for (double q = 0; q <= o.duration_s; q += o.dt_s) {
    std::size_t k = 0;
    while (k + 1 < cyc.size() && cyc[k + 1].t0 <= q) ++k;
    const C& c = cyc[k];
    double local = q - c.t0;
    // Pause held at end exhale (mid-cycle).
    double u;
    if (c.pause > 0 && local > 0.5 * c.T) {
      if (local < 0.5 * c.T + c.pause)
        u = 0.5;
      else
        u = (local - c.pause) / c.T;
    } else {
      u = local / c.T;
    }
    const double Anext = k + 1 < cyc.size() ? cyc[k + 1].A : c.A;
    const double A = u < 0.5 ? c.A : Anext;
    double v = A * std::pow(std::cos(pi * u), 2 * o.n) + o.drift_per_s * q + o.noise_sd * nz(rng);
    s.signal.time_s.push_back(q);
    s.signal.value.push_back(v);
    // Phase truth: linear in time between peaks (pause included).
    s.phase.push_back(local / (c.T + c.pause));
    s.irregular.push_back(c.irr);
  }
  for (const auto& c : cyc) s.cycle_start.push_back(c.t0);
  return s;
}

/// Circular phase distance in [0, 0.5].
inline double phase_distance(double a, double b) {
  double d = std::fmod(std::abs(a - b), 1.0);
  return d > 0.5 ? 1.0 - d : d;
}

inline double quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  if (v.empty()) return NAN;
  return v[static_cast<std::size_t>(q * (v.size() - 1))];
}

}  // namespace ct4d::sorting::testing
