#pragma once
/// @file core.hpp
/// The shared types of ct4d: volume, projection stack, geometry, breathing signal,
/// errors, the compute backend choice.
#include "ct4d/core/backend.hpp"
#include "ct4d/core/cine.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/geometry.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/core/projections.hpp"
#include "ct4d/core/signal.hpp"
#include "ct4d/core/volume.hpp"
