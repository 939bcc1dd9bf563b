// `ct4d watch INBOX --out DIR`: the watch-folder service. Each complete acquisition folder
// of the inbox is claimed (an atomic rename into the service's own claim folder, so two
// services on one inbox never take the same one), processed once by `ct4d run` in a
// child process (a crash or a bad acquisition ends the child, never the service),
// journaled, and moved to done/ or, on failure, to quarantine/ with the reason in a file
// beside it. SIGTERM (or SIGINT) stops the child and the service within seconds; the
// claimed acquisition stays claimed and its work folder holds every finished stage, so
// a restart resumes it where it stopped.
//
// Inbox:
//   INBOX/ACQ/                    incoming acquisitions (names starting with '.' ignored)
//   INBOX/.ct4d/claimed/NAME/ACQ  taken by the service NAME (--name), being processed
//   INBOX/.ct4d/done/ACQ          processed
//   INBOX/.ct4d/quarantine/ACQ    failed; ACQ.reason.txt beside it
// Output: DIR/ACQ/ (ct4d run's output: dicom/, report.json), DIR/ACQ/work,
//   DIR/logs/ACQ.log (the child's log), DIR/journal.jsonl (one JSON line per event).
#include <fcntl.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <deque>
#include <filesystem>
#include <fstream>
#include <optional>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

std::atomic<int> g_stop{0};

extern "C" void on_stop_signal(int sig) { g_stop.store(sig); }

void install_stop_handlers() {
  struct sigaction sa {};
  sa.sa_handler = on_stop_signal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = 0;  // no SA_RESTART: sleeps and waits return on the signal
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
}

std::string utc_now() {
  const std::time_t t = std::time(nullptr);
  std::tm tm{};
  gmtime_r(&t, &tm);
  char b[32];
  std::strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%SZ", &tm);
  return b;
}

/// One line appended to the journal (O_APPEND: lines of two services never interleave
/// within a line), fsynced.
void journal(const fs::path& file, nlohmann::json e) {
  e["time"] = utc_now();
  const std::string line = e.dump() + "\n";
  const int fd = ::open(file.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) throw OutputError(file.string(), std::string("open: ") + std::strerror(errno));
  const ssize_t n = ::write(fd, line.data(), line.size());
  const bool ok = n == static_cast<ssize_t>(line.size()) && ::fsync(fd) == 0;
  ::close(fd);
  if (!ok) throw OutputError(file.string(), "journal line not written");
  log_info("watch: " + e.dump());
}

/// Sleeps up to `seconds`, returning early on a stop signal.
void nap(double seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (!g_stop.load() && std::chrono::steady_clock::now() < end) std::this_thread::sleep_for(std::chrono::milliseconds(50));
}

/// Whether an acquisition folder is complete: its marker file is there, or (with an
/// expected view count) it holds that many projection files and nothing in it changed
/// for `quiet_s` seconds.
bool complete(const fs::path& dir, const WatchArgs& a, std::string* how) {
  std::error_code ec;
  if (!a.marker.empty() && fs::exists(dir / a.marker, ec)) return *how = "marker " + a.marker, true;
  if (a.expect_views <= 0) return false;
  long views = 0;
  auto newest = fs::last_write_time(dir, ec);
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    const auto t = it->last_write_time(ec);
    if (!ec && t > newest) newest = t;
    std::string ext = it->path().extension().string();
    for (auto& c : ext) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (it->is_regular_file() && (ext == ".hnd" || ext == ".hnc" || ext == ".xim")) ++views;
  }
  if (views < a.expect_views) return false;
  const double quiet = std::chrono::duration<double>(fs::file_time_type::clock::now() - newest).count();
  if (quiet < a.quiet_s) return false;
  *how = std::to_string(views) + " projection files, quiet for " + std::to_string(static_cast<int>(quiet)) + " s";
  return true;
}

/// `to` if free, else `to` with a numeric suffix: an acquisition name seen twice keeps both.
fs::path free_name(const fs::path& to) {
  std::error_code ec;
  if (!fs::exists(to, ec)) return to;
  for (int i = 1;; ++i) {
    fs::path p = to;
    p += "." + std::to_string(i);
    if (!fs::exists(p, ec) && !fs::exists(fs::path(p.string() + ".reason.txt"), ec)) return p;
  }
}

/// The last lines of the child's log that say what failed.
std::string reason_of(const fs::path& log, int rc) {
  std::ifstream f(log);
  std::deque<std::string> errors, tail;
  std::string line;
  while (std::getline(f, line)) {
    if (line.find("error") != std::string::npos) errors.push_back(line);
    tail.push_back(line);
    if (errors.size() > 10) errors.pop_front();
    if (tail.size() > 10) tail.pop_front();
  }
  const char* what = rc == 2 ? "configuration" : rc == 3 ? "input data" : rc == 4 ? "compute device" : "other";
  std::string r = "ct4d run exited " + std::to_string(rc) + " (" + what + ")\n";
  for (const auto& l : errors.empty() ? tail : errors) r += l + "\n";
  return r;
}

struct Service {
  const Context& ctx;
  const WatchArgs& a;
  fs::path inbox, out, claimed, done, quarantine, logs, journal_file;

  /// argv of the child: the settings that differ from the defaults, then run.
  std::vector<std::string> child_args(const fs::path& acq, const std::string& name) const {
    std::vector<std::string> v{"ct4d"};
    for (const auto& spec : setting_specs())
      if (ctx.settings.origin(spec.key) != "default") {
        v.push_back("--set");
        v.push_back(spec.key + "=" + ctx.settings.value(spec.key));
      }
    v.insert(v.end(), {"run", acq.string(), "--out", (out / name).string()});
    if (a.phantom) v.push_back("--phantom");
    return v;
  }

  /// Runs `ct4d run` on a claimed acquisition; moves it to done/ or quarantine/.
  /// Returns false when a stop signal interrupted it (it stays claimed).
  bool process(const fs::path& acq, const std::string& how) {
    const std::string name = acq.filename().string();
    const fs::path log = logs / (name + ".log");
    journal(journal_file, {{"event", "start"}, {"acquisition", name}, {"complete_by", how}, {"service", a.name}});
    const auto t0 = std::chrono::steady_clock::now();
    const auto args = child_args(acq, name);
    std::fflush(nullptr);
    const pid_t pid = ::fork();
    if (pid < 0) throw OutputError(acq.string(), std::string("fork: ") + std::strerror(errno));
    if (pid == 0) {
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
      if (fd >= 0) {
        ::dup2(fd, 1);
        ::dup2(fd, 2);
      }
      signal(SIGTERM, SIG_DFL);
      signal(SIGINT, SIG_DFL);
      std::vector<char*> argv;
      for (const auto& s : args) argv.push_back(const_cast<char*>(s.c_str()));
      argv.push_back(nullptr);
      ::execv("/proc/self/exe", argv.data());
      ::_exit(127);
    }
    int status = 0;
    bool stopped = false;
    for (;;) {
      const pid_t r = ::waitpid(pid, &status, WNOHANG);
      if (r == pid) break;
      if (r < 0 && errno != EINTR) break;
      if (g_stop.load() && !stopped) {
        stopped = true;
        ::kill(pid, SIGTERM);  // ct4d run dies at once; its work folder keeps the finished stages
        const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(5);
        while (::waitpid(pid, &status, WNOHANG) == 0 && std::chrono::steady_clock::now() < until)
          std::this_thread::sleep_for(std::chrono::milliseconds(50));
        if (::waitpid(pid, &status, WNOHANG) == 0) {
          ::kill(pid, SIGKILL);
          ::waitpid(pid, &status, 0);
        }
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (stopped) {
      journal(journal_file, {{"event", "interrupted"}, {"acquisition", name}, {"seconds", secs},
                             {"note", "stays claimed; a restart resumes it"}});
      return false;
    }
    const int rc = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
    if (rc == 0) {
      const fs::path to = free_name(done / name);
      fs::rename(acq, to);
      journal(journal_file, {{"event", "done"}, {"acquisition", name}, {"seconds", secs},
                             {"out", (out / name).string()}, {"moved_to", to.string()}});
    } else {
      const fs::path to = free_name(quarantine / name);
      const std::string reason = reason_of(log, rc);
      write_file_atomic(to.string() + ".reason.txt", reason);
      fs::rename(acq, to);
      journal(journal_file, {{"event", "quarantined"}, {"acquisition", name}, {"seconds", secs}, {"exit_code", rc},
                             {"reason", reason.substr(0, reason.find('\n'))}, {"moved_to", to.string()},
                             {"log", log.string()}});
    }
    return true;
  }

  /// Claims one complete acquisition; empty when none.
  std::optional<std::pair<fs::path, std::string>> claim_one() {
    std::error_code ec;
    std::vector<fs::path> entries;
    for (const auto& e : fs::directory_iterator(inbox, ec))
      if (e.is_directory(ec) && e.path().filename().string()[0] != '.') entries.push_back(e.path());
    std::sort(entries.begin(), entries.end());
    for (const auto& e : entries) {
      std::string how;
      if (!complete(e, a, &how)) continue;
      const fs::path to = free_name(claimed / e.filename());
      if (::rename(e.c_str(), to.c_str()) != 0) continue;  // another service took it
      return std::make_pair(to, how);
    }
    return std::nullopt;
  }
};

}  // namespace

int run_watch(const Context& ctx, const WatchArgs& a) {
  require_input("inbox", a.inbox, true);
  if (a.out.empty()) throw ConfigError("--out", "", "an output folder is needed");
  if (a.name.empty() || a.name.find('/') != std::string::npos || a.name[0] == '.')
    throw ConfigError("--name", a.name, "a plain folder name");
  Service s{ctx, a, fs::absolute(a.inbox).lexically_normal(), fs::absolute(a.out).lexically_normal(), {}, {}, {}, {}, {}};
  if (paths_overlap(s.inbox.string(), s.out.string()))
    throw ConfigError("--out", s.out.string(), "overlaps the inbox " + s.inbox.string());
  const fs::path meta = s.inbox / ".ct4d";
  s.claimed = meta / "claimed" / a.name;
  s.done = meta / "done";
  s.quarantine = meta / "quarantine";
  s.logs = s.out / "logs";
  s.journal_file = s.out / "journal.jsonl";
  std::error_code ec;
  for (const auto& d : {s.claimed, s.done, s.quarantine, s.logs}) {
    fs::create_directories(d, ec);
    if (ec) throw ConfigError("inbox/--out", d.string(), "cannot be made a folder: " + ec.message());
  }
  install_stop_handlers();
  journal(s.journal_file, {{"event", "service start"}, {"service", a.name}, {"inbox", s.inbox.string()},
                           {"pid", static_cast<long>(::getpid())}});
  int processed = 0;
  // What this service had claimed when it stopped: resumed first.
  std::vector<fs::path> mine;
  for (const auto& e : fs::directory_iterator(s.claimed, ec)) mine.push_back(e.path());
  std::sort(mine.begin(), mine.end());
  for (const auto& p : mine) {
    if (g_stop.load()) break;
    try {
      if (s.process(p, "resumed after a restart")) ++processed;
    } catch (const std::exception& e) {
      log_error(std::string("watch: ") + p.string() + ": " + e.what());
    }
  }
  while (!g_stop.load()) {
    std::optional<std::pair<fs::path, std::string>> job;
    try {
      job = s.claim_one();
      if (job && s.process(job->first, job->second)) ++processed;
    } catch (const std::exception& e) {
      // One bad acquisition never stops the service.
      log_error(std::string("watch: ") + (job ? job->first.string() : s.inbox.string()) + ": " + e.what());
      try {
        journal(s.journal_file, {{"event", "error"}, {"what", e.what()}});
      } catch (const std::exception&) {
      }
    }
    if (!job) {
      if (a.once) break;
      nap(a.poll_s);
    }
  }
  journal(s.journal_file, {{"event", "service stop"}, {"service", a.name}, {"processed", processed},
                           {"signal", g_stop.load()}});
  return 0;
}

}  // namespace ct4d::pipeline
