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

/// Names the calling thread's worker ("w2 cuda:1") in every line it logs while it lives:
/// its messages start with "[w2 cuda:1] ", and its JSON lines also carry "worker".
class LogWorker {
 public:
  explicit LogWorker(std::string name);
  ~LogWorker();
  LogWorker(const LogWorker&) = delete;
  LogWorker& operator=(const LogWorker&) = delete;

 private:
  std::string previous_;
};

/// A progress callback for a long step named `step`: a bar on a terminal, otherwise a
/// log line every 10%.
ProgressFn make_progress(const std::string& step);

}  // namespace ct4d::pipeline
