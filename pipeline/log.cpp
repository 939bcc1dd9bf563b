#include "log.hpp"

#include <spdlog/sinks/base_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <ctime>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>

namespace ct4d::pipeline {

namespace {

thread_local std::string t_worker;

/// One JSON object a line on stderr: time (UTC, ISO 8601), level, msg.
class JsonSink : public spdlog::sinks::base_sink<std::mutex> {
 protected:
  void sink_it_(const spdlog::details::log_msg& m) override {
    const auto t = std::chrono::system_clock::to_time_t(m.time);
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(m.time.time_since_epoch()).count() % 1000;
    std::tm tm{};
    gmtime_r(&t, &tm);
    char buf[64];
    std::snprintf(buf, sizeof buf, "%04d-%02d-%02dT%02d:%02d:%02d.%03dZ", tm.tm_year + 1900, tm.tm_mon + 1, tm.tm_mday,
                  tm.tm_hour, tm.tm_min, tm.tm_sec, static_cast<int>(ms));
    nlohmann::json j;
    j["time"] = buf;
    j["level"] = std::string(spdlog::level::to_string_view(m.level).data(), spdlog::level::to_string_view(m.level).size());
    if (!t_worker.empty()) j["worker"] = t_worker;
    j["msg"] = std::string(m.payload.data(), m.payload.size());
    const std::string line = j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
    std::fwrite(line.data(), 1, line.size(), stderr);
  }
  void flush_() override { std::fflush(stderr); }
};

/// Human-readable text on stderr, coloured on a terminal.
std::shared_ptr<spdlog::logger> text_logger() {
  auto l = std::make_shared<spdlog::logger>("ct4d", std::make_shared<spdlog::sinks::stderr_color_sink_mt>());
  l->set_pattern("%H:%M:%S %^%l%$ %v");
  return l;
}

std::shared_ptr<spdlog::logger>& logger() {
  static std::shared_ptr<spdlog::logger> l = text_logger();
  return l;
}

bool g_json = false;

}  // namespace

void init_logging(bool json, const std::string& level) {
  g_json = json;
  logger() = json ? std::make_shared<spdlog::logger>("ct4d", std::make_shared<JsonSink>()) : text_logger();
  logger()->set_level(spdlog::level::from_str(level));
  logger()->flush_on(spdlog::level::info);
}

namespace {

/// The message with the worker's name in front.
std::string tagged(const std::string& msg) { return t_worker.empty() ? msg : "[" + t_worker + "] " + msg; }

}  // namespace

LogWorker::LogWorker(std::string name) : previous_(std::move(t_worker)) { t_worker = std::move(name); }
LogWorker::~LogWorker() { t_worker = std::move(previous_); }

void log_info(const std::string& msg) { logger()->info(tagged(msg)); }
void log_warn(const std::string& msg) { logger()->warn(tagged(msg)); }
void log_error(const std::string& msg) { logger()->error(tagged(msg)); }
void log_debug(const std::string& msg) { logger()->debug(tagged(msg)); }

ProgressFn make_progress(const std::string& step) {
  const bool tty = !g_json && ::isatty(STDOUT_FILENO);
  auto last = std::make_shared<int>(-1);
  auto mtx = std::make_shared<std::mutex>();
  const std::string name = tagged(step);
  return [name, tty, last, mtx](double f, const char* what) {
    std::lock_guard<std::mutex> lk(*mtx);
    f = f < 0 ? 0 : (f > 1 ? 1 : f);
    if (tty) {
      const int pct = static_cast<int>(f * 100.0);
      if (pct == *last) return;
      *last = pct;
      const int width = 30, fill = static_cast<int>(f * width);
      std::printf("\r%-12s [%.*s%*s] %3d%% %s", name.c_str(), fill, "##############################", width - fill, "",
                  pct, what ? what : "");
      if (pct >= 100) std::printf("\n");
      std::fflush(stdout);
    } else {
      const int decile = static_cast<int>(f * 10.0);
      if (decile == *last) return;
      *last = decile;
      logger()->info("{}: {}%{}{}", name, decile * 10, what && *what ? " " : "", what ? what : "");
    }
  };
}

}  // namespace ct4d::pipeline
