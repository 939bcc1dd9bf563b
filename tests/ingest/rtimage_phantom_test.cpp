// The DICOM RT Image convention (gantry angle, row order, receptor shift), end to end:
// the phantom writes one scan both as OBI HND files and as kV RT Images (encoded byte by
// byte, independently of the DCMTK reader), and ingest must give the same views, the
// same geometry and a reconstruction with the orientation markers where they belong.
// HND's convention is proved against RTK and plastimatch elsewhere; here DICOM is proved
// against HND. Then the refusals: geometry the reader does not model is an error.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include <unistd.h>

#include "ct4d/image_io.hpp"
#include "ct4d/ingest.hpp"
#include "ct4d/phantom/acquisition.hpp"
#include "ct4d/recon.hpp"
#include "test_util.hpp"

using namespace ct4d;
namespace fs = std::filesystem;

namespace {


struct Dir {
  fs::path p;
  explicit Dir(const std::string& tag)
      : p(fs::temp_directory_path() / ("ct4d_rtimage_" + tag + "_" + std::to_string(::getpid()))) {
    fs::remove_all(p);
  }
  ~Dir() { fs::remove_all(p); }
};

phantom::AcquisitionSpec scan(const std::string& format) {
  phantom::AcquisitionSpec s = phantom::preset("half-fan");
  phantom::apply_setting(s, "static", "true");
  phantom::apply_setting(s, "projection_format", format);
  s.thorax.orientation_markers = true;
  s.views = 120;
  s.photons_per_pixel = 0;
  s.norm_chamber_variation = 0;  // an RT Image has no norm chamber reading
  s.planning_ct = false;
  s.truth_dvf = false;
  s.write_vxp = false;
  return s;
}

ingest::IngestOptions options(const phantom::AcquisitionSpec& s) {
  ingest::IngestOptions o;
  o.intensity.i0 = s.i0_counts;
  o.intensity.use_norm_chamber = false;
  return o;
}

}  // namespace

TEST(RtImagePhantom, SameViewsAndGeometryAsTheHndScanAndMarkersInPlace) {
  Dir hd("hnd"), dd("dcm");
  const phantom::AcquisitionSpec sh = scan("hnd"), sd = scan("rt-image");
  phantom::write_acquisition(sh, hd.p.string());
  phantom::write_acquisition(sd, dd.p.string());
  ASSERT_TRUE(fs::exists(dd.p / "acquisition/Proj_00000.dcm"));
  ASSERT_FALSE(fs::exists(dd.p / "acquisition/ProjectionInfo.xml"));  // the geometry is in the files
  if (test::have_program("dciodvfy")) {  // the RT Image IOD, checked by an independent validator
    const std::string v = test::shell("dciodvfy " + (dd.p / "acquisition/Proj_00007.dcm").string() + " 2>&1");
    EXPECT_EQ(v.find("Error"), std::string::npos) << v;
    EXPECT_EQ(v.find("Warning"), std::string::npos) << v;
  }
  const ingest::IngestResult h = ingest::ingest_acquisition((hd.p / "acquisition").string(), options(sh));
  const ingest::IngestResult d = ingest::ingest_acquisition((dd.p / "acquisition").string(), options(sd));
  ASSERT_EQ(d.view_files.size(), h.view_files.size());
  EXPECT_FALSE(d.acquisition.has_value());
  const ScanGeometry &gh = h.stack.geometry, &gd = d.stack.geometry;
  EXPECT_EQ(gd.detector.nu, gh.detector.nu);
  EXPECT_EQ(gd.detector.nv, gh.detector.nv);
  EXPECT_NEAR(gd.detector.spacing_u_mm, gh.detector.spacing_u_mm, 1e-9);
  EXPECT_NEAR(gd.detector.spacing_v_mm, gh.detector.spacing_v_mm, 1e-9);
  EXPECT_NEAR(gd.detector.origin_u_mm, gh.detector.origin_u_mm, 1e-9);
  EXPECT_NEAR(gd.detector.origin_v_mm, gh.detector.origin_v_mm, 1e-9);
  for (std::size_t p = 0; p < gh.views.size(); ++p) {
    const ViewGeometry &a = gh.views[p], &b = gd.views[p];
    EXPECT_NEAR(std::remainder(b.gantry_angle_rad - a.gantry_angle_rad, 2 * kPi), 0.0, 1e-9) << "view " << p;
    EXPECT_NEAR(b.projection_offset_x_mm, sd.half_fan_offset_mm, 1e-6) << "view " << p;
    EXPECT_NEAR(b.projection_offset_x_mm, a.projection_offset_x_mm, 1e-6) << "view " << p;
    EXPECT_NEAR(b.projection_offset_y_mm, a.projection_offset_y_mm, 1e-6) << "view " << p;
    EXPECT_NEAR(b.sid_mm, a.sid_mm, 1e-9);
    EXPECT_NEAR(b.sdd_mm, a.sdd_mm, 1e-9);
    EXPECT_NEAR(d.stack.time_s[p], h.stack.time_s[p], 1.5e-3) << "view " << p;  // DICOM TM keeps milliseconds
  }
  // Pixels: the RT Image stores round(counts / slope), so a view differs from the HND one by
  // at most slope/2 counts, slope/(2 I) in the line integral. A flipped row order or a
  // mirrored column order breaks this bound by orders of magnitude.
  const double slope = std::max(1.0, std::ceil(sd.i0_counts * 1.25 / 65535.0 * 1000.0) / 1000.0);
  ASSERT_EQ(d.stack.data.size(), h.stack.data.size());
  double worst = 0;
  std::size_t over = 0;
  for (std::size_t k = 0; k < h.stack.data.size(); ++k) {
    const double lh = h.stack.data[k], ld = d.stack.data[k];
    const double bound = 1.01 * slope / (2.0 * sd.i0_counts * std::exp(-lh)) + 1e-5;
    worst = std::max(worst, std::abs(ld - lh) / bound);
    over += std::abs(ld - lh) > bound;
  }
  std::printf("[rt image] %zu views, rescale slope %.3f: worst difference from HND %.2f of the quantisation bound\n",
              d.view_files.size(), slope, worst);
  EXPECT_EQ(over, 0u);

  // The reconstruction from the RT Images: the left-anterior-superior marker is where it
  // belongs, not at its mirror images.
  const Volume truth = read_volume((dd.p / "truth/planning_state.mha").string());
  recon::FdkOptions fo;
  fo.device = Device::Cpu;
  fo.window = recon::RampWindow::Hann;
  Volume rec = truth;
  recon::fdk(d.stack, rec, fo);
  auto at = [&](double x, double y, double z) {
    const Vec3 q = rec.continuous_index({x, y, z});
    return rec.at(std::lround(q[0]), std::lround(q[1]), std::lround(q[2]));
  };
  const double m = at(45, -65, 65);
  EXPECT_GT(m, at(-45, -65, 65) + 0.005);
  EXPECT_GT(m, at(45, 65, 65) + 0.005);
  EXPECT_GT(m, at(45, -65, -65) + 0.005);
}

namespace {

/// One RT Image file of a 16 x 12 receptor whose top row (file row 0) is bright: a
/// marker for the row order.
fs::path one_rt_image(const fs::path& dir, const std::string& name, const phantom::RtImageFields& f) {
  const std::uint32_t w = 16, h = 12;
  std::vector<std::uint16_t> px(w * h, 20000);
  for (std::uint32_t i = 0; i < w; ++i) px[i] = 60000;  // file row 0: less attenuation
  const auto bytes = phantom::encode_rt_image(f, px.data(), w, h);
  fs::create_directories(dir);
  const fs::path p = dir / name;
  std::ofstream(p, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), static_cast<std::streamsize>(bytes.size()));
  return p;
}

phantom::RtImageFields fields(int k) {
  phantom::RtImageFields f;
  f.study_uid = "1.2.3.4";
  f.series_uid = "1.2.3.4.5";
  f.sop_uid = "1.2.3.4.5." + std::to_string(k + 1);
  f.instance_number = k + 1;
  f.gantry_deg = 10.0 * k;
  f.acquisition_time = "1000" + std::to_string(10 + k) + ".000";
  f.pixel_mm = 0.8;
  f.detector_dx_mm = 40;
  f.detector_dy_mm = 12;  // a receptor shifted toward the gantry (+Y_r)
  return f;
}

}  // namespace

TEST(RtImage, ReceptorShiftRowOrderAndAngleOffset) {
  Dir d("unit");
  std::vector<std::string> files;
  for (int k = 0; k < 3; ++k) files.push_back(one_rt_image(d.p, "v" + std::to_string(k) + ".dcm", fields(k)).string());
  ingest::IngestOptions o;
  o.intensity.i0 = 65535;
  const ingest::IngestResult r = ingest::ingest_projections(files, o);
  ASSERT_EQ(r.stack.count(), 3);
  const ViewGeometry& g = r.stack.geometry.views[1];
  EXPECT_NEAR(g.gantry_angle_rad, 10.0 * kPi / 180.0, 1e-12);
  EXPECT_NEAR(g.projection_offset_x_mm, 40, 1e-9);
  EXPECT_NEAR(g.projection_offset_y_mm, 12, 1e-9);
  EXPECT_NEAR(g.sid_mm, 1000, 1e-9);
  EXPECT_NEAR(g.sdd_mm, 1500, 1e-9);
  EXPECT_NEAR(r.stack.time_s[2], 2.0, 1e-9);
  // File row 0 (the top, +Y_r) is the stack's last row: v runs toward the gantry.
  const std::int64_t nu = r.stack.geometry.detector.nu, nv = r.stack.geometry.detector.nv;
  const float* v = r.stack.view(0);
  EXPECT_LT(v[(nv - 1) * nu + 3], v[0 * nu + 3] - 0.5f);
  EXPECT_NEAR(v[(nv - 1) * nu + 3], std::log(65535.0 / 60000.0), 1e-4);
  // A site whose kV images carry the treatment gantry's angle.
  o.dicom_angle_offset_deg = -90;
  const ingest::IngestResult s = ingest::ingest_projections(files, o);
  EXPECT_NEAR(s.stack.geometry.views[1].gantry_angle_rad, -80.0 * kPi / 180.0, 1e-12);
}

TEST(RtImage, GeometryOutsideTheModelIsRefusedNamingTheField) {
  Dir d("refuse");
  auto refused = [&](phantom::RtImageFields f, const std::string& field) {
    const fs::path p = one_rt_image(d.p, "bad.dcm", f);
    try {
      ingest::read_projection(p.string());
      ADD_FAILURE() << field << " was accepted";
    } catch (const InputError& e) {
      EXPECT_EQ(e.field(), field);
      EXPECT_NE(std::string(e.what()).find("bad.dcm"), std::string::npos) << e.what();
    }
  };
  phantom::RtImageFields f = fields(0);
  f.receptor_angle_deg = 90;
  refused(f, "X-Ray Image Receptor Angle (3002,000E)");
  f = fields(0);
  f.image_plane = "NON_NORMAL";
  refused(f, "RT Image Plane (3002,000C)");
  f = fields(0);
  f.receptor_angle_deg = 360;  // a full turn is no rotation
  EXPECT_NO_THROW(ingest::read_projection(one_rt_image(d.p, "ok.dcm", f).string()));
}
