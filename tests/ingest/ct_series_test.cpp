#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>

#include "ct4d/ingest.hpp"
#include "dicom_test_util.hpp"
#include "test_util.hpp"

using namespace ct4d;
using namespace ct4d::ingest;
namespace fs = std::filesystem;

namespace {

struct SliceSpec {
  double x = -10, y = -20, z = 0;
  std::string series = "1.2.3.9";
  int rows = 6, cols = 5;
  double hu_offset = 0;  ///< added to every pixel (after the rescale)
  std::string patient_id = "PID-7", patient_name = "DOE^JANE", study = "1.2.3.5", position = "FFS";
  // Cine timing (written when not empty).
  std::string acq_datetime, acq_date, acq_time, content_date, content_time;
  std::string sop_class = UID_CTImageStorage, modality = "CT";
};

/// A CT slice whose stored value at (r, c) gives HU = 10*c + 100*r + z + hu_offset.
std::string write_slice(const fs::path& dir, const std::string& name, const SliceSpec& s) {
  DcmFileFormat ff;
  DcmDataset* d = ff.getDataset();
  d->putAndInsertString(DCM_SOPClassUID, s.sop_class.c_str());
  d->putAndInsertString(DCM_SOPInstanceUID, ("1.2.3.4." + std::to_string(std::lround(s.z * 10 + 5000))).c_str());
  d->putAndInsertString(DCM_Modality, s.modality.c_str());
  const std::pair<DcmTagKey, const std::string*> timing[] = {{DCM_AcquisitionDateTime, &s.acq_datetime},
                                                             {DCM_AcquisitionDate, &s.acq_date},
                                                             {DCM_AcquisitionTime, &s.acq_time},
                                                             {DCM_ContentDate, &s.content_date},
                                                             {DCM_ContentTime, &s.content_time}};
  for (const auto& [tag, v] : timing)
    if (!v->empty()) d->putAndInsertString(tag, v->c_str());
  d->putAndInsertString(DCM_SeriesInstanceUID, s.series.c_str());
  d->putAndInsertString(DCM_FrameOfReferenceUID, "1.2.3.7");
  d->putAndInsertString(DCM_PatientID, s.patient_id.c_str());
  d->putAndInsertString(DCM_PatientName, s.patient_name.c_str());
  d->putAndInsertString(DCM_PatientBirthDate, "19600101");
  d->putAndInsertString(DCM_StudyInstanceUID, s.study.c_str());
  d->putAndInsertString(DCM_StudyDate, "20260102");
  d->putAndInsertString(DCM_AccessionNumber, "ACC9");
  if (!s.position.empty()) d->putAndInsertString(DCM_PatientPosition, s.position.c_str());
  char ipp[96];
  std::snprintf(ipp, sizeof ipp, "%g\\%g\\%g", s.x, s.y, s.z);
  d->putAndInsertString(DCM_ImagePositionPatient, ipp);
  d->putAndInsertString(DCM_ImageOrientationPatient, "1\\0\\0\\0\\1\\0");
  d->putAndInsertString(DCM_PixelSpacing, "2\\1.5");  // row spacing 2 (y), column spacing 1.5 (x)
  d->putAndInsertString(DCM_SliceThickness, "2.5");
  d->putAndInsertString(DCM_RescaleSlope, "2");
  d->putAndInsertString(DCM_RescaleIntercept, "-1024");
  std::vector<Uint16> px(static_cast<std::size_t>(s.rows * s.cols));
  for (int r = 0; r < s.rows; ++r)
    for (int c = 0; c < s.cols; ++c)
      px[static_cast<std::size_t>(r * s.cols + c)] =
          static_cast<Uint16>(std::lround((10.0 * c + 100.0 * r + s.z + s.hu_offset + 1024.0) / 2.0));
  ingest::test::put_mono16_pixels(d, s.rows, s.cols, px);
  const std::string p = (dir / name).string();
  EXPECT_TRUE(ff.saveFile(p.c_str(), EXS_LittleEndianExplicit).good());
  return p;
}

struct TempDir {
  fs::path p;
  explicit TempDir(const std::string& n) : p(fs::temp_directory_path() / ("ct4d_ct_" + n + std::to_string(::rand()))) {
    fs::create_directories(p);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(p, ec);
  }
};

CtOptions hu() {
  CtOptions o;
  o.keep_hu = true;
  return o;
}

}  // namespace

TEST(CtSeries, SortedByPositionNotNameWithRescaleAndLpsGrid) {
  TempDir t("sort");
  std::vector<std::string> f;
  // File names run against the positions.
  for (int k = 0; k < 4; ++k) {
    SliceSpec s;
    s.z = 30.0 - 2.5 * k;
    f.push_back(write_slice(t.p, "IMG" + std::to_string(k) + ".dcm", s));
  }
  const PlanningCt ct = read_planning_ct_dir(t.p.string(), hu());
  const Volume& v = ct.volume;
  ASSERT_EQ(v.size[0], 5);
  ASSERT_EQ(v.size[1], 6);
  ASSERT_EQ(v.size[2], 4);
  EXPECT_NEAR(v.spacing_mm[0], 1.5, 1e-12);
  EXPECT_NEAR(v.spacing_mm[1], 2.0, 1e-12);
  EXPECT_NEAR(v.spacing_mm[2], 2.5, 1e-12);
  EXPECT_NEAR(v.origin_mm[2], 22.5, 1e-9);  // the most inferior slice first
  EXPECT_FALSE(ct.report.uneven_spacing);
  EXPECT_EQ(ct.report.frame_of_reference_uid, "1.2.3.7");
  for (int k = 0; k < 4; ++k)
    for (int r = 0; r < 6; ++r)
      for (int c = 0; c < 5; ++c) ASSERT_NEAR(v.at(c, r, k), 10.0 * c + 100.0 * r + 22.5 + 2.5 * k, 1.0);
  const Vec3 p = v.world(4, 5, 3);
  EXPECT_NEAR(p[0], -10 + 4 * 1.5, 1e-9);
  EXPECT_NEAR(p[1], -20 + 5 * 2.0, 1e-9);
  EXPECT_NEAR(p[2], 30.0, 1e-9);
  // Attenuation at the configured water value.
  CtOptions mu;
  mu.mu_water_per_mm = 0.02;
  const PlanningCt m = read_planning_ct(f, mu);
  EXPECT_NEAR(m.volume.at(2, 3, 1), 0.02 * (1 + v.at(2, 3, 1) / 1000.0), 1e-6);
}

TEST(CtSeries, GapsUnevenTiltAndMixedSeriesAreReported) {
  TempDir t("bad");
  std::vector<std::string> f;
  for (double z : {0.0, 2.5, 5.0, 10.0, 12.5}) {  // the slice at 7.5 is missing
    SliceSpec s;
    s.z = z;
    f.push_back(write_slice(t.p, "s" + std::to_string(static_cast<int>(z * 10)) + ".dcm", s));
  }
  try {
    read_planning_ct(f, hu());
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(e.reason().find("missing slice"), std::string::npos) << e.what();
  }
  CtOptions allow = hu();
  allow.allow_missing = true;
  const PlanningCt g = read_planning_ct(f, allow);
  ASSERT_EQ(g.volume.size[2], 6);  // 0..12.5 at 2.5 mm
  ASSERT_EQ(g.report.gaps.size(), 1u);
  EXPECT_NEAR(g.volume.at(0, 0, 3), 7.5, 1.0);  // interpolated

  std::vector<std::string> uneven;
  for (double z : {0.0, 2.5, 5.4, 7.5, 10.0}) {
    SliceSpec s;
    s.z = z;
    uneven.push_back(write_slice(t.p, "u" + std::to_string(static_cast<int>(z * 10)) + ".dcm", s));
  }
  const PlanningCt u = read_planning_ct(uneven, hu());
  EXPECT_TRUE(u.report.uneven_spacing);
  EXPECT_EQ(u.volume.size[2], 5);
  EXPECT_NEAR(u.volume.at(0, 0, 2), 5.0, 1.0);  // resampled onto the 2.5 mm grid

  std::vector<std::string> tilt;
  for (int k = 0; k < 3; ++k) {
    SliceSpec s;
    s.z = 2.5 * k;
    s.y = -20 + 0.5 * k;  // stacked off the normal: gantry tilt
    tilt.push_back(write_slice(t.p, "t" + std::to_string(k) + ".dcm", s));
  }
  EXPECT_THROW(read_planning_ct(tilt, hu()), InputError);
  CtOptions at = hu();
  at.allow_tilt = true;
  const PlanningCt tt = read_planning_ct(tilt, at);
  EXPECT_GT(tt.report.tilt_rad, 0.1);

  SliceSpec other;
  other.z = 20;
  other.series = "1.2.3.10";
  std::vector<std::string> mixed = f;
  mixed.push_back(write_slice(t.p, "other.dcm", other));
  try {
    read_planning_ct(mixed, allow);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(e.field().find("Series Instance UID"), std::string::npos);
  }
  SliceSpec small;
  small.z = 20;
  small.rows = 4;
  std::vector<std::string> sizes = f;
  sizes.push_back(write_slice(t.p, "small.dcm", small));
  EXPECT_THROW(read_planning_ct(sizes, allow), InputError);
}

TEST(CtSeries, CarriesPatientStudyFrameAndPositionAndRefusesAMixture) {
  TempDir t("id");
  std::vector<std::string> f;
  for (int k = 0; k < 3; ++k) {
    SliceSpec s;
    s.z = 2.5 * k;
    f.push_back(write_slice(t.p, "S" + std::to_string(k) + ".dcm", s));
  }
  const DicomIdentity id = read_planning_ct(f, hu()).report.identity;
  EXPECT_EQ(id.patient_id, "PID-7");
  EXPECT_EQ(id.patient_name, "DOE^JANE");
  EXPECT_EQ(id.patient_birth_date, "19600101");
  EXPECT_EQ(id.study_instance_uid, "1.2.3.5");
  EXPECT_EQ(id.study_date, "20260102");
  EXPECT_EQ(id.accession_number, "ACC9");
  EXPECT_EQ(id.frame_of_reference_uid, "1.2.3.7");
  EXPECT_EQ(id.patient_position, "FFS");
  EXPECT_TRUE(id.complete());
  // One slice of another patient (or another position) in the series is an error naming it.
  for (int which = 0; which < 2; ++which) {
    SliceSpec odd;
    odd.z = 7.5;
    (which == 0 ? odd.patient_id : odd.position) = which == 0 ? "OTHER" : "HFS";
    std::vector<std::string> g = f;
    g.push_back(write_slice(t.p, "odd" + std::to_string(which) + ".dcm", odd));
    try {
      read_planning_ct(g, hu());
      ADD_FAILURE() << "mixed identity accepted";
    } catch (const InputError& e) {
      EXPECT_NE(std::string(e.what()).find(which == 0 ? "Patient ID" : "Patient Position"), std::string::npos) << e.what();
    }
  }
}

// ---------------------------------------------------------------------------------
// Cine 4D-CT
// ---------------------------------------------------------------------------------

namespace {
SliceSpec cine(double z, const std::string& date, const std::string& time) {
  SliceSpec s;
  s.z = z;
  s.acq_date = date;
  s.acq_time = time;
  return s;
}
}  // namespace

TEST(CineCt, ReadsHuSpacingAndPositionWithTheCtChecks) {
  TempDir t("cine_basic");
  write_slice(t.p, "a.dcm", cine(4, "20260102", "101500.5"));
  const CineCt c = read_cine_ct_dir(t.p.string());
  ASSERT_EQ(c.images.size(), 1u);
  const CineImage& im = c.images[0];
  EXPECT_EQ(im.nx, 5);
  EXPECT_EQ(im.ny, 6);
  EXPECT_DOUBLE_EQ(im.pixel_spacing_mm[0], 1.5);  // between columns (x)
  EXPECT_DOUBLE_EQ(im.pixel_spacing_mm[1], 2.0);  // between rows (y)
  EXPECT_DOUBLE_EQ(im.slice_location_mm, 4.0);
  EXPECT_DOUBLE_EQ(im.origin_mm[0], -10.0);
  EXPECT_NEAR(im.hu[2 * 5 + 3], 10.0 * 3 + 100.0 * 2 + 4, 1.0);
  EXPECT_NEAR(im.acquisition_time_s, 10 * 3600 + 15 * 60 + 0.5, 1e-6);
  EXPECT_EQ(im.couch_position, -1);
}

TEST(CineCt, ASeriesAcrossMidnightGoesOnPast86400Seconds) {
  {  // dated: the date carries the day over
    TempDir t("cine_midnight");
    write_slice(t.p, "a.dcm", cine(0, "20260103", "000001"));
    write_slice(t.p, "b.dcm", cine(2, "20260102", "235958"));
    write_slice(t.p, "c.dcm", cine(4, "20260102", "235959.5"));
    const CineCt c = read_cine_ct_dir(t.p.string());
    ASSERT_EQ(c.images.size(), 3u);
    EXPECT_NEAR(c.images[0].acquisition_time_s, 86401.0, 1e-6);
    EXPECT_NEAR(c.images[1].acquisition_time_s, 86398.0, 1e-6);
    EXPECT_NEAR(c.images[2].acquisition_time_s, 86399.5, 1e-6);
  }
  {  // undated: unwrapped at the largest gap of the day
    TempDir t("cine_midnight_undated");
    write_slice(t.p, "a.dcm", cine(0, "", "000001"));
    write_slice(t.p, "b.dcm", cine(2, "", "235958"));
    write_slice(t.p, "c.dcm", cine(4, "", "000030"));
    const CineCt c = read_cine_ct_dir(t.p.string());
    EXPECT_NEAR(c.images[0].acquisition_time_s, 86401.0, 1e-6);
    EXPECT_NEAR(c.images[1].acquisition_time_s, 86398.0, 1e-6);
    EXPECT_NEAR(c.images[2].acquisition_time_s, 86430.0, 1e-6);
  }
  {  // undated within one day: the times of day as they are
    TempDir t("cine_day");
    write_slice(t.p, "a.dcm", cine(0, "", "120000"));
    write_slice(t.p, "b.dcm", cine(2, "", "120105"));
    const CineCt c = read_cine_ct_dir(t.p.string());
    EXPECT_NEAR(c.images[0].acquisition_time_s, 43200.0, 1e-6);
    EXPECT_NEAR(c.images[1].acquisition_time_s, 43265.0, 1e-6);
  }
}

TEST(CineCt, TimeFromDateTimeThenAcquisitionThenContent) {
  TempDir t("cine_precedence");
  SliceSpec a = cine(0, "20260102", "090000");
  a.acq_datetime = "20260102100000.25+0100";  // wins over the Acquisition Time; the offset is dropped
  write_slice(t.p, "a.dcm", a);
  SliceSpec b;
  b.z = 2;
  b.content_date = "20260102";
  b.content_time = "100001";
  write_slice(t.p, "b.dcm", b);
  const CineCt c = read_cine_ct_dir(t.p.string());
  ASSERT_EQ(c.images.size(), 2u);
  EXPECT_NEAR(c.images[0].acquisition_time_s, 36000.25, 1e-6);
  EXPECT_NEAR(c.images[1].acquisition_time_s, 36001.0, 1e-6);
}

TEST(CineCt, RefusesAnImageWithoutTimeOrWithABrokenOneNamingFileAndField) {
  auto expect_error = [](const SliceSpec& s, const std::string& field) {
    TempDir t("cine_bad");
    const std::string f = write_slice(t.p, "bad.dcm", s);
    try {
      read_cine_ct_dir(t.p.string());
      ADD_FAILURE() << "no error for " << field;
    } catch (const InputError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find("bad.dcm"), std::string::npos) << m;
      EXPECT_NE(m.find(field), std::string::npos) << m;
    }
  };
  expect_error(SliceSpec{}, "Acquisition Time");
  expect_error(cine(0, "20260102", "25xx00"), "Acquisition Time");
  expect_error(cine(0, "20261340", "100000"), "Acquisition Time");
  SliceSpec dt;
  dt.acq_datetime = "2026010210xx00";
  expect_error(dt, "Acquisition DateTime");
}

TEST(CineCt, SkipsOtherModalitiesAndNonDicomFilesAndSaysWhich) {
  TempDir t("cine_mixed");
  write_slice(t.p, "a.dcm", cine(0, "20260102", "100000"));
  SliceSpec rt = cine(2, "20260102", "100001");
  rt.sop_class = UID_RTImageStorage;
  rt.modality = "RTIMAGE";
  write_slice(t.p, "rt.dcm", rt);
  { std::ofstream(t.p / "notes.txt") << "not DICOM"; }
  const CineCt c = read_cine_ct_dir(t.p.string());
  ASSERT_EQ(c.images.size(), 1u);
  ASSERT_EQ(c.skipped.size(), 1u);
  EXPECT_NE(c.skipped[0].find("rt.dcm"), std::string::npos);
  EXPECT_NE(c.skipped[0].find("RTIMAGE"), std::string::npos);
  // A folder with no CT image at all is an error, not an empty curve.
  TempDir e("cine_none");
  write_slice(e.p, "rt.dcm", rt);
  EXPECT_THROW(read_cine_ct_dir(e.p.string()), InputError);
}

// The length check tells a compressed file from a broken one: RLE-compressed pixel data
// (DCMTK's dcmcrle) is refused as compressed, naming the transfer syntax; the same file
// cut short is refused as a compressed file cut short.
TEST(CtSeries, CompressedPixelDataIsNamedAndACutCompressedFileIsBroken) {
  if (!ct4d::test::have_program("dcmcrle")) GTEST_SKIP() << "dcmcrle (DCMTK) is missing";
  TempDir t("rle");
  SliceSpec s;
  s.rows = 64;
  s.cols = 64;
  const std::string plain = write_slice(t.p, "plain.dcm", s);
  const std::string rle = (t.p / "rle.dcm").string();
  ASSERT_EQ(std::system(("dcmcrle " + plain + " " + rle).c_str()), 0);
  auto refusal = [](const std::string& file) {
    try {
      read_planning_ct({file}, hu());
    } catch (const InputError& e) {
      return std::string(e.what());
    }
    ADD_FAILURE() << file << " was read";
    return std::string();
  };
  {
    const std::string m = refusal(rle);
    EXPECT_NE(m.find("compressed"), std::string::npos) << m;
    EXPECT_NE(m.find("1.2.840.10008.1.2.5"), std::string::npos) << m;  // RLE Lossless
    EXPECT_EQ(m.find("runs past the end"), std::string::npos) << m;
  }
  // Cut 40 bytes off the end: inside the last fragment.
  std::ifstream in(rle, std::ios::binary);
  std::vector<char> bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  ASSERT_GT(bytes.size(), 400u);
  const std::string cut = (t.p / "cut.dcm").string();
  std::ofstream(cut, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size() - 40));
  const std::string m = refusal(cut);
  EXPECT_NE(m.find("cut short"), std::string::npos) << m;
}
