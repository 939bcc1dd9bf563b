#pragma once
/// @file log.hpp
/// Logging for the ct4d executable: human-readable text on a terminal, JSON lines for
/// the service (--log-json). Progress bars on long steps when stdout is a terminal.

#include <string>

#include "ct4d/core/parallel.hpp"

namespace ct4d::pipeline {

void init_logging(bool json, const std::string& level);
void log_info(const std::string& msg);
void log_warn(const std::string& msg);
void log_error(const std::string& msg);
void log_debug(const std::string& msg);

/// A progress callback for a long step named `step`: a bar on a terminal, otherwise a
/// log line every 10%.
ProgressFn make_progress(const std::string& step);

}  // namespace ct4d::pipeline
