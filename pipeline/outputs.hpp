#pragma once
/// @file outputs.hpp
/// Output paths of the subcommands, checked before any compute: never equal to, above
/// or inside an input; an existing output is replaced only with --force and only when
/// ct4d wrote it (the marker file inside every output folder ct4d writes); the parent
/// folder exists and takes a file. Every error is a ConfigError naming the option.

#include <string>
#include <vector>

#include "ct4d/core/file_io.hpp"

namespace ct4d::pipeline {

/// The marker file of every ct4d output folder (core/file_io.hpp); `--force` replaces a
/// folder only when it is there.
using ct4d::kOutputMarker;

/// An output folder written through a staging folder beside it: created (so an
/// unwritable or missing parent fails here, before the compute), filled by the caller,
/// then committed: the marker is written, the staging folder fsynced and renamed into
/// place. Removed unless committed.
class OutputFolder {
 public:
  /// `option` names the command-line option (for errors), `writer` the subcommand (for
  /// the marker), `inputs` the files and folders the command reads.
  OutputFolder(const std::string& option, const std::string& path, bool force, const std::vector<std::string>& inputs,
               const std::string& writer);
  ~OutputFolder();
  OutputFolder(const OutputFolder&) = delete;
  OutputFolder& operator=(const OutputFolder&) = delete;
  /// The (empty) folder to write into.
  const std::string& staging() const { return staging_; }
  /// The final path (trailing slashes removed).
  const std::string& path() const { return path_; }
  /// Marker, fsync, rename into place (replacing the old ct4d output when forced).
  void commit();

 private:
  std::string option_, path_, staging_, writer_;
  bool committed_ = false;
};

/// Checks an output file path before the compute: extension among `extensions` (lower
/// case, with the dot), not a folder, not a trailing slash, not an input, the parent a
/// folder that takes a new file, and no existing file unless `force`. Returns the path.
std::string check_output_file(const std::string& option, const std::string& path, bool force,
                              const std::vector<std::string>& extensions, const std::vector<std::string>& inputs);

/// Checks that an input exists and is a folder (`folder`) or a file, else an InputError
/// naming the option (exit code 3). FIFOs and devices are refused, not waited on.
void require_input(const std::string& option, const std::string& path, bool folder);

/// True when `a` and `b` name the same place, or one lies inside the other (symbolic
/// links resolved as far as the paths exist).
bool paths_overlap(const std::string& a, const std::string& b);

}  // namespace ct4d::pipeline
