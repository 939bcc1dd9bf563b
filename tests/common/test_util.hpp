#pragma once
/// @file test_util.hpp
/// Small helpers the test binaries share: run a shell command, make a fresh folder.

#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>

namespace ct4d::test {

/// Standard output of a shell command (append "2>&1" for its errors too).
inline std::string shell(const std::string& cmd) {
  std::string out;
  std::unique_ptr<FILE, int (*)(FILE*)> f(popen(cmd.c_str(), "r"), pclose);
  if (!f) return out;
  std::array<char, 4096> b;
  while (fgets(b.data(), b.size(), f.get())) out += b.data();
  return out;
}

/// An empty folder path under the system temporary folder, unique to this process;
/// anything left there by an earlier run is removed. The folder itself is not created.
inline std::filesystem::path fresh_temp(const std::string& prefix, const std::string& name) {
  std::filesystem::path p =
      std::filesystem::temp_directory_path() / (prefix + "_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(p);
  return p;
}

/// A fresh_temp folder removed again when it goes out of scope: for a fixture a whole test
/// binary shares (a function-local static), which would otherwise stay behind after every
/// run (ctest starts one process per test, so one folder each).
struct TempFolder {
  std::filesystem::path path;
  TempFolder(const std::string& prefix, const std::string& name) : path(fresh_temp(prefix, name)) {}
  TempFolder(const TempFolder&) = delete;
  TempFolder& operator=(const TempFolder&) = delete;
  ~TempFolder() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
};

/// True where a missing independent reference (itk-rtk, pydicom) fails a test instead
/// of skipping it: in CI (CI=true) and where CT4D_REQUIRE_REFERENCES=1 (the GPU script).
/// tests/common/reference.py says the same to the Python checks.
inline bool references_required() {
  const char* ci = std::getenv("CI");
  const char* req = std::getenv("CT4D_REQUIRE_REFERENCES");
  return (ci && std::string(ci) == "true") || (req && std::string(req) == "1");
}

/// A peer program a test needs (dciodvfy, dcmdump): true when it is on the PATH. Missing,
/// the check is skipped, and where CI=true that is a test failure (scripts/setup.sh
/// installs it).
inline bool have_program(const std::string& prog) {
  if (!shell("command -v " + prog).empty()) return true;
  const char* ci = std::getenv("CI");
  if (ci && std::string(ci) == "true") ADD_FAILURE() << prog << " is missing and CI is true";
  return false;
}

}  // namespace ct4d::test
