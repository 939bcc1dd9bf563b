#include <gtest/gtest.h>

#include "test_util.hpp"

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <sstream>
#include <string>

#include "ct4d/phantom/acquisition.hpp"

namespace fs = std::filesystem;
using namespace ct4d;
using namespace ct4d::phantom;

namespace {


}  // namespace

TEST(PhantomAcquisition, RtkVarianReadersAgreeUpToTheRowOrder) {
  if (std::system("python3 -c 'from itk import RTK' > /dev/null 2>&1") != 0) {
    if (test::references_required()) FAIL() << "itk-rtk not importable by python3; references are required here (scripts/setup.sh)";
    GTEST_SKIP() << "itk-rtk not importable by python3 (scripts/setup.sh installs it)";
  }
  const fs::path d = test::fresh_temp("ct4d_phantom_test", "rtk");
  AcquisitionSpec s = preset("half-fan");
  apply_setting(s, "static", "true");
  s.thorax.orientation_markers = true;
  s.views = 180;
  s.photons_per_pixel = 0;
  s.planning_ct = false;
  s.truth_dvf = false;
  write_acquisition(s, d.string());
  const std::string out = test::shell("python3 " + std::string(CT4D_SOURCE_DIR) + "/tests/phantom_tests/rtk_varian_check.py " +
                              d.string() + " " + (d / "truth/planning_state.mha").string() + " 64 64 48 4 2>&1");
  double offset = NAN, as_written = NAN, flipped = NAN;
  std::stringstream ss(out);
  std::string key;
  double v;
  while (ss >> key >> v) {
    if (key == "offset_x_mm") offset = v;
    if (key == "ncc_as_written") as_written = v;
    if (key == "ncc_rows_flipped") flipped = v;
  }
  // RTK takes the detector shift, the angles and the columns as written; it takes HND
  // row 0 as the lowest v while the OBI (and the phantom) store the most superior row
  // first, so its image is mirrored superior-inferior and otherwise exact.
  EXPECT_NEAR(offset, 148.0, 1e-9) << out;
  EXPECT_GT(flipped, 0.98) << out;
  EXPECT_LT(as_written, flipped - 0.05) << out;
  fs::remove_all(d);
}
