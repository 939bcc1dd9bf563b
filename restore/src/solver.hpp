#pragma once
/// @file solver.hpp
/// Nonlinear conjugate gradient with Armijo backtracking over an Engine's slots (Ceres'
/// shape: a search direction, a line search, a termination reason).

#include "engine.hpp"

namespace ct4d::restore::detail {

/// Slots the solver uses.
enum Slot : int { kX = 0, kGrad = 1, kDir = 2, kTrial = 3, kPrevGrad = 4 };

struct LevelOutcome {
  Termination termination = Termination::IterationLimit;
  int iterations = 0;
  double final_data = 0;
};

/// Minimises E = w.data * data + w.tv * tv + w.bending * bending from the coefficients in
/// slot kX (left there). `floor_data` < 0: never stop on the data floor. Appends to the
/// summary's history and counters.
LevelOutcome solve_level(Engine& e, const RestoreOptions& o, const Weights& w, double floor_data, int level,
                         RestoreSummary& s);

}  // namespace ct4d::restore::detail
