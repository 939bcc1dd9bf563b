// Deformation fields as DICOM Deformable Spatial Registration objects: checked against
// the standard by dciodvfy and read back by pydicom and DCMTK.
#include <gtest/gtest.h>

#include "test_util.hpp"

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"

namespace fs = std::filesystem;
using namespace ct4d;

namespace {

struct Fixture {
  Volume grid{6, 5, 4, {2.0, 2.5, 3.0}, {-5, 7.5, -12}};
  std::vector<float> dvf;
  exporter::RegistrationOptions opt;
  Fixture() {
    for (std::size_t n = 0; n < grid.voxel_count(); ++n) {
      dvf.push_back(0.1f * static_cast<float>(n));
      dvf.push_back(-0.2f * static_cast<float>(n % 7));
      dvf.push_back(1.5f);
    }
    opt.identity.study_instance_uid = exporter::new_uid();
    opt.identity.frame_of_reference_uid = exporter::new_uid();
    opt.identity.study_date = "20260102";
    opt.identity.study_time = "101500";
    opt.identity.software_versions = "ct4d test";
    opt.source_frame_of_reference_uid = opt.identity.frame_of_reference_uid;
    opt.source_series_instance_uid = exporter::new_uid();
    opt.source_sop_instance_uids = {exporter::new_uid(), exporter::new_uid()};
    opt.registered_series_instance_uid = exporter::new_uid();
    opt.registered_sop_instance_uids = {exporter::new_uid()};
    opt.content_description = "prior -> CT 30%";
    opt.comment = "restore field: phase(x) = prior(x + D(x))";
  }
};

}  // namespace

TEST(ExportRegistration, WritesAStandardObjectThatReadsBack) {
  Fixture f;
  const fs::path dir = test::fresh_temp("ct4d_export_reg", "ok");
  fs::create_directories(dir);
  const std::string path = (dir / "REG_03.dcm").string();
  const auto r = exporter::write_deformable_registration(f.grid, f.dvf, path, f.opt);
  ASSERT_TRUE(fs::exists(path));
  for (const auto& e : fs::directory_iterator(dir)) EXPECT_EQ(e.path().string(), path);  // no temporary left
  DcmFileFormat ff;
  ASSERT_TRUE(ff.loadFile(path.c_str()).good());
  DcmItem* reg = nullptr;
  ASSERT_TRUE(ff.getDataset()->findAndGetSequenceItem(DCM_DeformableRegistrationSequence, reg, 0).good());
  DcmItem* g = nullptr;
  ASSERT_TRUE(reg->findAndGetSequenceItem(DCM_DeformableRegistrationGridSequence, g, 0).good());
  const Float32* v = nullptr;
  unsigned long n = 0;
  ASSERT_TRUE(g->findAndGetFloat32Array(DCM_VectorGridData, v, &n).good());
  ASSERT_EQ(n, f.dvf.size());
  for (unsigned long k = 0; k < n; ++k) EXPECT_EQ(v[k], f.dvf[k]) << k;
  Uint32 dim = 0;
  g->findAndGetUint32(DCM_GridDimensions, dim, 1);
  EXPECT_EQ(dim, 5u);
  if (test::have_program("dciodvfy")) {
    const std::string out = test::shell("dciodvfy " + path + " 2>&1");
    EXPECT_EQ(out.find("Error"), std::string::npos) << out;
    std::cout << "dciodvfy on the registration object:\n" << out;
  }
  if (test::shell("python3 -c 'import pydicom, numpy' 2>&1").empty()) {
    std::ofstream(dir / "check.py")
        << "import pydicom, numpy\n"
           "d = pydicom.dcmread('" << path << "')\n"
           "g = d.DeformableRegistrationSequence[0].DeformableRegistrationGridSequence[0]\n"
           "v = numpy.frombuffer(g.VectorGridData, dtype='<f4').reshape(4, 5, 6, 3)\n"
           "print(d.Modality, [int(x) for x in g.GridDimensions], [float(x) for x in g.GridResolution],\n"
           "      round(float(v[0, 0, 1, 0]), 4), round(float(v[3, 4, 5, 2]), 4),\n"
           "      d.FrameOfReferenceUID == d.DeformableRegistrationSequence[0].SourceFrameOfReferenceUID,\n"
           "      len(d.DeformableRegistrationSequence[0].ReferencedImageSequence))\n";
    EXPECT_EQ(test::shell("python3 " + (dir / "check.py").string() + " 2>&1"),
              "REG [6, 5, 4] [2.0, 2.5, 3.0] 0.1 1.5 True 2\n");
  } else if (test::references_required()) {
    ADD_FAILURE() << "pydicom is missing";
  }
  EXPECT_EQ(r.file, path);
  fs::remove_all(dir);
}

// A phase exported without its prior (ct4d run exports one phase at a time): no source
// images to reference, and dciodvfy still finds no error (no Common Instance Reference
// listing images that nothing in the object refers to).
TEST(ExportRegistration, WithoutTheSourceImagesIsStillStandard) {
  Fixture f;
  f.opt.source_series_instance_uid.clear();
  f.opt.source_sop_instance_uids.clear();
  const fs::path dir = test::fresh_temp("ct4d_export_reg", "nosource");
  fs::create_directories(dir);
  const std::string path = (dir / "REG_01.dcm").string();
  exporter::write_deformable_registration(f.grid, f.dvf, path, f.opt);
  if (test::have_program("dciodvfy")) {
    const std::string out = test::shell("dciodvfy " + path + " 2>&1");
    EXPECT_EQ(out.find("Error"), std::string::npos) << out;
  } else if (test::references_required()) {
    ADD_FAILURE() << "dciodvfy is missing";
  }
  fs::remove_all(dir);
}

TEST(ExportRegistration, RefusesABadField) {
  Fixture f;
  const fs::path dir = test::fresh_temp("ct4d_export_reg", "bad");
  fs::create_directories(dir);
  const std::string path = (dir / "REG.dcm").string();
  std::vector<float> shortf(f.dvf.begin(), f.dvf.end() - 3);
  EXPECT_THROW(exporter::write_deformable_registration(f.grid, shortf, path, f.opt), InvalidArgument);
  std::vector<float> nan = f.dvf;
  nan[7] = std::nanf("");
  EXPECT_THROW(exporter::write_deformable_registration(f.grid, nan, path, f.opt), InvalidArgument);
  exporter::RegistrationOptions o = f.opt;
  o.source_frame_of_reference_uid = "x";
  EXPECT_THROW(exporter::write_deformable_registration(f.grid, f.dvf, path, o), InvalidArgument);
  EXPECT_TRUE(fs::is_empty(dir));
  fs::remove_all(dir);
}
