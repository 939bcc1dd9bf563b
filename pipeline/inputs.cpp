// Reading the earlier stages' folders for the recon and restore subcommands.
#include "inputs.hpp"

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

ProjectionStack read_ingested(const std::string& dir_name, const Settings& s) {
  const fs::path dir = dir_name;
  ProjectionStack p = read_projections((dir / "projections.mha").string());
  p.geometry.views = read_rtk_geometry((dir / "geometry.xml").string());
  if (p.count() * static_cast<std::int64_t>(p.pixels_per_view()) != static_cast<std::int64_t>(p.data.size()))
    throw InputError((dir / "geometry.xml").string(), "Projection", std::to_string(p.geometry.views.size()),
                     "count differs from the views in projections.mha");
  p.geometry.orientation = parse_orientation(s.get_string("ingest.orientation"));
  return p;
}

/// Views whose `bin` column equals `phase` in a per-projection CSV with a header that
/// names `index` and `bin` columns (the sorting stage's phase table).
std::vector<std::int64_t> views_of_bin(const std::string& path, int phase, std::int64_t nviews) {
  std::ifstream f(path);
  if (!f) throw InputError(path, "file", path, "cannot open");
  std::string line;
  if (!std::getline(f, line)) throw InputError(path, "header", "", "empty file");
  auto split = [](const std::string& s) {
    std::vector<std::string> out;
    std::stringstream ss(s);
    std::string c;
    while (std::getline(ss, c, ',')) out.push_back(c);
    return out;
  };
  const auto head = split(line);
  int ci = -1, cb = -1;
  for (int i = 0; i < static_cast<int>(head.size()); ++i) {
    if (head[i] == "index") ci = i;
    if (head[i] == "bin") cb = i;
  }
  if (ci < 0 || cb < 0) throw InputError(path, "header", line, "needs columns index and bin");
  std::vector<std::int64_t> out;
  std::vector<int> row_of(static_cast<std::size_t>(nviews), 0);  // the row that listed each view
  int row = 0;
  while (std::getline(f, line)) {
    ++row;
    if (line.empty()) continue;
    const auto c = split(line);
    if (static_cast<int>(c.size()) <= std::max(ci, cb)) throw InputError(path, "row " + std::to_string(row), line, "too few columns");
    char* end = nullptr;
    const long long idx = std::strtoll(c[ci].c_str(), &end, 10);
    if (*end || idx < 0 || idx >= nviews)
      throw InputError(path, "row " + std::to_string(row) + ".index", c[ci], "not a view index below " + std::to_string(nviews));
    int& first = row_of[static_cast<std::size_t>(idx)];
    if (first != 0)
      throw InputError(path, "row " + std::to_string(row) + ".index", c[ci],
                       "view listed twice (first in row " + std::to_string(first) + ")");
    first = row;
    const long bin = std::strtol(c[cb].c_str(), &end, 10);
    if (*end) throw InputError(path, "row " + std::to_string(row) + ".bin", c[cb], "not an integer");
    if (bin == phase) out.push_back(idx);
  }
  return out;
}

}  // namespace ct4d::pipeline
