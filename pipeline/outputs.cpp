#include "outputs.hpp"

#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <system_error>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

std::string strip_trailing_slashes(const std::string& p) {
  std::string s = p;
  while (s.size() > 1 && s.back() == '/') s.pop_back();
  return s;
}

fs::path resolved(const std::string& p) {
  std::error_code ec;
  fs::path a = fs::absolute(p, ec);
  if (ec) return fs::path(p).lexically_normal();
  fs::path c = fs::weakly_canonical(a, ec);
  return (ec ? a : c).lexically_normal();
}

/// `inner` lies inside `outer` (or equals it).
bool within(const fs::path& inner, const fs::path& outer) {
  auto i = inner.begin();
  for (auto o = outer.begin(); o != outer.end(); ++o, ++i) {
    if (o->empty()) continue;  // a trailing separator
    if (i == inner.end() || *i != *o) return false;
  }
  return true;
}

fs::path parent_of(const fs::path& p) { return p.has_parent_path() ? p.parent_path() : fs::path("."); }

void check_parent(const std::string& option, const std::string& path) {
  const fs::path parent = parent_of(path);
  std::error_code ec;
  if (!fs::exists(parent, ec)) throw ConfigError(option, path, "the folder " + parent.string() + " does not exist");
  if (!fs::is_directory(parent, ec)) throw ConfigError(option, path, parent.string() + " is not a folder");
}

void check_inputs(const std::string& option, const std::string& path, const std::vector<std::string>& inputs) {
  for (const auto& in : inputs) {
    if (in.empty()) continue;
    if (paths_overlap(path, in))
      throw ConfigError(option, path,
                        "is, contains or lies inside the input " + in + ": an output never replaces an input");
  }
}

}  // namespace

void require_input(const std::string& option, const std::string& path, bool folder) {
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (!fs::exists(st)) throw InputError(path, option, path, "does not exist");
  if (folder && !fs::is_directory(st)) throw InputError(path, option, path, "is not a folder");
  if (!folder && fs::is_directory(st)) throw InputError(path, option, path, "is a folder, not a file");
  if (!folder && !fs::is_regular_file(st)) throw InputError(path, option, path, "is not a plain file (a FIFO or device?)");
}

bool paths_overlap(const std::string& a, const std::string& b) {
  const fs::path ra = resolved(a), rb = resolved(b);
  return within(ra, rb) || within(rb, ra);
}

OutputFolder::OutputFolder(const std::string& option, const std::string& path, bool force,
                           const std::vector<std::string>& inputs, const std::string& writer)
    : option_(option), path_(strip_trailing_slashes(path)), writer_(writer) {
  if (path_.empty()) throw ConfigError(option_, path, "an output folder is required");
  if (fs::path(path_).filename() == "." || fs::path(path_).filename() == "..")
    throw ConfigError(option_, path, "name the output folder itself, not . or ..");
  check_inputs(option_, path_, inputs);
  check_parent(option_, path_);
  std::error_code ec;
  const fs::file_status st = fs::symlink_status(path_, ec);
  if (fs::exists(st)) {
    if (!force) throw ConfigError(option_, path_, "exists: give --force to replace it");
    if (fs::is_symlink(st) || !fs::is_directory(st))
      throw ConfigError(option_, path_, "exists and is not a folder: --force replaces only a folder ct4d wrote");
    if (!fs::exists(fs::path(path_) / kOutputMarker, ec))
      throw ConfigError(option_, path_,
                        std::string("exists and was not written by ct4d (no ") + kOutputMarker +
                            " inside): --force replaces only a folder ct4d wrote; remove it yourself or choose another");
  }
  for (int attempt = 0; attempt < 100 && staging_.empty(); ++attempt) {
    const std::string s = temp_sibling(path_, "partial");
    if (fs::create_directory(s, ec)) staging_ = s;
    else if (!fs::exists(s)) throw ConfigError(option_, path_, "cannot create a folder beside it: " + ec.message());
  }
  if (staging_.empty()) throw ConfigError(option_, path_, "cannot create a staging folder beside it");
}

OutputFolder::~OutputFolder() {
  if (!committed_ && !staging_.empty()) {
    std::error_code ec;
    fs::remove_all(staging_, ec);
  }
}

void OutputFolder::commit() {
  if (committed_) return;
  const fs::path staging(staging_);
  write_file_atomic((staging / kOutputMarker).string(), "{\"writer\": \"ct4d " + writer_ + "\"}\n");
  sync_path(staging_);
  std::error_code ec;
  const fs::file_status st = fs::symlink_status(path_, ec);
  if (fs::exists(st)) {
    // Checked again here: only a ct4d output folder is ever moved aside and removed.
    if (fs::is_symlink(st) || !fs::is_directory(st) || !fs::exists(fs::path(path_) / kOutputMarker, ec))
      throw OutputError(path_, "appeared during the run and was not written by ct4d; left as it is");
    const std::string old = temp_sibling(path_, "old");
    fs::rename(path_, old, ec);
    if (ec) throw OutputError(path_, "cannot move the old output aside: " + ec.message());
    fs::rename(staging_, path_, ec);
    if (ec) {
      std::error_code ec2;
      fs::rename(old, path_, ec2);
      throw OutputError(path_, "cannot rename the finished output into place: " + ec.message());
    }
    fs::remove_all(old, ec);
  } else {
    fs::rename(staging_, path_, ec);
    if (ec) throw OutputError(path_, "cannot rename the finished output into place: " + ec.message());
  }
  committed_ = true;
  sync_path(parent_of(path_).string());
}

std::string check_output_file(const std::string& option, const std::string& path, bool force,
                              const std::vector<std::string>& extensions, const std::vector<std::string>& inputs) {
  if (path.empty()) throw ConfigError(option, path, "an output file is required");
  if (path.back() == '/') throw ConfigError(option, path, "names a folder (trailing slash): name the output file");
  std::string ext = fs::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (std::find(extensions.begin(), extensions.end(), ext) == extensions.end()) {
    std::string list;
    for (const auto& e : extensions) list += (list.empty() ? "" : ", ") + e;
    throw ConfigError(option, path, "extension '" + ext + "' is not one of " + list);
  }
  check_inputs(option, path, inputs);
  check_parent(option, path);
  std::error_code ec;
  const fs::file_status st = fs::symlink_status(path, ec);
  if (fs::exists(st)) {
    if (fs::is_directory(st)) throw ConfigError(option, path, "is a folder");
    if (!force) throw ConfigError(option, path, "exists: give --force to replace it");
    if (!fs::is_regular_file(st)) throw ConfigError(option, path, "exists and is not a plain file");
  }
  // The folder takes a new file now, not after the compute.
  const std::string probe = temp_sibling(path, "probe");
  try {
    write_file_atomic(probe, "");
    fs::remove(probe, ec);
  } catch (const OutputError& e) {
    throw ConfigError(option, path, std::string("its folder does not take a new file: ") + e.what());
  }
  return path;
}

}  // namespace ct4d::pipeline
