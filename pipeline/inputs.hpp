#pragma once
/// @file inputs.hpp
/// What the recon and restore subcommands read from the earlier stages' folders: the
/// ingested projection stack with its geometry, and the views of one phase bin.

#include <cstdint>
#include <string>
#include <vector>

#include "ct4d/core/projections.hpp"
#include "settings.hpp"

namespace ct4d::pipeline {

/// projections.mha + geometry.xml of an ingested folder; the orientation from the
/// settings (ingest.orientation). Throws InputError naming the file when they disagree.
ProjectionStack read_ingested(const std::string& dir, const Settings& s);

/// Views whose `bin` column equals `phase` in a per-projection CSV with a header that
/// names `index` and `bin` columns (the sorting stage's phase table).
std::vector<std::int64_t> views_of_bin(const std::string& path, int phase, std::int64_t nviews);

}  // namespace ct4d::pipeline
