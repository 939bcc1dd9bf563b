#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <memory>

#include <unistd.h>

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>

#include "ct4d/ingest.hpp"
#include "test_encode.hpp"
#include "real_data.hpp"

using namespace ct4d;
using namespace ct4d::ingest;
namespace fs = std::filesystem;

namespace {

struct TempDir {
  fs::path p;
  explicit TempDir(const std::string& name) {
    p = fs::temp_directory_path() / ("ct4d_ingest_" + name + "_" + std::to_string(::getpid()));
    fs::remove_all(p);
    fs::create_directories(p);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(p, ec);
  }
  std::string operator/(const std::string& s) const { return (p / s).string(); }
};

const char* kObiXml =
    "<?xml version=\"1.0\"?>\n<ProjectionInfo><Geometry><CalibratedSAD>1000.5</CalibratedSAD>"
    "<CalibratedSID>1536.2</CalibratedSID><CalibratedDetectorOffsetX>1.5</CalibratedDetectorOffsetX>"
    "<CalibratedDetectorOffsetY>-0.5</CalibratedDetectorOffsetY><DetectorPosLat>148.0</DetectorPosLat>"
    "<FanType>HalfFan</FanType></Geometry></ProjectionInfo>\n";
}  // namespace

TEST(Intensity, LogOfFlatFieldAndRowFlip) {
  // 4x3 image, row 0 (file) = top. I0 = 1000, dark = 0.
  std::vector<float> px = {1000, 1000, 1000, 1000, 500, 500, 500, 500, 250, 250, 250, 250};
  IntensityOptions o;
  o.i0 = 1000;
  std::vector<float> out(12);
  const ViewCorrection c = to_line_integrals(px.data(), 4, 3, o, NAN, NAN, out.data());
  EXPECT_EQ(c.repaired, 0);
  // Output row 0 is the file's last row (inferior end).
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(out[i], std::log(4.0), 1e-6);
    EXPECT_NEAR(out[4 + i], std::log(2.0), 1e-6);
    EXPECT_NEAR(out[8 + i], 0.0, 1e-6);
  }
}

TEST(Intensity, BadPixelsCountedRepairedNeverNaN) {
  const int w = 16, h = 12;
  std::vector<float> px(w * h, 800.f);
  px[5] = 0.f;            // dead
  px[20] = NAN;           // non-finite
  px[21] = INFINITY;      // non-finite
  px[40] = 5.f;           // below dark
  px[41] = 70000.f;       // saturated
  for (int i = 100; i < 103; ++i) px[i] = 0.f;  // small dead cluster
  IntensityOptions o;
  o.dark = 10;
  o.i0 = 1010;
  o.saturation = 65000;
  std::vector<float> out(w * h);
  const ViewCorrection c = to_line_integrals(px.data(), w, h, o, NAN, NAN, out.data());
  EXPECT_EQ(c.dead, 4);
  EXPECT_EQ(c.non_finite, 2);
  EXPECT_EQ(c.below_dark, 1);
  EXPECT_EQ(c.saturated, 1);
  EXPECT_EQ(c.repaired, 8);
  for (float v : out) {
    ASSERT_TRUE(std::isfinite(v));
    EXPECT_NEAR(v, std::log(1000.0 / 790.0), 1e-5);  // repaired from neighbours at 800
  }
  std::vector<float> allbad(w * h, 0.f);
  to_line_integrals(allbad.data(), w, h, o, NAN, NAN, out.data());
  for (float v : out) ASSERT_TRUE(std::isfinite(v));
}

TEST(Intensity, EstimatedI0NormChamberAndBinning) {
  const int w = 40, h = 20;
  std::vector<float> px(w * h, 2000.f);
  for (int y = 5; y < 15; ++y)
    for (int x = 10; x < 30; ++x) px[y * w + x] = 2000.f * std::exp(-1.0f);
  IntensityOptions o;  // I0 estimated from the unattenuated pixels
  std::vector<float> out(w * h);
  ViewCorrection c = to_line_integrals(px.data(), w, h, o, 1200, 1000, out.data());
  EXPECT_NEAR(c.i0, 2000.0, 1e-3);
  EXPECT_NEAR(out[10 * w + 20], 1.0, 1e-5);
  EXPECT_NEAR(out[0], 0.0, 1e-6);
  // Configured I0 with the norm chamber: I0 scales with the view's chamber reading.
  o.i0 = 1000;
  c = to_line_integrals(px.data(), w, h, o, 2000, 1000, out.data());
  EXPECT_NEAR(c.norm_factor, 2.0, 1e-12);
  EXPECT_NEAR(out[0], 0.0, 1e-6);
  // 2x2 binning averages intensities before the log.
  o.binning = 2;
  std::vector<float> ob((w / 2) * (h / 2));
  o.i0 = NAN;
  to_line_integrals(px.data(), w, h, o, NAN, NAN, ob.data());
  EXPECT_NEAR(ob[5 * (w / 2) + 10], 1.0, 1e-5);
  EXPECT_NEAR(ob[0], 0.0, 1e-6);
  // Flood field per pixel.
  IntensityOptions f;
  f.flood.assign(w * h, 2000.f);
  to_line_integrals(px.data(), w, h, f, NAN, NAN, out.data());
  EXPECT_NEAR(out[10 * w + 20], 1.0, 1e-5);
}

TEST(AcquisitionXml, ObiHalfFanOffset) {
  const AcquisitionInfo a = parse_acquisition_xml(kObiXml, "ProjectionInfo.xml");
  EXPECT_EQ(a.kind, "OBI");
  EXPECT_TRUE(a.half_fan);
  EXPECT_NEAR(a.sad_mm, 1000.5, 1e-12);
  EXPECT_NEAR(a.sdd_mm, 1536.2, 1e-12);
  EXPECT_NEAR(a.offset_x_mm, 149.5, 1e-12);
  EXPECT_NEAR(a.offset_y_mm, -0.5, 1e-12);
  std::string full = kObiXml;
  full.replace(full.find("HalfFan"), 7, "FullFan");
  EXPECT_NEAR(parse_acquisition_xml(full, "x.xml").offset_x_mm, 1.5, 1e-12);
  std::string bad = kObiXml;
  bad.replace(bad.find("1000.5"), 6, "abc");
  try {
    parse_acquisition_xml(bad, "bad.xml");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.field(), "CalibratedSAD");
  }
  const AcquisitionInfo t = parse_acquisition_xml(
      "<Scan><SAD>100</SAD><SID>150</SID><ImagerLat>160</ImagerLat><Fan>HalfFan</Fan></Scan>", "Scan.xml");
  EXPECT_EQ(t.kind, "TrueBeam");
  EXPECT_NEAR(t.sad_mm, 1000, 1e-12);
  EXPECT_NEAR(t.offset_x_mm, 160, 1e-12);
}

TEST(Ingest, FolderOfHndWithXmlTraceAndManifest) {
  CT4D_REQUIRE_REAL_DATA();
  TempDir d("folder");
  const std::uint32_t w = 32, h = 24;
  const int P = 12;
  for (int k = 0; k < P; ++k) {
    std::vector<std::uint32_t> p(w * h, 50000);
    for (std::uint32_t y = 0; y < h / 2; ++y) p[y * w + 3] = 20000;  // a mark in the top half (superior)
    p[7] = 0;                                                       // one dead pixel per view
    test::HndFields f;
    f.gantry = 10.0 + 30.0 * k;
    f.gating = 1.56e9 + 0.5 * k;
    f.res_x = f.res_y = 1.0;
    f.idu_lat = 14.8;  // cm: the half-fan shift the XML states
    test::write_bytes(d / ("Proj_" + std::to_string(1000 + k) + ".hnd"), test::encode_hnd(p, w, h, f));
  }
  test::write_text(d / "ProjectionInfo.xml", kObiXml);
  std::ifstream vx(real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp"), std::ios::binary);
  std::ofstream(d / "trace.vxp", std::ios::binary) << vx.rdbuf();
  IngestOptions opt;
  opt.intensity.binning = 2;
  const IngestResult r = ingest_acquisition(d.p.string(), opt);
  ASSERT_EQ(r.stack.count(), P);
  EXPECT_EQ(r.stack.nu(), 16);
  EXPECT_EQ(r.stack.nv(), 12);
  EXPECT_NEAR(r.stack.geometry.detector.spacing_u_mm, 2.0, 1e-12);
  const auto& g = r.stack.geometry.views[3];
  EXPECT_NEAR(g.gantry_angle_rad, (10.0 + 90.0 - 90.0) * kPi / 180.0, 1e-9);
  EXPECT_NEAR(g.sid_mm, 1000.5, 1e-12);
  EXPECT_NEAR(g.projection_offset_x_mm, 149.5, 1e-12);
  ASSERT_EQ(r.stack.time_s.size(), static_cast<std::size_t>(P));
  EXPECT_NEAR(r.stack.time_s[4], 2.0, 1e-6);
  ASSERT_TRUE(r.sync.has_value());
  EXPECT_NEAR(r.sync->view_trace_time_s[0], 227.774, 1e-9);
  for (const auto& c : r.corrections) EXPECT_EQ(c.dead, 1);
  // The mark at file column 3 in the top (superior) half lands in binned column 1,
  // in the upper rows of the stack (row index increases toward superior).
  const float* v0 = r.stack.view(0);
  EXPECT_GT(v0[11 * 16 + 1], 0.2f);
  EXPECT_NEAR(v0[0 * 16 + 1], 0.0f, 1e-4f);
  EXPECT_EQ(r.manifest.files.size(), static_cast<std::size_t>(P + 2));
  const std::string js = r.manifest.to_json();
  EXPECT_NE(js.find("sha256"), std::string::npos);
  EXPECT_NE(js.find("planning CT"), std::string::npos);  // listed as missing
}

TEST(Ingest, RefusesMixedSizesDuplicateAnglesAndTimes) {
  TempDir d("bad");
  auto write = [&](const std::string& name, std::uint32_t w, double gantry, double t) {
    test::HndFields f;
    f.gantry = gantry;
    f.gating = t;
    test::write_bytes(d / name, test::encode_hnd(std::vector<std::uint32_t>(w * 8, 1000), w, 8, f));
  };
  write("a.hnd", 16, 0, 1);
  write("b.hnd", 16, 10, 2);
  write("c.hnd", 20, 20, 3);
  try {
    ingest_projections({d / "a.hnd", d / "b.hnd", d / "c.hnd"}, {});
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), d / "c.hnd");
    EXPECT_EQ(e.field(), "image size");
  }
  write("c.hnd", 16, 10, 3);
  try {
    ingest_projections({d / "a.hnd", d / "b.hnd", d / "c.hnd"}, {});
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.field(), "projection angle");
    EXPECT_NE(e.reason().find("duplicate"), std::string::npos);
  }
  write("c.hnd", 16, 5, 3);
  EXPECT_THROW(ingest_projections({d / "a.hnd", d / "b.hnd", d / "c.hnd"}, {}), InputError);
  write("c.hnd", 16, 20, 1.5);
  try {
    ingest_projections({d / "a.hnd", d / "b.hnd", d / "c.hnd"}, {});
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.field(), "acquisition time");
  }
  write("c.hnd", 16, 20, 3);
  EXPECT_EQ(ingest_projections({d / "a.hnd", d / "b.hnd", d / "c.hnd"}, {}).stack.count(), 3);
}

TEST(Dicom, RealRtImage) {
  CT4D_REQUIRE_REAL_DATA();
  const RawProjection r = read_projection(real_data::file("dicom/mvi_beamcheck_rtimg_example_anon.dcm"));
  EXPECT_EQ(r.format, "DICOM");
  EXPECT_NEAR(r.gantry_deg, 90.0, 1e-9);
  EXPECT_NEAR(r.sdd_mm, 2657.36, 1e-9);
  EXPECT_NEAR(r.sad_mm, 1435.0, 1e-9);
  EXPECT_NEAR(r.pixel_u_mm, 0.4, 1e-12);
  EXPECT_NEAR(r.pixel_v_mm, 0.4, 1e-12);
  EXPECT_GT(r.width, 0);
  EXPECT_EQ(r.pixels.size(), static_cast<std::size_t>(r.width * r.height));
  // RT Image Position -205\205 is the centre of the first pixel: the image is centred.
  EXPECT_NEAR(r.detector_lat_mm, -205 + 0.5 * (r.width - 1) * 0.4, 1e-9);
  const std::string js = describe_file_json(real_data::file("dicom/mvi_beamcheck_rtimg_example_anon.dcm"));
  EXPECT_NE(js.find("RTImageSID"), std::string::npos);
}

TEST(Dicom, RealCtSlice) {
  CT4D_REQUIRE_REAL_DATA();
  CtOptions o;
  o.keep_hu = true;
  const PlanningCt hu = read_planning_ct({real_data::file("dicom/dicompyler_ct.0.dcm")}, o);
  EXPECT_EQ(hu.volume.size[0], 512);
  EXPECT_EQ(hu.volume.size[1], 512);
  EXPECT_EQ(hu.volume.size[2], 1);
  EXPECT_NEAR(hu.volume.spacing_mm[0], 1.074, 1e-3);
  EXPECT_NEAR(hu.volume.spacing_mm[2], 3.0, 1e-9);
  EXPECT_EQ(hu.unit, "HU");
  float lo = 1e9f, hi = -1e9f;
  for (float v : hu.volume.data) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  EXPECT_LE(lo, -900.f);  // air after the rescale
  EXPECT_GE(hi, 100.f);
  const PlanningCt mu = read_planning_ct({real_data::file("dicom/dicompyler_ct.0.dcm")}, {});
  EXPECT_EQ(mu.unit, "1/mm");
  for (std::size_t i = 0; i < mu.volume.data.size(); i += 997)
    EXPECT_NEAR(mu.volume.data[i], std::max(0.0, 0.0195 * (1 + hu.volume.data[i] / 1000.0)), 1e-6);
  // The same slice twice is a duplicate position.
  EXPECT_THROW(read_planning_ct({real_data::file("dicom/dicompyler_ct.0.dcm"),
                                 real_data::file("dicom/dicompyler_ct.0.dcm")}),
               InputError);
  EXPECT_THROW(read_planning_ct({real_data::file("dicom/mvi_beamcheck_rtimg_example_anon.dcm")}), InputError);
}

TEST(Describe, JsonForEveryFormat) {
  CT4D_REQUIRE_REAL_DATA();
  const std::string hnd = describe_file_json(real_data::file("hnd/winkpoke_test_data_1.hnd"));
  EXPECT_NE(hnd.find("\"dCTProjectionAngle\""), std::string::npos);
  EXPECT_NE(hnd.find("\"pixel_max\": 88230"), std::string::npos);
  const std::string vxp = describe_file_json(real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp"));
  EXPECT_NE(vxp.find("\"samples\": 3823"), std::string::npos);
  EXPECT_THROW(describe_file_json(real_data::file("README.md")), InputError);
}

TEST(Ingest, AirScanIsTheFloodImageAndNothingIsMistakenForOne) {
  TempDir d("air");
  fs::create_directories(d.p / "air");
  fs::create_directories(d.p / "repair_log");
  const std::uint32_t w = 8, h = 6;
  std::vector<std::uint32_t> flood(w * h), proj(w * h);
  for (std::uint32_t i = 0; i < w * h; ++i) {
    flood[i] = 60000 + 1000 * (i % w);  // a non-flat flood: per-pixel I0
    proj[i] = flood[i] / 2;
  }
  test::HndFields f;
  test::write_bytes(d / "air/Air_0.hnd", test::encode_hnd(flood, w, h, f));
  for (int k = 0; k < 3; ++k) {
    f.gantry = 10.0 * k;
    f.gating = 100 + k;
    test::write_bytes(d / ("repair_log/Proj_" + std::to_string(k) + ".hnd"), test::encode_hnd(proj, w, h, f));
  }
  IngestOptions o;
  o.intensity.use_norm_chamber = false;
  const IngestResult r = ingest_acquisition(d.p.string(), o);
  ASSERT_EQ(r.stack.count(), 3);  // "repair_log" holds projections, not air scans
  for (float v : r.stack.data) EXPECT_NEAR(v, std::log(2.0), 1e-4);
}

// Settings that turn the scan into repaired pixels or air are errors naming the setting;
// an all-zero view is an error naming its file; many repaired pixels are a warning.
TEST(Ingest, SettingsThatRepairEveryPixelOrMakeAirAreErrors) {
  TempDir d("repair_all");
  const std::uint32_t w = 16, h = 12;
  std::vector<std::string> files;
  auto write = [&](int k, std::uint32_t base) {
    std::vector<std::uint32_t> p(w * h);
    for (std::uint32_t i = 0; i < w * h; ++i) p[i] = base == 0 ? 0 : base + 7 * (i % w);  // 20000..20105
    if (base) p[5 * w + 4] = base / 4;                                                   // one absorbing pixel
    test::HndFields f;
    f.gantry = 10.0 * k;
    f.gating = 100.0 + k;
    const std::string name = d / ("Proj_" + std::to_string(100 + k) + ".hnd");
    test::write_bytes(name, test::encode_hnd(p, w, h, f));
    return name;
  };
  for (int k = 0; k < 6; ++k) files.push_back(write(k, 20000));
  EXPECT_EQ(ingest_projections(files, {}).stack.count(), 6);
  auto config_error_key = [&](const IngestOptions& o) -> std::string {
    try {
      ingest_projections(files, o);
    } catch (const ConfigError& e) {
      return e.key();
    } catch (const std::exception& e) {
      return std::string("other: ") + e.what();
    }
    return "none";
  };
  IngestOptions dark;
  dark.intensity.dark = 30000;  // above every pixel
  EXPECT_EQ(config_error_key(dark), "ingest.dark");
  IngestOptions sat;
  sat.intensity.saturation = 1000;  // below every pixel
  EXPECT_EQ(config_error_key(sat), "ingest.saturation");
  IngestOptions i0;
  i0.intensity.i0 = 10000;  // half the unattenuated intensity: every line integral negative
  EXPECT_EQ(config_error_key(i0), "ingest.i0");
  i0.intensity.i0 = 20200;  // a right I0 passes
  EXPECT_EQ(config_error_key(i0), "none");
  // More than half of the scan at or below the dark level, though no view entirely.
  IngestOptions half;
  half.intensity.dark = 20060;
  EXPECT_EQ(config_error_key(half), "ingest.dark");
  // One all-zero view: an input error naming it.
  files.push_back(write(6, 0));
  try {
    ingest_projections(files, {});
    ADD_FAILURE() << "an all-zero view was ingested as air";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), files.back());
    EXPECT_EQ(e.field(), "pixels");
  }
}

TEST(Ingest, ManyRepairedPixelsAreAWarning) {
  TempDir d("repair_some");
  const std::uint32_t w = 16, h = 12;
  for (int k = 0; k < 4; ++k) {
    std::vector<std::uint32_t> p(w * h, 30000);
    for (std::uint32_t x = 0; x < w; ++x) p[3 * w + x] = 0;  // a dead row: 1/12 of the pixels
    test::HndFields f;
    f.gantry = 20.0 * k;
    f.gating = 50.0 + k;
    test::write_bytes(d / ("Proj_" + std::to_string(10 + k) + ".hnd"), test::encode_hnd(p, w, h, f));
  }
  const IngestResult r = ingest_acquisition(d.p.string(), {});
  bool warned = false;
  for (const auto& wmsg : r.manifest.warnings) warned |= wmsg.find("pixels repaired") != std::string::npos;
  EXPECT_TRUE(warned) << "no warning for 8% repaired pixels";
}

// DICOM whose image pixel module describes less than the pixel data holds.
TEST(Dicom, RefusesRowsColumnsOrBitsSmallerThanThePixelData) {
  CT4D_REQUIRE_REAL_DATA();
  const std::string real = real_data::file("dicom/mvi_beamcheck_rtimg_example_anon.dcm");
  EXPECT_NO_THROW(read_projection(real));
  TempDir d("dicom_lies");
  struct Lie {
    const DcmTagKey tag;
    const char* name;
  };
  for (const Lie& lie : {Lie{DCM_Rows, "rows"}, Lie{DCM_Columns, "cols"}, Lie{DCM_BitsAllocated, "bits"}}) {
    DcmFileFormat ff;
    ASSERT_TRUE(ff.loadFile(real.c_str()).good());
    Uint16 v = 0;
    ASSERT_TRUE(ff.getDataset()->findAndGetUint16(lie.tag, v).good());
    ff.getDataset()->putAndInsertUint16(lie.tag, static_cast<Uint16>(lie.tag == DCM_BitsAllocated ? 8 : v / 2));
    if (lie.tag == DCM_BitsAllocated) {
      ff.getDataset()->putAndInsertUint16(DCM_BitsStored, 8);
      ff.getDataset()->putAndInsertUint16(DCM_HighBit, 7);
    }
    const std::string path = d / (std::string(lie.name) + ".dcm");
    ASSERT_TRUE(ff.saveFile(path.c_str(), EXS_LittleEndianExplicit).good());
    try {
      read_projection(path);
      ADD_FAILURE() << lie.name << ": a header smaller than the pixel data was read";
    } catch (const InputError& e) {
      EXPECT_EQ(e.file(), path);
      EXPECT_NE(e.reason().find("disagrees"), std::string::npos) << e.what();
    }
  }
}

TEST(Ingest, OneViewWithoutATimeIsAnErrorNotASilentLossOfTheClock) {
  TempDir d("one_untimed");
  std::vector<std::string> files;
  for (int k = 0; k < 5; ++k) {
    test::HndFields f;
    f.gantry = 10.0 * k;
    if (k != 3) f.gating = 1.56e9 + k;  // view 3 carries no dGatingTimeTag
    files.push_back(d / ("Proj_" + std::to_string(10 + k) + ".hnd"));
    test::write_bytes(files.back(), test::encode_hnd(std::vector<std::uint32_t>(16 * 8, 30000), 16, 8, f));
  }
  try {
    ingest_projections(files, {});
    ADD_FAILURE() << "a scan with one untimed view was ingested";
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), files[3]);
    EXPECT_EQ(e.field(), "acquisition time");
  }
  files.erase(files.begin() + 3);
  EXPECT_EQ(ingest_projections(files, {}).stack.time_s.size(), 4u);
}

// An acquisition that disagrees with itself: the XML's fan type against the headers is an
// error (wrong weights), views missing against NumberOfProjections a manifest warning.
TEST(Ingest, FanTypeAndProjectionCountAgainstTheXml) {
  auto folder = [](const std::string& name, double idu_lat_cm, const std::string& fan, int count) {
    auto d = std::make_unique<TempDir>(name);
    for (int k = 0; k < 6; ++k) {
      test::HndFields f;
      f.gantry = 20.0 * k;
      f.gating = 1.56e9 + k;
      f.res_x = f.res_y = 1.0;
      f.idu_lat = idu_lat_cm;
      test::write_bytes(*d / ("Proj_" + std::to_string(100 + k) + ".hnd"),
                        test::encode_hnd(std::vector<std::uint32_t>(32 * 24, 30000), 32, 24, f));
    }
    test::write_text(*d / "ProjectionInfo.xml",
                     "<?xml version=\"1.0\"?>\n<ProjectionInfo><CalibratedSAD>1000</CalibratedSAD><CalibratedSID>1500"
                     "</CalibratedSID><DetectorPosLat>148</DetectorPosLat><FanType>" + fan +
                         "</FanType><NumberOfProjections>" + std::to_string(count) + "</NumberOfProjections></ProjectionInfo>\n");
    return d;
  };
  auto field_of = [](const TempDir& d) -> std::string {
    try {
      ingest_acquisition(d.p.string(), {});
    } catch (const InputError& e) {
      return e.field();
    }
    return "none";
  };
  EXPECT_EQ(field_of(*folder("fan_ok_half", 14.8, "HalfFan", 6)), "none");
  EXPECT_EQ(field_of(*folder("fan_ok_full", 0.0, "FullFan", 6)), "none");
  EXPECT_EQ(field_of(*folder("fan_xml_half", 0.0, "HalfFan", 6)), "FanType");
  EXPECT_EQ(field_of(*folder("fan_xml_full", 14.8, "FullFan", 6)), "FanType");
  const auto missing = folder("count", 0.0, "FullFan", 8);
  const IngestResult r = ingest_acquisition(missing->p.string(), {});
  bool warned = false;
  for (const auto& w : r.manifest.warnings) warned |= w.find("NumberOfProjections 8") != std::string::npos;
  EXPECT_TRUE(warned) << "6 views of 8 ingested without a word";
}
