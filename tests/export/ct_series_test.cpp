#include <gtest/gtest.h>

#include "test_util.hpp"

#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <set>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"
#include "ct4d/image_io.hpp"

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
    const Uint16* raw = nullptr;
    ASSERT_TRUE(d->findAndGetUint16Array(DCM_PixelData, raw).good());
    const Sint16* px = reinterpret_cast<const Sint16*>(raw);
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
  v.at(0, 0, 0) = -40000;
  v.at(1, 0, 0) = 70000;
  v.at(2, 0, 0) = 40000;
  v.at(3, 0, 0) = -3000;  // storable: signed 16 bit, intercept 0
  const fs::path dir = test::fresh_temp("ct4d_export_test", "clamp");
  const auto r = exporter::write_ct_series(v, dir.string(), o);
  EXPECT_EQ(r.clamped_voxels, 3);
  EXPECT_EQ(r.clamped_low, 1);
  EXPECT_EQ(r.clamped_high, 2);
  DcmFileFormat ff;
  ASSERT_TRUE(ff.loadFile(r.files[0].c_str()).good());
  const Uint16* raw = nullptr;
  ASSERT_TRUE(ff.getDataset()->findAndGetUint16Array(DCM_PixelData, raw).good());
  const Sint16* px = reinterpret_cast<const Sint16*>(raw);
  EXPECT_EQ(px[0], -32768);
  EXPECT_EQ(px[1], 32767);
  EXPECT_EQ(px[3], -3000);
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

namespace {

std::string dcm_string(const std::string& file, const DcmTagKey& t) {
  DcmFileFormat ff;
  if (ff.loadFile(file.c_str()).bad()) return "(unreadable)";
  OFString s;
  ff.getDataset()->findAndGetOFStringArray(t, s);
  return s.c_str();
}

}  // namespace

TEST(ExportCtSeries, EquipmentDerivationWindowsPhaseAndUidRoot) {
  exporter::CtSeriesOptions o;
  o.uid_root = "1.2.826.0.1.3680043.9";
  o.study_instance_uid = exporter::new_uid(o.uid_root);
  o.frame_of_reference_uid = exporter::new_uid(o.uid_root);
  o.software_versions = "ct4d 0.1.0";
  o.derivation_description = "B-spline restore of the full-scan FDK; restore.mu=0.05";
  const fs::path dir = test::fresh_temp("ct4d_export_test", "equipment");
  const auto r = exporter::write_ct_series(test_volume(), dir.string(), o);
  const std::string f = r.files[2];
  EXPECT_EQ(dcm_string(f, DCM_ImageType), "DERIVED\\SECONDARY\\AXIAL");
  EXPECT_EQ(dcm_string(f, DCM_Manufacturer), "ct4d");
  EXPECT_EQ(dcm_string(f, DCM_ManufacturerModelName), "ct4d 4D CBCT");
  EXPECT_EQ(dcm_string(f, DCM_SoftwareVersions), "ct4d 0.1.0");
  EXPECT_EQ(dcm_string(f, DCM_DerivationDescription), o.derivation_description);
  EXPECT_EQ(dcm_string(f, DCM_WindowCenter), "40\\-600\\400");
  EXPECT_EQ(dcm_string(f, DCM_WindowWidth), "400\\1500\\1800");
  EXPECT_EQ(dcm_string(f, DCM_WindowCenterWidthExplanation), "SOFT TISSUE\\LUNG\\BONE");
  EXPECT_EQ(dcm_string(f, DCM_NominalPercentageOfRespiratoryPhase), "");  // not in the CT Image IOD
  for (const DcmTagKey& t : {DCM_SeriesInstanceUID, DCM_SOPInstanceUID})
    EXPECT_EQ(dcm_string(f, t).rfind(o.uid_root + ".", 0), 0u) << dcm_string(f, t);
  EXPECT_THROW(exporter::new_uid("1.2.03"), InvalidArgument);
  EXPECT_THROW(exporter::new_uid("1.2..3"), InvalidArgument);
  EXPECT_THROW(exporter::new_uid("1.2.3.4.5.6.7.8.9.10.11.12.13.145"), InvalidArgument);  // 33 characters
  const std::string longest = "1.2.826.0.1.3680043.10.999.12345";                      // 32
  std::set<std::string> uids;
  for (int k = 0; k < 2000; ++k) {
    const std::string u = exporter::new_uid(longest);
    EXPECT_LE(u.size(), 64u) << u;
    uids.insert(u);
  }
  EXPECT_EQ(uids.size(), 2000u);
  exporter::CtSeriesOptions bad = o;
  bad.derivation_description.assign(1025, 'x');
  EXPECT_THROW(exporter::write_ct_series(test_volume(), (dir.string() + "_bad"), bad), InvalidArgument);
  fs::remove_all(dir);
}

// Every file written passes dciodvfy without an error (its warnings are printed), dcmdump
// and pydicom read every file, and plastimatch reads the series back to our volume on
// our grid and orientation, within the rounding to integer HU.
TEST(ExportCtSeries, ValidatedAndReadBackByIndependentReaders) {
  const fs::path dir = test::fresh_temp("ct4d_export_test", "readers");
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  o.series_description = "CT 30%";
  o.derivation_description = "test";
  o.software_versions = "ct4d test";
  Volume v(24, 20, 7, {0.8, 0.9, 2.5}, {-10.5, 20.25, -30});
  for (std::int64_t k = 0; k < 7; ++k)
    for (std::int64_t j = 0; j < 20; ++j)
      for (std::int64_t i = 0; i < 24; ++i) v.at(i, j, k) = static_cast<float>(-1100.3 + 41.7 * i + 13.1 * j + 170.2 * k);
  const auto r = exporter::write_ct_series(v, (dir / "series").string(), o);
  ASSERT_EQ(r.files.size(), 7u);
  if (test::have_program("dciodvfy")) {
    std::string warnings;
    for (const auto& f : r.files) {
      const std::string out = test::shell("dciodvfy " + f + " 2>&1");
      EXPECT_EQ(out.find("Error"), std::string::npos) << f << ":\n" << out;
      std::size_t p = 0;
      while ((p = out.find("Warning", p)) != std::string::npos) {
        const std::size_t e = out.find('\n', p);
        warnings += "  " + fs::path(f).filename().string() + ": " + out.substr(p, e - p) + "\n";
        p = e;
      }
    }
    std::cout << "dciodvfy warnings on " << r.files.size() << " files:\n" << (warnings.empty() ? "  none\n" : warnings);
  }
  if (test::have_program("dcmdump")) {
    std::string all;
    for (const auto& f : r.files) all += " " + f;
    EXPECT_EQ(test::shell("dcmdump -q" + all + " >/dev/null 2>&1; echo $?"), "0\n");
  }
  if (test::shell("python3 -c 'import pydicom' 2>&1").empty()) {
    std::ofstream(dir / "check.py") << "import pydicom,glob\n"
                                       "ds=[pydicom.dcmread(f) for f in sorted(glob.glob('"
                                    << (dir / "series").string()
                                    << "/*.dcm'))]\n"
                                       "print(len(ds), len({d.SOPInstanceUID for d in ds}), ds[0].pixel_array.dtype)\n";
    EXPECT_EQ(test::shell("python3 " + (dir / "check.py").string() + " 2>&1"), "7 7 int16\n");
  } else if (test::references_required()) {
    ADD_FAILURE() << "pydicom is missing";
  }
  if (test::have_program("plastimatch")) {
    const std::string mha = (dir / "back.mha").string();
    const std::string out =
        test::shell("plastimatch convert --input " + (dir / "series").string() + " --output-img " + mha + " 2>&1");
    ASSERT_TRUE(fs::exists(mha)) << out;
    const Volume b = read_volume(mha);
    ASSERT_EQ(b.size, v.size);
    for (int a = 0; a < 3; ++a) {
      EXPECT_NEAR(b.spacing_mm[a], v.spacing_mm[a], 1e-4) << a;
      EXPECT_NEAR(b.origin_mm[a], v.origin_mm[a], 1e-4) << a;
    }
    for (int a = 0; a < 9; ++a) EXPECT_NEAR(b.direction[a], v.direction[a], 1e-6) << a;
    double worst = 0;
    for (std::size_t n = 0; n < v.voxel_count(); ++n) worst = std::max(worst, std::abs(double(b.data[n]) - v.data[n]));
    EXPECT_LE(worst, 0.5 + 1e-3);
  }
  fs::remove_all(dir);
}

// Text from the planning CT made valid for its VR, and dciodvfy stays clean: a 64-character
// Patient ID passes whole, a backslash in a name (a value separator) becomes '^' and is
// reported, "Müller" in UTF-8 is kept and declared by Specific Character Set ISO_IR 192.
TEST(ExportCtSeries, TextValuesValidForTheirVr) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  o.patient_id = std::string(64, '9');
  o.patient_name = "M\xC3\xBCLLER\\ANNA";
  o.study_description = "Thorax\t4D";
  const fs::path dir = test::fresh_temp("ct4d_export_test", "vr");
  const auto r = exporter::write_ct_series(test_volume(), (dir / "s").string(), o);
  EXPECT_EQ(r.character_set, "ISO_IR 192");
  EXPECT_EQ(r.text_changes.size(), 2u);  // the backslash and the tab, each named
  EXPECT_EQ(dcm_string(r.files[0], DCM_PatientID), std::string(64, '9'));
  EXPECT_EQ(dcm_string(r.files[0], DCM_PatientName), "M\xC3\xBCLLER^ANNA");
  EXPECT_EQ(dcm_string(r.files[0], DCM_SpecificCharacterSet), "ISO_IR 192");
  if (test::have_program("dciodvfy")) {
    const std::string out = test::shell("dciodvfy " + r.files[0] + " 2>&1");
    EXPECT_EQ(out.find("Error"), std::string::npos) << out;
  }
  if (test::shell("python3 -c 'import pydicom' 2>&1").empty()) {
    std::ofstream(dir / "name.py") << "import pydicom\nd = pydicom.dcmread('" << r.files[0]
                                   << "')\nprint(str(d.PatientName) == 'M\\u00fcLLER^ANNA', len(d.PatientID))\n";
    EXPECT_EQ(test::shell("python3 " + (dir / "name.py").string() + " 2>&1"), "True 64\n");
  }
  fs::remove_all(dir);
}
