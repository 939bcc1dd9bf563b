// `ct4d bench --case NAME [--out DIR]`: speed against error on the phantom, beside the
// peers. The sweep, the error against the truth, the peers and the table and plot are
// bench/ct4d_bench.py's; this command finds it, hands it this executable, the device,
// the commit of the build and the case, and fails loudly where it cannot run.
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d_commit.h"
#include "log.hpp"

namespace ct4d::pipeline {

namespace fs = std::filesystem;

namespace {

/// The script: CT4D_BENCH_SCRIPT from the environment, else the source tree's (compiled in).
std::string bench_script() {
  const char* env = std::getenv("CT4D_BENCH_SCRIPT");
  return env && *env ? std::string(env) : std::string(CT4D_BENCH_SCRIPT);
}

/// This executable's own path, so that the script times the very build that runs it.
std::string self_path() {
  std::error_code ec;
  const fs::path p = fs::read_symlink("/proc/self/exe", ec);
  if (ec) throw OutputError("/proc/self/exe", "cannot resolve the ct4d executable: " + ec.message());
  return p.string();
}

}  // namespace

int run_bench(const Context& ctx, const BenchArgs& args) {
  const std::string script = bench_script();
  std::error_code ec;
  if (!fs::is_regular_file(script, ec))
    throw ConfigError("CT4D_BENCH_SCRIPT", script, "the benchmark script bench/ct4d_bench.py is not there");
  std::vector<std::string> argv{"python3", script, "--ct4d", self_path(), "--device", to_string(ctx.device),
                                "--commit", CT4D_COMMIT, "--threads", std::to_string(ctx.settings.get_int("threads"))};
  if (args.list) {
    argv.push_back("--list");
  } else {
    if (args.case_name.empty()) throw ConfigError("--case", "", "a case is required (ct4d bench --list names them)");
    argv.insert(argv.end(), {"--case", args.case_name, "--out", args.out.empty() ? "bench-" + args.case_name : args.out});
    if (!args.results.empty()) argv.insert(argv.end(), {"--results", args.results});
    if (args.force) argv.push_back("--force");
  }
  if (!args.list) log_info("bench: case " + args.case_name + " by " + script + " (commit " + CT4D_COMMIT + ")");
  std::vector<char*> cargv;
  for (auto& a : argv) cargv.push_back(a.data());
  cargv.push_back(nullptr);
  std::fflush(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) throw OutputError(script, "cannot start python3 (fork failed)");
  if (pid == 0) {
    ::execvp("python3", cargv.data());
    ::_exit(127);
  }
  int status = 0;
  while (::waitpid(pid, &status, 0) < 0)
    if (errno != EINTR) throw Error("bench: lost the python3 child: " + std::string(std::strerror(errno)));
  if (WIFSIGNALED(status)) throw Error("bench: " + script + " was killed by signal " + std::to_string(WTERMSIG(status)));
  const int rc = WEXITSTATUS(status);
  if (rc == 0) return 0;
  if (rc == 127) throw ConfigError("python3", "", "python3 is not on PATH: ct4d bench needs python3 with numpy");
  if (rc == 2) return 2;  // the script's own usage error, already explained on stderr
  throw Error("bench: " + script + " exited " + std::to_string(rc) + " (see its messages above)");
}

}  // namespace ct4d::pipeline
