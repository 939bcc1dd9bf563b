#pragma once
/// @file inputs.hpp
/// What the recon and restore subcommands read from the earlier stages' folders: the
/// ingested projection stack with its geometry, and the views of one phase bin.

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "ct4d/core/projections.hpp"
#include "ct4d/core/volume.hpp"
#include <nlohmann/json.hpp>

#include "settings.hpp"
#include "volume_label.hpp"

namespace ct4d::pipeline {

/// projections.mha + geometry.xml of an ingested folder, with the orientation from the
/// settings (ingest.orientation); InputError naming the file when they disagree. Read
/// once per process while both files keep their inode, size and
/// modification time (the phase stages of `ct4d run` and its workers share it; a stage
/// takes its bin's views from it instead of reading every view again). The orientation
/// is the one of the call that read it: a caller sets its own on its copy.
std::shared_ptr<const ProjectionStack> ingested_stack(const std::string& dir, const Settings& s);
/// A file's identity for the caches of one process: its absolute path, inode, size and
/// modification time (ns); a file rewritten through a temporary name and a rename has
/// another. Throws InputError naming the file when it cannot be read.
std::string file_stamp(const std::filesystem::path& p);
/// A volume file (the restore's prior), read once per process while it keeps its inode,
/// size and modification time: the phases of `ct4d run` restore from one read of it.
std::shared_ptr<const Volume> shared_volume(const std::string& path);
/// Lets go of what ingested_stack() and shared_volume() keep (the end of a run, the
/// service between acquisitions).
void release_ingested_stacks();

/// Views whose `bin` column equals `phase` in a per-projection CSV with a header that
/// names `index` and `bin` columns (the sorting stage's phase table).
std::vector<std::int64_t> views_of_bin(const std::string& path, int phase, std::int64_t nviews);

/// A JSON file; InputError naming it when it cannot be read or parsed.
nlohmann::json read_json(const std::string& path);

/// Orientation and identity of an ingested folder, from its manifest; the setting
/// ingest.orientation (unless auto) must agree (ConfigError otherwise).
VolumeLabel label_of_ingest(const std::string& dir, const Settings& s);

/// Sorting's verdict on one bin, from the sort.json beside the phase table.
void label_bin(VolumeLabel& l, const std::string& phases_csv, int bin);

}  // namespace ct4d::pipeline
