// Writes a small half-fan OBI folder (HND + ProjectionInfo.xml) with the test encoder,
// ingests it, and dumps what the ingest made (geometry.xml, proj.raw float32 P x nv x nu,
// info.txt) for rtk_ingest_compare.py, which reads the same folder with RTK's readers.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

#include "ct4d/ingest.hpp"
#include "test_encode.hpp"

namespace fs = std::filesystem;
using namespace ct4d;

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: rtk_dump OUTDIR\n");
    return 2;
  }
  try {
    const fs::path out = argv[1];
    const fs::path acq = out / "acquisition";
    fs::create_directories(acq);
    const std::uint32_t w = 40, h = 30;
    const int P = 9;
    for (int k = 0; k < P; ++k) {
      std::vector<std::uint32_t> p(w * h);
      for (std::uint32_t j = 0; j < h; ++j)
        for (std::uint32_t i = 0; i < w; ++i)
          p[j * w + i] = static_cast<std::uint32_t>(std::lround(139000.0 * std::exp(-(0.6 * i / w + 1.3 * j / h + 0.05 * k))));
      ingest::test::HndFields f;
      f.gantry = 17.0 + 40.0 * k;  // dCTProjectionAngle = gantry - 90
      f.idu_lat = 14.8;
      f.res_x = 0.784;
      f.res_y = 0.784;
      f.gating = 1.56e9 + k;
      char name[32];
      std::snprintf(name, sizeof name, "Proj_%05d.hnd", k);
      ingest::test::write_bytes((acq / name).string(), ingest::test::encode_hnd(p, w, h, f));
    }
    ingest::test::write_text((acq / "ProjectionInfo.xml").string(),
                             "<?xml version=\"1.0\"?>\n<ProjectionInfo>\n<Version>1</Version>\n<Geometry>\n"
                             "<CalibratedSAD>1000.5</CalibratedSAD>\n<CalibratedSID>1536.2</CalibratedSID>\n"
                             "<CalibratedDetectorOffsetX>1.5</CalibratedDetectorOffsetX>\n"
                             "<CalibratedDetectorOffsetY>-2.25</CalibratedDetectorOffsetY>\n"
                             "<DetectorPosLat>148.0</DetectorPosLat>\n<FanType>HalfFan</FanType>\n"
                             "</Geometry>\n</ProjectionInfo>\n");
    ingest::IngestOptions o;
    o.intensity.i0 = 139000;
    o.intensity.use_norm_chamber = false;
    const auto r = ingest::ingest_acquisition(acq.string(), o);
    write_rtk_geometry((out / "geometry.xml").string(), r.stack.geometry.views);
    std::ofstream(out / "proj.raw", std::ios::binary)
        .write(reinterpret_cast<const char*>(r.stack.data.data()), static_cast<std::streamsize>(r.stack.data.size() * 4));
    const auto& d = r.stack.geometry.detector;
    std::ofstream(out / "info.txt") << d.nu << ' ' << d.nv << ' ' << r.stack.count() << ' ' << d.spacing_u_mm << ' '
                                    << d.spacing_v_mm << ' ' << d.origin_u_mm << ' ' << d.origin_v_mm << '\n';
    // TrueBeam: XIM frames with per-view detector shifts and a Scan.xml.
    const fs::path tb = out / "truebeam";
    fs::create_directories(tb);
    for (int k = 0; k < 6; ++k) {
      std::vector<std::uint32_t> p(w * h);
      for (std::uint32_t j = 0; j < h; ++j)
        for (std::uint32_t i = 0; i < w; ++i)
          p[j * w + i] = static_cast<std::uint32_t>(std::lround(139000.0 * std::exp(-(0.9 * i / w + 0.4 * j / h + 0.03 * k))));
      ingest::test::XimFields f;
      f.kv_source_rtn = 35.0 + 50.0 * k;
      f.pixel_cm = 0.0784;
      f.det_lat_cm = 16.0 + 0.1 * k;
      f.det_lng_cm = -0.3;
      char name[32];
      std::snprintf(name, sizeof name, "Proj_%05d.xim", k);
      ingest::test::write_bytes((tb / name).string(), ingest::test::encode_xim(p, w, h, true, f));
    }
    ingest::test::write_text((tb / "Scan.xml").string(),
                             "<?xml version=\"1.0\"?>\n<Scan><Acquisitions><SAD>1000</SAD><SID>1540</SID>"
                             "<ImagerSizeX>40</ImagerSizeX><ImagerSizeY>30</ImagerSizeY><ImagerResX>0.784</ImagerResX>"
                             "<ImagerResY>0.784</ImagerResY><ImagerLat>160</ImagerLat><Fan>HalfFan</Fan></Acquisitions></Scan>\n");
    const auto x = ingest::ingest_acquisition(tb.string(), o);
    write_rtk_geometry((out / "geometry_xim.xml").string(), x.stack.geometry.views);
    std::ofstream(out / "proj_xim.raw", std::ios::binary)
        .write(reinterpret_cast<const char*>(x.stack.data.data()), static_cast<std::streamsize>(x.stack.data.size() * 4));
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "rtk_dump: %s\n", e.what());
    return 1;
  }
}
