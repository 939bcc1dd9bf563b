#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/image_io.hpp"

using namespace ct4d;
namespace fs = std::filesystem;

namespace {
fs::path scratch() { return fs::temp_directory_path() / ("ct4d_io_" + std::to_string(::getpid())); }

fs::path tmpdir() {
  fs::path d = scratch();
  fs::create_directories(d);
  return d;
}

// The test program's scratch folder goes when the program ends.
class RemoveScratch : public ::testing::Environment {
 public:
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(scratch(), ec);
  }
};
const auto* const kRemoveScratch = ::testing::AddGlobalTestEnvironment(new RemoveScratch);
}  // namespace

TEST(ImageIo, VolumeRoundTripMhaAndNrrd) {
  Volume v = Volume::centred(5, 4, 3, {0.5, 0.75, 2.0}, {1, 2, 3});
  for (std::size_t i = 0; i < v.data.size(); ++i) v.data[i] = 0.25f * static_cast<float>(i) - 3.f;
  for (const char* ext : {".mha", ".nrrd"}) {
    const std::string p = (tmpdir() / (std::string("v") + ext)).string();
    write_volume(p, v);
    const Volume w = read_volume(p);
    EXPECT_TRUE(w.same_grid(v)) << ext;
    EXPECT_EQ(w.data, v.data) << ext;
    for (const auto& e : fs::directory_iterator(tmpdir()))
      EXPECT_EQ(e.path().filename().string().rfind(".part", 0), std::string::npos) << "left " << e.path();
  }
}

TEST(ImageIo, ProjectionsRoundTrip) {
  ProjectionStack s;
  s.geometry.detector = DetectorGrid::centred(6, 4, 0.776, 0.776);
  s.geometry.views.resize(3);
  s.allocate(1.5f);
  s.view(2)[5] = 7.f;
  const std::string p = (tmpdir() / "p.mha").string();
  write_projections(p, s);
  const ProjectionStack t = read_projections(p);
  EXPECT_EQ(t.nu(), 6);
  EXPECT_EQ(t.nv(), 4);
  EXPECT_EQ(t.count(), 3);
  EXPECT_NEAR(t.geometry.detector.origin_u_mm, s.geometry.detector.origin_u_mm, 1e-9);
  EXPECT_EQ(t.data, s.data);
}

TEST(ImageIo, ErrorsNameTheFile) {
  const std::string missing = (tmpdir() / "nope.mha").string();
  try {
    read_volume(missing);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), missing);
  }
  const std::string bad = (tmpdir() / "bad.mha").string();
  std::ofstream(bad) << "ObjectType = Image\nNDims = 3\nDimSize = 100000 100000 100000\nElementType = MET_FLOAT\n"
                        "ElementDataFile = LOCAL\n";
  EXPECT_THROW(read_volume(bad), InputError);
  Volume v = Volume::centred(2, 2, 2, {1, 1, 1});
  EXPECT_THROW(write_volume((tmpdir() / "v.png").string(), v), InvalidArgument);
}

TEST(ImageIo, TagsTravelInTheHeader) {
  Volume v = Volume::centred(3, 3, 2, {1, 1, 1});
  const ImageTags tags = {{"ct4d_kind", "fdk"}, {"ct4d_bin", "3"}, {"ct4d_patient_name", "DOE^JANE"}};
  for (const char* ext : {".mha", ".nrrd"}) {
    const std::string p = (tmpdir() / (std::string("tagged") + ext)).string();
    write_volume(p, v, tags);
    const ImageTags back = read_image_tags(p);
    for (const auto& [k, val] : tags) {
      ASSERT_TRUE(back.count(k)) << ext << " lost " << k;
      EXPECT_EQ(back.at(k), val) << ext;
    }
    EXPECT_EQ(read_volume(p).data, v.data) << ext;
    const std::string plain = (tmpdir() / (std::string("plain") + ext)).string();
    write_volume(plain, v);
    EXPECT_EQ(read_image_tags(plain).count("ct4d_kind"), 0u) << ext;
  }
  EXPECT_THROW(write_volume((tmpdir() / "bad.mha").string(), v, {{"bad key", "x"}}), InvalidArgument);
  EXPECT_THROW(write_volume((tmpdir() / "bad.mha").string(), v, {{"k", "two\nlines"}}), InvalidArgument);
}
