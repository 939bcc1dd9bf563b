#include "solver.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace ct4d::restore::detail {

namespace {

double total(const Terms& t, const Weights& w) {
  const double e = w.data * t.data + w.tv * t.tv + w.bending * t.bending;
  return std::isfinite(e) ? e : std::numeric_limits<double>::infinity();
}

/// The next trial after a rejected one at t (cost Et; E and gd the cost and its slope
/// along the direction at 0): the minimiser of the quadratic through the three, kept
/// within [min(0.1, beta) t, beta t]; beta t where the trial's cost is not finite.
double backtrack(double E, double gd, double t, double Et, double beta) {
  const double lo = std::min(0.1, beta) * t, hi = beta * t;
  const double curv = Et - E - gd * t;  // > 0 for a rejected trial of a descent direction
  if (!std::isfinite(Et) || !(curv > 0)) return hi;
  return std::clamp(-gd * t * t / (2 * curv), lo, hi);
}

}  // namespace

LevelOutcome solve_level(Engine& e, const RestoreOptions& o, const Weights& w, double floor_data, int level,
                         RestoreSummary& s, const ActiveSelection& select) {
  LevelOutcome out;
  const bool need_tv = w.tv != 0, need_bend = w.bending != 0;
  Terms t = e.cost(kX, need_tv, need_bend);
  ++s.cost_evaluations;
  double E = total(t, w);
  out.final_data = t.data;
  if (floor_data >= 0 && t.data <= floor_data) {
    out.termination = Termination::DataFloor;
    return out;
  }
  e.gradient(w, kGrad);
  ++s.gradient_evaluations;
  const bool masked = select && select(e);
  if (masked) e.multiply(kGrad, kMask);
  double gg = e.dot(kGrad, kGrad);
  const double g0 = std::sqrt(gg);
  if (!(g0 > 0) || !std::isfinite(g0)) {
    out.termination = Termination::GradientTolerance;
    return out;
  }
  e.direction_update(kDir, kGrad, 0.0);
  auto first_step = [&] {
    const double m = e.max_abs(kDir);
    return m > 0 ? o.initial_step_mm / m : 0.0;
  };
  double step = first_step();
  bool restart = true;
  int small = 0;
  for (int it = 1; it <= o.max_iterations; ++it) {
    double gd = e.dot(kGrad, kDir);
    if (!(gd < 0)) {  // lost descent: steepest descent again
      e.direction_update(kDir, kGrad, 0.0);
      gd = -gg;
      restart = true;
      step = first_step();
    }
    bool accepted = false;
    double tstep = step;
    int trials = 0;
    Terms tt;
    double Et = 0;
    while (trials < o.max_trials) {
      e.add_scaled(kTrial, kX, tstep, kDir);
      tt = e.cost(kTrial, need_tv, need_bend);
      ++trials;
      ++s.cost_evaluations;
      Et = total(tt, w);  // a non-finite cost is +inf: rejected
      if (Et <= E + o.armijo_alpha * tstep * gd) {
        accepted = true;
        break;
      }
      tstep = backtrack(E, gd, tstep, Et, o.armijo_beta);
    }
    if (!accepted) {
      if (restart) {
        out.termination = Termination::LineSearchFailed;
        // The engine's state is the last trial's; the caller evaluates kX again.
        out.final_data = t.data;
        return out;
      }
      // Try once more along the steepest descent.
      e.direction_update(kDir, kGrad, 0.0);
      gd = -gg;
      restart = true;
      step = first_step();
      --it;
      continue;
    }
    e.copy(kX, kTrial);
    const double E_prev = E;
    E = Et;
    t = tt;
    out.final_data = t.data;
    out.iterations = it;
    ++s.iterations;
    step = trials == 1 ? tstep * o.step_growth : tstep;
    IterationRecord r;
    r.level = level;
    r.iteration = it;
    r.cost = E;
    r.data = t.data;
    r.tv = t.tv;
    r.bending = t.bending;
    r.step = tstep;
    r.trials = trials;
    r.restart = restart;
    if (floor_data >= 0 && t.data <= floor_data) {
      r.gradient_norm = std::sqrt(gg);
      s.history.push_back(r);
      if (o.progress) o.progress(level, it, E, t.data);
      out.termination = Termination::DataFloor;
      return out;
    }
    e.copy(kPrevGrad, kGrad);
    e.gradient(w, kGrad);
    ++s.gradient_evaluations;
    if (masked) e.multiply(kGrad, kMask);
    const double gg_new = e.dot(kGrad, kGrad);
    r.gradient_norm = std::sqrt(gg_new);
    s.history.push_back(r);
    if (o.progress) o.progress(level, it, E, t.data);
    if (!std::isfinite(gg_new)) {  // cannot happen with finite costs; never propagate it
      out.termination = Termination::LineSearchFailed;
      return out;
    }
    if (std::sqrt(gg_new) <= o.gradient_tolerance * g0) {
      out.termination = Termination::GradientTolerance;
      return out;
    }
    const double rel = (E_prev - E) / std::max(std::abs(E_prev), std::numeric_limits<double>::min());
    small = rel < o.cost_tolerance ? small + 1 : 0;
    if (small >= 2) {
      out.termination = Termination::CostChange;
      return out;
    }
    double beta = 0;
    if (o.direction == Direction::FletcherReeves) {
      beta = gg_new / gg;
    } else {
      beta = std::max(0.0, (gg_new - e.dot(kGrad, kPrevGrad)) / gg);
    }
    if (o.restart_every > 0 && it % o.restart_every == 0) beta = 0;
    restart = beta == 0;
    e.direction_update(kDir, kGrad, beta);
    gg = gg_new;
  }
  out.termination = Termination::IterationLimit;
  return out;
}

}  // namespace ct4d::restore::detail
