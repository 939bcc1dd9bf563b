#pragma once
/// @file real_data.hpp
/// The real files written by other systems (Varian HND, RPM traces, DICOM) that some
/// tests read. They live outside the repository: in the folder CT4D_REAL_DATA names,
/// else in ../shared/data/real beside the checkout. A clone without them skips those
/// tests, naming the folder it looked for; CI (CI=true), which has them, fails instead.

#include <cstdlib>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

namespace ct4d::real_data {

/// True when the suite runs in CI (CI=true, as CI services set it).
inline bool in_ci() {
  const char* c = std::getenv("CI");
  return c && std::string(c) == "true";
}

/// The folder of real files: $CT4D_REAL_DATA when set, else ../shared/data/real
/// beside the source tree.
inline std::string dir() {
  const char* e = std::getenv("CT4D_REAL_DATA");
  if (e && *e) return e;
  return std::string(CT4D_SHARED_DIR) + "/data/real";
}

/// A file under the real-data folder, by its path relative to it ("vxp/x.vxp").
inline std::string file(const std::string& rel) { return dir() + "/" + rel; }

/// Why the real-data folder cannot be used, or empty when it can.
inline std::string missing() {
  const std::string d = dir();
  std::error_code ec;
  if (std::filesystem::is_directory(d, ec)) return {};
  return "real data folder " + d + " is missing (set CT4D_REAL_DATA to the folder that holds hnd/, vxp/ and dicom/)";
}

}  // namespace ct4d::real_data

/// First statement of a test that reads real files: skips the test where the folder is
/// missing, fails it in CI.
#define CT4D_REQUIRE_REAL_DATA()                                                   \
  do {                                                                             \
    const std::string ct4d_missing_ = ::ct4d::real_data::missing();           \
    if (!ct4d_missing_.empty()) {                                                  \
      if (::ct4d::real_data::in_ci()) FAIL() << ct4d_missing_ << "; CI requires it";    \
      GTEST_SKIP() << ct4d_missing_;                                               \
    }                                                                              \
  } while (0)
