#pragma once
/// @file solver.hpp
/// Nonlinear conjugate gradient with Armijo backtracking over an Engine's slots (Ceres'
/// shape: a search direction, a line search, a termination reason).

#include <functional>

#include "engine.hpp"

namespace ct4d::restore::detail {

/// Slots the solver uses.
enum Slot : int { kX = 0, kGrad = 1, kDir = 2, kTrial = 3, kPrevGrad = 4, kMask = 5 };

/// Chooses the level's active coefficients from the gradient at its start (in kGrad):
/// writes their 0/1 mask into kMask and returns true, or returns false when every
/// coefficient stays active.
using ActiveSelection = std::function<bool(Engine&)>;

struct LevelOutcome {
  Termination termination = Termination::IterationLimit;
  int iterations = 0;
  double final_data = 0;
};

/// Minimises E = w.data * data + w.tv * tv + w.bending * bending from the coefficients in
/// slot kX (left there). `floor_data` < 0: never stop on the data floor. Appends to the
/// summary's history and counters. `select` (may be empty) freezes the coefficients it
/// leaves out of the mask: every gradient is masked, so they keep their starting values.
LevelOutcome solve_level(Engine& e, const RestoreOptions& o, const Weights& w, double floor_data, int level,
                         RestoreSummary& s, const ActiveSelection& select = {});

}  // namespace ct4d::restore::detail
