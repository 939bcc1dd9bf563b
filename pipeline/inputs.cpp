// Reading the earlier stages' folders for the recon and restore subcommands.
#include "inputs.hpp"

#include <sys/stat.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <mutex>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"
#include "log.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

std::string file_stamp(const fs::path& p) {
  struct stat st {};
  if (::stat(p.c_str(), &st) != 0) throw InputError(p.string(), "file", p.string(), "cannot be read");
  return fs::absolute(p).lexically_normal().string() + ":" + std::to_string(st.st_ino) + ":" + std::to_string(st.st_size) + ":" +
         std::to_string(st.st_mtim.tv_sec) + "." + std::to_string(st.st_mtim.tv_nsec);
}

namespace {

/// One file's content kept for the process while the file keeps its stamp(s): one reader
/// at a time, the other callers wait for its result.
template <typename T>
class StampedCache {
 public:
  /// The kept value for `stamp`, else `read()`'s, kept when `stamp_now()` still gives
  /// `stamp` after the read (the files did not change meanwhile).
  std::shared_ptr<const T> get(const std::string& stamp, const std::function<std::shared_ptr<const T>()>& read,
                               const std::function<std::string()>& stamp_now) {
    const std::lock_guard<std::mutex> lk(m_);
    if (value_ && stamp_ == stamp) return value_;
    value_.reset();
    auto v = read();
    if (stamp_now() == stamp) {
      stamp_ = stamp;
      value_ = v;
    }
    return v;
  }
  void release() {
    const std::lock_guard<std::mutex> lk(m_);
    value_.reset();
    stamp_.clear();
  }

 private:
  std::mutex m_;
  std::string stamp_;
  std::shared_ptr<const T> value_;
};

StampedCache<ProjectionStack>& stack_cache() {
  static StampedCache<ProjectionStack> c;
  return c;
}
StampedCache<Volume>& volume_cache() {
  static StampedCache<Volume> c;
  return c;
}

}  // namespace

std::shared_ptr<const ProjectionStack> ingested_stack(const std::string& dir_name, const Settings& s) {
  const fs::path dir = dir_name;
  const fs::path proj = dir / "projections.mha", geo = dir / "geometry.xml";
  auto stamp = [&] { return file_stamp(proj) + "|" + file_stamp(geo); };
  return stack_cache().get(stamp(), [&]() -> std::shared_ptr<const ProjectionStack> {
    auto p = std::make_shared<ProjectionStack>(read_projections(proj.string()));
    p->geometry.views = read_rtk_geometry(geo.string());
    if (p->count() * static_cast<std::int64_t>(p->pixels_per_view()) != static_cast<std::int64_t>(p->data.size()))
      throw InputError(geo.string(), "Projection", std::to_string(p->geometry.views.size()), "count differs from the views in projections.mha");
    p->geometry.orientation = parse_orientation(label_of_ingest(dir_name, s).orientation);
    return p;
  }, stamp);
}

std::shared_ptr<const Volume> shared_volume(const std::string& path) {
  auto stamp = [&] { return file_stamp(path); };
  return volume_cache().get(stamp(), [&] { return std::make_shared<const Volume>(read_volume(path)); }, stamp);
}

void release_ingested_stacks() {
  stack_cache().release();
  volume_cache().release();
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

nlohmann::json read_json(const std::string& path) {
  const fs::path p = path;
  std::ifstream f(p);
  if (!f) throw InputError(p.string(), "file", p.string(), "cannot open");
  try {
    return nlohmann::json::parse(f);
  } catch (const nlohmann::json::exception& e) {
    throw InputError(p.string(), "JSON", "", e.what());
  }
}

/// Orientation and identity of an ingested folder, from its manifest; the setting
/// ingest.orientation (unless auto) must agree.
VolumeLabel label_of_ingest(const std::string& dir_name, const Settings& s) {
  const fs::path dir = dir_name;
  VolumeLabel l;
  const std::string want = s.get_string("ingest.orientation");
  const fs::path mf = dir / "manifest.json";
  std::error_code ec;
  if (!fs::exists(mf, ec)) {
    l.orientation = want == "auto" ? "HFS" : want;
    l.orientation_source = want == "auto" ? "assumed" : "setting ingest.orientation";
    log_warn(mf.string() + " is missing: orientation " + l.orientation + " (" + l.orientation_source +
             "), no patient identity");
    return l;
  }
  const auto m = read_json(mf.string());
  if (!m.contains("ingest") || !m["ingest"].is_object() || !m["ingest"].contains("orientation"))
    throw InputError(mf.string(), "ingest.orientation", "", "missing: ingest the acquisition again");
  const auto& in = m["ingest"];
  l.orientation = in["orientation"].get<std::string>();
  parse_orientation(l.orientation);
  l.orientation_source = in.value("orientation_source", std::string("ingest"));
  if (want != "auto" && want != l.orientation)
    throw ConfigError("ingest.orientation", want,
                      "disagrees with the ingested acquisition's orientation " + l.orientation + " (" +
                          l.orientation_source + ", " + mf.string() + ")");
  l.identity = identity_from_manifest_json(in.dump());
  return l;
}

/// Sorting's verdict on one bin, from the sort.json beside the phase table.
void label_bin(VolumeLabel& l, const std::string& phases_csv, int bin) {
  const fs::path sj = fs::path(phases_csv).parent_path() / "sort.json";
  const auto j = read_json(sj.string());
  if (!j.contains("bins") || !j.contains("bin_reports"))
    throw InputError(sj.string(), "bins", "", "not a ct4d sort summary (bins, bin_reports)");
  l.bins = j["bins"].get<int>();
  if (bin < 0 || bin >= l.bins)
    throw ConfigError("--phase", std::to_string(bin), "the sorting has bins 0.." + std::to_string(l.bins - 1));
  l.bin = bin;
  l.mode = j.value("mode", std::string("phase"));
  l.signal = j.value("signal", std::string());
  for (const auto& b : j["bin_reports"])
    if (b.value("bin", -1) == bin) {
      l.bin_usable = b.value("usable", true);
      l.bin_problem = b.value("problem", std::string());
    }
}

}  // namespace ct4d::pipeline
