#pragma once
/// @file commands.hpp
/// The ct4d subcommands as plain functions: the CLI (cli.cpp, the only user of CLI11)
/// parses options into these structs and calls them. Each returns the process exit code.

#include <string>
#include <vector>

#include "ct4d/core/backend.hpp"
#include "settings.hpp"

namespace ct4d::pipeline {

/// What every subcommand gets: the effective settings and the resolved device.
struct Context {
  Settings settings;
  Device device = Device::Cpu;  ///< resolved (never Auto)
};

// --- foundation ----------------------------------------------------------------------
/// `ct4d config`: prints the effective settings with their origin.
int run_config_show(const Context& ctx);
/// `ct4d devices`: prints what the CUDA runtime reports, as JSON.
int run_devices(const Context& ctx);

// --- ingest (ingest/) ------------------------------------------------------------------
/// `ct4d ingest ACQ --out DIR`.
struct IngestArgs {
  std::string acquisition;  ///< acquisition folder
  std::string out;          ///< output folder (written to DIR.partial, then renamed)
  bool force = false;       ///< replace an existing DIR
};
int run_ingest(const Context& ctx, const IngestArgs& args);
/// `ct4d info FILE`: the header of any supported file as JSON.
struct InfoArgs {
  std::string file;
};
int run_info(const Context& ctx, const InfoArgs& args);

// --- phantom (tests/phantom/) ---------------------------------------------------------
/// `ct4d phantom --preset NAME --out DIR [--seed N] [--set key=value ...]`.
struct PhantomArgs {
  std::string preset = "tiny";
  std::string out;                ///< acquisition folder (written to DIR.partial, then renamed)
  long long seed = -1;            ///< -1: the preset's seed
  std::vector<std::string> sets;  ///< phantom settings key=value (see --list)
  bool force = false;             ///< replace an existing DIR
  bool list = false;              ///< print presets and setting keys, then exit
};
int run_phantom(const Context& ctx, const PhantomArgs& args);

// --- sort (sorting/) ------------------------------------------------------------------
/// `ct4d sort DIR [--out DIR] [--signal auto|rpm|body-area|shroud]`: phase, amplitude and
/// bin per projection of an ingested folder; writes phases.csv, sort.png, sort.json.
struct SortArgs {
  std::string input;   ///< ingested folder (views.csv, projections.mha, geometry.xml, trace.csv)
  std::string out;     ///< output folder; empty: the input folder
  std::string signal;  ///< overrides sorting.signal when not empty
  std::string cine;    ///< cine 4D-CT folder (DICOM CT images): also write its phase volumes
};
int run_sort(const Context& ctx, const SortArgs& args);

}  // namespace ct4d::pipeline
