// Runs the ct4d executable as a user would.
#include <gtest/gtest.h>

#include <array>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include "test_util.hpp"

namespace test = ct4d::test;

namespace {
struct Result {
  int code;
  std::string out;
};
Result run(const std::string& args) {
  const std::string cmd = std::string(CT4D_BIN) + " " + args + " 2>&1";
  Result r{0, ""};
  FILE* p = popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  while (p && fgets(buf.data(), buf.size(), p)) r.out += buf.data();
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}
}  // namespace

TEST(Cli, HelpListsSubcommands) {
  const Result r = run("--help");
  EXPECT_EQ(r.code, 0);
  for (const char* s : {"config", "devices", "--config", "--set", "--device", "--threads", "--log-json"})
    EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
}

TEST(Cli, BadConfigNamesTheKey) {
  const test::TempFolder dir("ct4d_cli", "bad_config");
  std::filesystem::create_directories(dir.path);
  const std::string bad = (dir.path / "bad.yaml").string();
  std::ofstream(bad) << "device: cpu\nrecon:\n  nonsense_key: 3\n";
  const Result r = run("--config " + bad + " config");
  EXPECT_EQ(r.code, 2);
  EXPECT_NE(r.out.find("recon.nonsense_key"), std::string::npos) << r.out;
  const Result m = run("--config /nonexistent/x.yaml config");
  EXPECT_EQ(m.code, 2);
  EXPECT_NE(m.out.find("/nonexistent/x.yaml"), std::string::npos) << m.out;
}

TEST(Cli, JsonLogsAndOverrides) {
  const Result r = run("--log-json --set threads=2 --device cpu config");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("threads: 2"), std::string::npos) << r.out;
  const Result e = run("--log-json --set threads=x config");
  EXPECT_EQ(e.code, 2);
  EXPECT_NE(e.out.find("\"level\":\"error\""), std::string::npos) << e.out;
}

TEST(Cli, DevicesReportsWithoutCrashing) {
  const Result r = run("--device cpu devices");
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("\"cuda_available\""), std::string::npos) << r.out;
}
