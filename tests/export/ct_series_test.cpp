#include <gtest/gtest.h>

#include "test_util.hpp"

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <set>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"

namespace fs = std::filesystem;
using namespace ct4d;

namespace {

Volume test_volume() {
  Volume v(20, 16, 6, {0.8, 0.9, 2.5}, {-10.5, 20.25, -30});
  for (std::int64_t k = 0; k < 6; ++k)
    for (std::int64_t j = 0; j < 16; ++j)
      for (std::int64_t i = 0; i < 20; ++i) v.at(i, j, k) = static_cast<float>(-1000 + 37 * i + 11 * j + 300 * k);
  return v;
}

}  // namespace

TEST(ExportCtSeries, WritesSlicesWithGeometryAndHu) {
  const fs::path dir = test::fresh_temp("ct4d_export_test", "series");
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  o.series_description = "CT 30%";
  for (int k = 0; k < 6; ++k) o.acquisition_time_s.push_back(36000.0 + 0.5 * k);
  const Volume v = test_volume();
  const auto r = exporter::write_ct_series(v, dir.string(), o);
  ASSERT_EQ(r.files.size(), 6u);
  EXPECT_EQ(r.clamped_voxels, 0);
  // No staging folder left behind.
  for (const auto& e : fs::directory_iterator(dir.parent_path()))
    EXPECT_EQ(e.path().filename().string().find("." + dir.filename().string() + ".partial"), std::string::npos);
  for (int k = 0; k < 6; ++k) {
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(r.files[static_cast<std::size_t>(k)].c_str()).good());
    DcmDataset* d = ff.getDataset();
    Float64 x = 0, y = 0, z = 0, ps0 = 0, ps1 = 0, slope = 0, icpt = 0;
    d->findAndGetFloat64(DCM_ImagePositionPatient, x, 0);
    d->findAndGetFloat64(DCM_ImagePositionPatient, y, 1);
    d->findAndGetFloat64(DCM_ImagePositionPatient, z, 2);
    EXPECT_NEAR(x, -10.5, 1e-6);
    EXPECT_NEAR(y, 20.25, 1e-6);
    EXPECT_NEAR(z, -30 + 2.5 * k, 1e-6);
    d->findAndGetFloat64(DCM_PixelSpacing, ps0, 0);
    d->findAndGetFloat64(DCM_PixelSpacing, ps1, 1);
    EXPECT_NEAR(ps0, 0.9, 1e-9);  // row spacing (between rows = y)
    EXPECT_NEAR(ps1, 0.8, 1e-9);
    d->findAndGetFloat64(DCM_RescaleSlope, slope);
    d->findAndGetFloat64(DCM_RescaleIntercept, icpt);
    const Uint16* px = nullptr;
    ASSERT_TRUE(d->findAndGetUint16Array(DCM_PixelData, px).good());
    for (int j = 0; j < 16; j += 5)
      for (int i = 0; i < 20; i += 3) EXPECT_NEAR(px[i + 20 * j] * slope + icpt, v.at(i, j, k), 0.5);
    OFString s;
    d->findAndGetOFString(DCM_BodyPartExamined, s);
    EXPECT_EQ(s, "CHEST");
    d->findAndGetOFString(DCM_FrameOfReferenceUID, s);
    EXPECT_EQ(std::string(s.c_str()), o.frame_of_reference_uid);
    d->findAndGetOFString(DCM_AcquisitionTime, s);
    EXPECT_NEAR(std::stod(std::string(s.c_str()).substr(4)), 0.5 * k, 1e-6);  // 10:00:SS.ffffff
  }
  // dciodvfy: no errors (warnings allowed). pydicom: rescaled HU and positions.
  if (!test::shell("command -v dciodvfy").empty()) {
    const std::string out = test::shell("dciodvfy " + r.files[0] + " 2>&1");
    EXPECT_EQ(out.find("Error"), std::string::npos) << out;
  }
  if (test::shell("python3 -c 'import pydicom' 2>&1").empty()) {
    const std::string py =
        "import pydicom,glob,sys\n"
        "fs=sorted(glob.glob('" + dir.string() + "/*.dcm'))\n"
        "ds=[pydicom.dcmread(f) for f in fs]\n"
        "ds.sort(key=lambda d: float(d.ImagePositionPatient[2]))\n"
        "a=ds[2].pixel_array*float(ds[2].RescaleSlope)+float(ds[2].RescaleIntercept)\n"
        "print(len(ds), a.shape[0], a.shape[1], a[3,4], ds[0].SeriesDescription, ds[5].AcquisitionTime)\n";
    std::ofstream(dir / "check.py") << py;
    const std::string out = test::shell("python3 " + (dir / "check.py").string() + " 2>&1");
    // Row 3, column 4 of slice 2: -1000 + 37*4 + 11*3 + 600 = -219.
    EXPECT_EQ(out, "6 16 20 -219.0 CT 30% 100002.500000\n") << out;
  }
  fs::remove_all(dir);
}

TEST(ExportCtSeries, RefusesBadUidsAndNonEmptyTarget) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = "1.2.3";
  o.frame_of_reference_uid = "not-a-uid";
  const fs::path dir = test::fresh_temp("ct4d_export_test", "bad");
  EXPECT_THROW(exporter::write_ct_series(test_volume(), dir.string(), o), InvalidArgument);
  o.frame_of_reference_uid = "1.2.4";
  fs::create_directories(dir);
  std::ofstream(dir / "other.txt") << "x";
  EXPECT_THROW(exporter::write_ct_series(test_volume(), dir.string(), o), InvalidArgument);
  fs::remove_all(dir);
}

TEST(ExportCtSeries, ClampsAndCountsOutOfRange) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  Volume v = test_volume();
  v.at(0, 0, 0) = -3000;
  v.at(1, 0, 0) = 70000;
  const fs::path dir = test::fresh_temp("ct4d_export_test", "clamp");
  const auto r = exporter::write_ct_series(v, dir.string(), o);
  EXPECT_EQ(r.clamped_voxels, 2);
  fs::remove_all(dir);
}

TEST(ExportCtSeries, RefusesNonFiniteVoxelsNamingHowManyAndWhere) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  Volume v = test_volume();
  v.at(3, 2, 4) = std::nanf("");
  v.at(5, 2, 4) = INFINITY;
  v.at(0, 0, 5) = -INFINITY;
  const exporter::NonFinite nf = exporter::find_non_finite(v);
  EXPECT_EQ(nf.count, 3);
  EXPECT_EQ(nf.first, (std::array<std::int64_t, 3>{3, 2, 4}));
  const fs::path dir = test::fresh_temp("ct4d_export_test", "nonfinite");
  try {
    exporter::write_ct_series(v, dir.string(), o);
    ADD_FAILURE() << "a volume with NaN and Inf voxels was exported";
  } catch (const InvalidArgument& e) {
    EXPECT_NE(std::string(e.what()).find("3 voxels"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("3,2,4"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(dir));
  for (const auto& e : fs::directory_iterator(dir.parent_path()))
    EXPECT_EQ(e.path().filename().string().find("." + dir.filename().string() + ".partial"), std::string::npos);
}

TEST(ExportCtSeries, PhaseSeriesShareStudyAndFrameOfReference) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  o.series_number = 100;
  const fs::path dir = test::fresh_temp("ct4d_export_test", "phases");
  const Volume v = test_volume();
  // The bins come with the volumes, in any order: never from their position.
  const std::vector<int> bins = {5, 0, 7, 2};
  std::vector<exporter::PhaseSeries> phases;
  for (int b : bins) phases.push_back({&v, b, "CT " + std::to_string(10 * b) + "% FDK"});
  const auto r = exporter::write_phase_series(phases, dir.string(), o);
  ASSERT_EQ(r.size(), 4u);
  std::set<std::string> series;
  for (std::size_t k = 0; k < bins.size(); ++k) {
    const int b = bins[k];
    series.insert(r[k].series_instance_uid);
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(r[k].files[0].c_str()).good());
    OFString desc, study, fr, num;
    ff.getDataset()->findAndGetOFString(DCM_SeriesDescription, desc);
    ff.getDataset()->findAndGetOFString(DCM_StudyInstanceUID, study);
    ff.getDataset()->findAndGetOFString(DCM_FrameOfReferenceUID, fr);
    ff.getDataset()->findAndGetOFString(DCM_SeriesNumber, num);
    EXPECT_EQ(std::string(desc.c_str()), "CT " + std::to_string(10 * b) + "% FDK");
    EXPECT_EQ(std::string(study.c_str()), o.study_instance_uid);
    EXPECT_EQ(std::string(fr.c_str()), o.frame_of_reference_uid);
    EXPECT_EQ(std::string(num.c_str()), std::to_string(100 + b));
    EXPECT_EQ(fs::path(r[k].dir).filename().string(), "phase_0" + std::to_string(b));
  }
  EXPECT_EQ(series.size(), 4u);
  const fs::path dup = test::fresh_temp("ct4d_export_test", "dup");
  EXPECT_THROW(exporter::write_phase_series({{&v, 3, "CT 30%"}, {&v, 3, "CT 30%"}}, dup.string(), o), InvalidArgument);
  EXPECT_FALSE(fs::exists(dup / "phase_03"));
  fs::remove_all(dir);
  fs::remove_all(dup);
}

TEST(ExportCtSeries, PatientAndStudyFromTheOptions) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  o.patient_name = "DOE^JANE";
  o.patient_id = "12345";
  o.patient_birth_date = "19600101";
  o.patient_sex = "F";
  o.accession_number = "A77";
  o.patient_position = "FFS";
  const fs::path dir = test::fresh_temp("ct4d_export_test", "identity");
  const auto r = exporter::write_ct_series(test_volume(), (dir / "s").string(), o);
  DcmFileFormat ff;
  ASSERT_TRUE(ff.loadFile(r.files[0].c_str()).good());
  auto str = [&](const DcmTagKey& t) {
    OFString x;
    ff.getDataset()->findAndGetOFString(t, x);
    return std::string(x.c_str());
  };
  EXPECT_EQ(str(DCM_PatientName), "DOE^JANE");
  EXPECT_EQ(str(DCM_PatientID), "12345");
  EXPECT_EQ(str(DCM_PatientBirthDate), "19600101");
  EXPECT_EQ(str(DCM_PatientSex), "F");
  EXPECT_EQ(str(DCM_AccessionNumber), "A77");
  EXPECT_EQ(str(DCM_PatientPosition), "FFS");
  fs::remove_all(dir);
}
