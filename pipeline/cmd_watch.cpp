// `ct4d watch INBOX --out DIR`: the watch-folder service. Each complete acquisition folder
// of the inbox is claimed (an atomic rename into the service's own claim folder, so two
// services on one inbox never take the same one), processed once by `ct4d run` in a
// child process (a crash or a bad acquisition ends the child, never the service),
// journaled, and moved to done/ or, on failure, to quarantine/ with the reason in a file
// beside it. SIGTERM (or SIGINT) stops the child and the service within seconds; the
// claimed acquisition stays claimed and its work folder holds every finished stage, so
// a restart resumes it where it stopped.
//
// The service is one Boost.Asio event loop: the stop signals and the child's SIGCHLD
// (signal_set), the look at the inbox every poll_s (steady_timer), and, where the file
// system has it, inotify on the inbox and its folders, which looks at once when
// something arrives (polling stays, for quiescence and for file systems without
// inotify, such as many network mounts). Boost.Interprocess file locks: the service's
// name (INBOX/.ct4d/claimed/NAME.lock, held while it runs: a second service of that name
// refuses to start, as it would resume the same claims) and the claim itself
// (INBOX/.ct4d/claim.lock, held while one service chooses and renames).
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
#include <sys/inotify.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <deque>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/interprocess/sync/file_lock.hpp>
#include <boost/interprocess/sync/scoped_lock.hpp>
#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

namespace {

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

namespace asio = boost::asio;
namespace bip = boost::interprocess;

/// A Boost.Interprocess file lock on `file`, created empty when missing.
std::unique_ptr<bip::file_lock> open_lock(const fs::path& file) {
  {
    std::ofstream touch(file, std::ios::app);
    if (!touch) throw OutputError(file.string(), "cannot be created for locking");
  }
  try {
    return std::make_unique<bip::file_lock>(file.c_str());
  } catch (const bip::interprocess_exception& e) {
    throw OutputError(file.string(), std::string("cannot be opened for locking: ") + e.what());
  }
}

/// The acquisition the child `ct4d run` works on.
struct Job {
  fs::path acq;
  std::string name;
  pid_t pid = -1;
  std::chrono::steady_clock::time_point t0;
  bool stopping = false;  ///< the service is stopping: SIGTERM sent to the child
};

class Service {
 public:
  Service(const Context& ctx, const WatchArgs& a, fs::path inbox, fs::path out)
      : ctx_(ctx), a_(a), inbox_(std::move(inbox)), out_(std::move(out)), signals_(io_, SIGTERM, SIGINT),
        children_(io_, SIGCHLD), poll_(io_), soon_(io_), kill_timer_(io_), notify_(io_) {
    const fs::path meta = inbox_ / ".ct4d";
    claimed_ = meta / "claimed" / a.name;
    done_ = meta / "done";
    quarantine_ = meta / "quarantine";
    logs_ = out_ / "logs";
    journal_file_ = out_ / "journal.jsonl";
    std::error_code ec;
    for (const auto& d : {claimed_, done_, quarantine_, logs_}) {
      fs::create_directories(d, ec);
      if (ec) throw ConfigError("inbox/--out", d.string(), "cannot be made a folder: " + ec.message());
    }
    const fs::path mine = meta / "claimed" / (a.name + ".lock");
    name_lock_ = open_lock(mine);
    if (!name_lock_->try_lock())
      throw ConfigError("--name", a.name, "another ct4d watch of that name runs on " + inbox_.string() + " (it holds " +
                                              mine.string() + ")");
    claim_lock_ = open_lock(meta / "claim.lock");
  }

  int run() {
    journal(journal_file_, {{"event", "service start"}, {"service", a_.name}, {"inbox", inbox_.string()},
                            {"pid", static_cast<long>(::getpid())}});
    // What this service had claimed when it stopped: resumed first.
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(claimed_, ec)) resume_.push_back(e.path());
    std::sort(resume_.begin(), resume_.end());
    signals_.async_wait([this](const boost::system::error_code& e, int sig) { on_signal(e, sig); });
    children_.async_wait([this](const boost::system::error_code& e, int) { on_child(e); });
    start_inotify();
    guarded([this] { look(); });
    arm_poll();
    io_.run();
    journal(journal_file_, {{"event", "service stop"}, {"service", a_.name}, {"processed", processed_},
                            {"signal", stop_signal_}});
    return 0;
  }

 private:
  /// Runs `body`; an error is logged and journaled, never the end of the service.
  void guarded(const std::function<void()>& body) {
    try {
      body();
    } catch (const std::exception& e) {
      log_error(std::string("watch: ") + e.what());
      try {
        journal(journal_file_, {{"event", "error"}, {"what", e.what()}});
      } catch (const std::exception&) {
      }
    }
  }

  void on_signal(const boost::system::error_code& ec, int sig) {
    if (ec) return;
    signals_.async_wait([this](const boost::system::error_code& e, int s) { on_signal(e, s); });
    stop_signal_ = sig;
    if (!job_) {
      io_.stop();
      return;
    }
    if (job_->stopping) {
      ::kill(job_->pid, SIGKILL);  // a second signal: at once
      return;
    }
    job_->stopping = true;
    ::kill(job_->pid, SIGTERM);  // ct4d run dies at once; its work folder keeps the finished stages
    kill_timer_.expires_after(std::chrono::seconds(5));
    kill_timer_.async_wait([this](const boost::system::error_code& e) {
      if (!e && job_) ::kill(job_->pid, SIGKILL);
    });
  }

  void on_child(const boost::system::error_code& ec) {
    if (ec) return;
    children_.async_wait([this](const boost::system::error_code& e, int) { on_child(e); });
    reap();
  }

  /// Collects the child when it has ended, then looks for the next acquisition.
  void reap() {
    if (!job_) return;
    int status = 0;
    const pid_t r = ::waitpid(job_->pid, &status, WNOHANG);
    if (r == 0 || (r < 0 && errno == EINTR)) return;
    kill_timer_.cancel();
    guarded([&] { finish(r == job_->pid ? status : -1); });
    job_.reset();
    if (stop_signal_) {
      io_.stop();
      return;
    }
    guarded([this] { look(); });
  }

  /// Every poll_s: collect a child whose SIGCHLD went astray, look at the inbox.
  void arm_poll() {
    poll_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(a_.poll_s)));
    poll_.async_wait([this](const boost::system::error_code& e) {
      if (e) return;
      reap();
      guarded([this] { look(); });
      arm_poll();
    });
  }

  /// A look shortly after inotify reports a change (a burst of files makes one look).
  void look_soon() {
    if (soon_armed_) return;
    soon_armed_ = true;
    soon_.expires_after(std::chrono::milliseconds(200));
    soon_.async_wait([this](const boost::system::error_code& e) {
      soon_armed_ = false;
      if (!e) guarded([this] { look(); });
    });
  }

  /// Starts the next acquisition (one it had claimed, else a complete one of the inbox)
  /// unless one runs; with --once, stops when there is none.
  void look() {
    if (stop_signal_ || job_) return;
    std::error_code ec;
    while (!resume_.empty()) {
      const fs::path p = resume_.front();
      resume_.erase(resume_.begin());
      if (fs::exists(p, ec)) return start(p, "resumed after a restart");
    }
    if (auto c = claim_one()) return start(c->first, c->second);
    if (a_.once) io_.stop();
  }

  /// `ct4d run` on a claimed acquisition, in a child process.
  void start(const fs::path& acq, const std::string& how) {
    const std::string name = acq.filename().string();
    const fs::path log = logs_ / (name + ".log");
    journal(journal_file_, {{"event", "start"}, {"acquisition", name}, {"complete_by", how}, {"service", a_.name}});
    const auto args = child_args(acq, name);
    std::fflush(nullptr);
    const pid_t pid = ::fork();
    if (pid < 0) throw OutputError(acq.string(), std::string("fork: ") + std::strerror(errno));
    if (pid == 0) {
      signal(SIGTERM, SIG_DFL);
      signal(SIGINT, SIG_DFL);
      signal(SIGCHLD, SIG_DFL);
      const int fd = ::open(log.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
      if (fd >= 0) {
        ::dup2(fd, 1);
        ::dup2(fd, 2);
      }
      ::closefrom(3);  // the service's locks, inotify and event loop stay its own
      std::vector<char*> argv;
      for (const auto& s : args) argv.push_back(const_cast<char*>(s.c_str()));
      argv.push_back(nullptr);
      ::execv("/proc/self/exe", argv.data());
      ::_exit(127);
    }
    job_ = Job{acq, name, pid, std::chrono::steady_clock::now(), false};
  }

  /// The child has ended (`status` from waitpid; -1: lost): done/, quarantine/ or, when
  /// the service stopped it, still claimed.
  void finish(int status) {
    const Job& j = *job_;
    const fs::path log = logs_ / (j.name + ".log");
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - j.t0).count();
    if (j.stopping) {
      journal(journal_file_, {{"event", "interrupted"}, {"acquisition", j.name}, {"seconds", secs},
                              {"note", "stays claimed; a restart resumes it"}});
      return;
    }
    ++processed_;
    const int rc = status < 0 ? 128
                   : WIFEXITED(status) ? WEXITSTATUS(status)
                                       : 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
    if (rc == 0) {
      const fs::path to = free_name(done_ / j.name);
      fs::rename(j.acq, to);
      journal(journal_file_, {{"event", "done"}, {"acquisition", j.name}, {"seconds", secs},
                              {"out", (out_ / j.name).string()}, {"moved_to", to.string()}});
    } else {
      const fs::path to = free_name(quarantine_ / j.name);
      const std::string reason = reason_of(log, rc);
      write_file_atomic(to.string() + ".reason.txt", reason);
      fs::rename(j.acq, to);
      journal(journal_file_, {{"event", "quarantined"}, {"acquisition", j.name}, {"seconds", secs}, {"exit_code", rc},
                              {"reason", reason.substr(0, reason.find('\n'))}, {"moved_to", to.string()},
                              {"log", log.string()}});
    }
  }

  /// argv of the child: the settings that differ from the defaults, then run.
  std::vector<std::string> child_args(const fs::path& acq, const std::string& name) const {
    std::vector<std::string> v{"ct4d"};
    for (const auto& spec : setting_specs())
      if (ctx_.settings.origin(spec.key) != "default") {
        v.push_back("--set");
        v.push_back(spec.key + "=" + ctx_.settings.value(spec.key));
      }
    v.insert(v.end(), {"run", acq.string(), "--out", (out_ / name).string()});
    if (a_.phantom) v.push_back("--phantom");
    return v;
  }

  /// Claims one complete acquisition (under the claim lock, by an atomic rename into
  /// this service's claim folder); empty when none.
  std::optional<std::pair<fs::path, std::string>> claim_one() {
    std::error_code ec;
    std::vector<fs::path> entries;
    for (const auto& e : fs::directory_iterator(inbox_, ec))
      if (e.is_directory(ec) && e.path().filename().string()[0] != '.') entries.push_back(e.path());
    if (entries.empty()) return std::nullopt;
    std::sort(entries.begin(), entries.end());
    const bip::scoped_lock<bip::file_lock> claim(*claim_lock_);
    for (const auto& e : entries) {
      std::string how;
      if (!fs::exists(e, ec) || !complete(e, a_, &how)) continue;
      const fs::path to = free_name(claimed_ / e.filename());
      if (::rename(e.c_str(), to.c_str()) != 0) continue;  // another service took it
      unwatch(e);
      return std::make_pair(to, how);
    }
    return std::nullopt;
  }

  // --- inotify ------------------------------------------------------------------------

  void start_inotify() {
    const int fd = ::inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
    if (fd < 0) {
      log_info(std::string("watch: no inotify (") + std::strerror(errno) + "): looking at the inbox every " +
               std::to_string(a_.poll_s) + " s");
      return;
    }
    notify_.assign(fd);
    if (!watch(inbox_)) {
      log_info("watch: inotify does not watch " + inbox_.string() + " (" + std::strerror(errno) +
               "): looking at the inbox every " + std::to_string(a_.poll_s) + " s");
      notify_.close();
      return;
    }
    std::error_code ec;
    for (const auto& e : fs::directory_iterator(inbox_, ec))
      if (e.is_directory(ec) && e.path().filename().string()[0] != '.') watch(e.path());
    events_.resize(64 * 1024);
    read_events();
    log_info("watch: inotify on " + inbox_.string() + " and its folders; also looking every " + std::to_string(a_.poll_s) + " s");
  }

  /// Watches one folder (the inbox, or an acquisition for its marker and files).
  bool watch(const fs::path& dir) {
    const int wd = ::inotify_add_watch(notify_.native_handle(), dir.c_str(),
                                       IN_CREATE | IN_MOVED_TO | IN_CLOSE_WRITE | IN_ATTRIB | IN_ONLYDIR);
    if (wd < 0) return false;
    watched_[wd] = dir;
    return true;
  }

  void unwatch(const fs::path& dir) {
    for (auto it = watched_.begin(); it != watched_.end(); ++it)
      if (it->second == dir && dir != inbox_) {
        ::inotify_rm_watch(notify_.native_handle(), it->first);
        watched_.erase(it);
        return;
      }
  }

  void read_events() {
    notify_.async_read_some(asio::buffer(events_), [this](const boost::system::error_code& e, std::size_t n) {
      if (e) {
        if (e != asio::error::operation_aborted)
          log_warn("watch: inotify: " + e.message() + "; looking at the inbox every " + std::to_string(a_.poll_s) + " s");
        return;
      }
      for (std::size_t off = 0; off + sizeof(inotify_event) <= n;) {
        inotify_event ev;
        std::memcpy(&ev, events_.data() + off, sizeof ev);
        const auto it = watched_.find(ev.wd);
        if (ev.mask & IN_IGNORED) {
          if (it != watched_.end()) watched_.erase(it);
        } else if ((ev.mask & IN_ISDIR) && (ev.mask & (IN_CREATE | IN_MOVED_TO)) && ev.len > 0 && it != watched_.end() &&
                   it->second == inbox_) {
          const std::string name(events_.data() + off + sizeof(inotify_event));
          if (!name.empty() && name[0] != '.') watch(inbox_ / name);
        }
        off += sizeof(inotify_event) + ev.len;
      }
      look_soon();
      read_events();
    });
  }

  const Context& ctx_;
  const WatchArgs& a_;
  fs::path inbox_, out_, claimed_, done_, quarantine_, logs_, journal_file_;
  asio::io_context io_;
  asio::signal_set signals_, children_;
  asio::steady_timer poll_, soon_, kill_timer_;
  asio::posix::stream_descriptor notify_;
  std::vector<char> events_;
  std::map<int, fs::path> watched_;
  bool soon_armed_ = false;
  std::unique_ptr<bip::file_lock> name_lock_, claim_lock_;
  std::vector<fs::path> resume_;
  std::optional<Job> job_;
  int stop_signal_ = 0;
  int processed_ = 0;
};

}  // namespace

int run_watch(const Context& ctx, const WatchArgs& a) {
  require_input("inbox", a.inbox, true);
  if (a.out.empty()) throw ConfigError("--out", "", "an output folder is needed");
  if (a.name.empty() || a.name.find('/') != std::string::npos || a.name[0] == '.')
    throw ConfigError("--name", a.name, "a plain folder name");
  const fs::path inbox = fs::absolute(a.inbox).lexically_normal(), out = fs::absolute(a.out).lexically_normal();
  if (paths_overlap(inbox.string(), out.string())) throw ConfigError("--out", out.string(), "overlaps the inbox " + inbox.string());
  Service s(ctx, a, inbox, out);
  return s.run();
}

}  // namespace ct4d::pipeline
