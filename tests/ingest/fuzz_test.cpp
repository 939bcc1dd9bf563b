// Mutation fuzzing of every ingest parser: each seed is mutated (bit flips, byte
// overwrites with boundary values, 32-bit field overwrites, insertions, deletions,
// truncation, splices) and parsed. A parser may refuse an input only with a ct4d
// error; any other exception (bad_alloc, out_of_range, ...) fails the test, and crashes,
// hangs and leaks are caught by the sanitizer build and ctest's timeout.
//
// Iterations per parser: CT4D_FUZZ_ITERATIONS (environment), else the compiled default;
// CT4D_FUZZ_SEED picks another random stream.

#include <unistd.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <random>
#include "real_data.hpp"

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcostrmb.h>
#include <dcmtk/dcmdata/dcuid.h>

#include "ct4d/ingest.hpp"
#include "dicom_test_util.hpp"
#include "test_encode.hpp"

#ifndef CT4D_FUZZ_DEFAULT_ITERATIONS
#define CT4D_FUZZ_DEFAULT_ITERATIONS 100000
#endif

using namespace ct4d;
using namespace ct4d::ingest;
using Bytes = std::vector<std::uint8_t>;

namespace {

long iterations() {
  if (const char* e = std::getenv("CT4D_FUZZ_ITERATIONS")) {
    const long v = std::atol(e);
    if (v > 0) return v;
  }
  return CT4D_FUZZ_DEFAULT_ITERATIONS;
}

Bytes mutate(const Bytes& seed, const std::vector<Bytes>& pool, std::mt19937_64& rng) {
  Bytes b = seed;
  const int n = 1 + static_cast<int>(rng() % 4);
  for (int m = 0; m < n; ++m) {
    const std::size_t sz = b.size();
    const unsigned op = static_cast<unsigned>(rng() % 9);
    const std::size_t at = sz ? static_cast<std::size_t>(rng() % sz) : 0;
    switch (op) {
      case 0:
        if (sz) b[at] ^= static_cast<std::uint8_t>(1u << (rng() % 8));
        break;
      case 1: {
        static const std::uint8_t v[] = {0, 1, 0x7F, 0x80, 0xFF, '\n', '\r', ',', '=', '<', '>', '.', '-', 'e'};
        if (sz) b[at] = v[rng() % sizeof v];
        break;
      }
      case 2: {
        static const std::uint32_t v[] = {0, 1, 0xFFFFFFFFu, 0x7FFFFFFFu, 0x80000000u, 100000, 16384, 16385, 65535};
        if (sz >= 4) {
          const std::uint32_t x = v[rng() % (sizeof v / sizeof v[0])];
          std::memcpy(b.data() + (at & ~std::size_t(3)) % (sz - 3), &x, 4);
        }
        break;
      }
      case 3:
        if (sz) b.resize(static_cast<std::size_t>(rng() % sz));
        break;
      case 4:
        if (sz) b.erase(b.begin() + static_cast<std::ptrdiff_t>(at), b.begin() + static_cast<std::ptrdiff_t>(std::min(sz, at + 1 + rng() % 16)));
        break;
      case 5:
        b.insert(b.begin() + static_cast<std::ptrdiff_t>(at), 1 + rng() % 16, static_cast<std::uint8_t>(rng()));
        break;
      case 6:
        if (sz) b[at] = static_cast<std::uint8_t>(rng());
        break;
      case 7: {
        const Bytes& o = pool[rng() % pool.size()];
        if (!o.empty() && sz) {
          const std::size_t from = static_cast<std::size_t>(rng() % o.size());
          const std::size_t len = std::min<std::size_t>(o.size() - from, 1 + rng() % 64);
          for (std::size_t k = 0; k < len && at + k < b.size(); ++k) b[at + k] = o[from + k];
        }
        break;
      }
      case 8:
        if (sz) {  // duplicate a line-sized chunk (text formats: repeated or reordered samples)
          const std::size_t len = std::min<std::size_t>(sz - at, 1 + rng() % 40);
          Bytes chunk(b.begin() + static_cast<std::ptrdiff_t>(at), b.begin() + static_cast<std::ptrdiff_t>(at + len));
          b.insert(b.begin() + static_cast<std::ptrdiff_t>(rng() % (sz + 1)), chunk.begin(), chunk.end());
        }
        break;
    }
  }
  return b;
}

/// CT4D_FUZZ_SEED (environment) shifts every parser's random stream (other mutants).
unsigned seed_offset() {
  const char* e = std::getenv("CT4D_FUZZ_SEED");
  return e ? static_cast<unsigned>(std::strtoul(e, nullptr, 10)) : 0u;
}

template <class Parse>
void fuzz(const char* what, const std::vector<Bytes>& seeds, Parse parse, unsigned seed) {
  std::mt19937_64 rng(seed + 1000003ull * seed_offset());
  const long n = iterations();
  long refused = 0, accepted = 0;
  for (const auto& s : seeds) {
    ASSERT_NO_THROW(parse(s)) << what << ": a seed must parse";
  }
  for (long i = 0; i < n; ++i) {
    const Bytes b = mutate(seeds[static_cast<std::size_t>(i) % seeds.size()], seeds, rng);
    try {
      parse(b);
      ++accepted;
    } catch (const ct4d::Error&) {
      ++refused;
    } catch (const std::exception& e) {
      FAIL() << what << ": iteration " << i << " threw a non-ct4d exception: " << e.what();
    }
  }
  EXPECT_EQ(accepted + refused, n);
  EXPECT_GT(refused, 0) << what << ": no mutation was refused, the fuzzer is not reaching the checks";
  std::printf("[fuzz] %s: %ld inputs, %ld accepted, %ld refused\n", what, n, accepted, refused);
}

Bytes text_bytes(const std::string& s) { return Bytes(s.begin(), s.end()); }
std::string as_text(const Bytes& b) { return std::string(b.begin(), b.end()); }

std::vector<std::uint32_t> image(std::uint32_t w, std::uint32_t h, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<std::uint32_t> p(static_cast<std::size_t>(w) * h);
  for (auto& v : p) {
    const unsigned r = rng() % 100;
    v = r < 3 ? static_cast<std::uint32_t>(rng()) : r < 15 ? 20000 + rng() % 20000 : 30000 + rng() % 100;
  }
  return p;
}

Bytes small_dicom(bool ct) {
  DcmFileFormat ff;
  DcmDataset* d = ff.getDataset();
  d->putAndInsertString(DCM_SOPClassUID, ct ? UID_CTImageStorage : UID_RTImageStorage);
  d->putAndInsertString(DCM_SOPInstanceUID, "1.2.3.4.5");
  d->putAndInsertString(DCM_Modality, ct ? "CT" : "RTIMAGE");
  d->putAndInsertString(DCM_SeriesInstanceUID, "1.2.3.4");
  d->putAndInsertString(DCM_GantryAngle, "90");
  d->putAndInsertString(DCM_RTImageSID, "1500");
  d->putAndInsertString(DCM_RadiationMachineSAD, "1000");
  d->putAndInsertString(DCM_ImagePlanePixelSpacing, "0.4\\0.4");
  d->putAndInsertString(DCM_RTImagePosition, "-1.4\\1.4");
  d->putAndInsertString(DCM_ImagePositionPatient, "-10\\-10\\5");
  d->putAndInsertString(DCM_ImageOrientationPatient, "1\\0\\0\\0\\1\\0");
  d->putAndInsertString(DCM_PixelSpacing, "2\\2");
  d->putAndInsertString(DCM_SliceThickness, "3");
  d->putAndInsertString(DCM_RescaleSlope, "1");
  d->putAndInsertString(DCM_RescaleIntercept, "-1024");
  d->putAndInsertString(DCM_AcquisitionDate, "20260101");
  d->putAndInsertString(DCM_AcquisitionTime, "101500.25");
  std::vector<Uint16> px(64);
  for (int i = 0; i < 64; ++i) px[i] = static_cast<Uint16>(1000 + 7 * i);
  test::put_mono16_pixels(d, 8, 8, px);
  const std::string path = ::testing::TempDir() + (ct ? "fuzz_ct_" : "fuzz_rt_") + std::to_string(::getpid()) + ".dcm";
  ff.saveFile(path.c_str(), EXS_LittleEndianExplicit);
  std::ifstream f(path, std::ios::binary);
  Bytes b((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  std::remove(path.c_str());
  return b;
}

}  // namespace

TEST(Fuzz, Hnd) {
  std::vector<Bytes> seeds;
  test::HndFields f;
  seeds.push_back(test::encode_hnd(image(32, 16, 1), 32, 16, f));
  seeds.push_back(test::encode_hnd(image(8, 5, 2), 8, 5, f));
  fuzz("HND", seeds, [](const Bytes& b) { parse_hnd(b.data(), b.size(), "fuzz.hnd"); }, 11);
}

TEST(Fuzz, Hnc) {
  std::vector<std::uint16_t> p(24 * 10);
  for (std::size_t i = 0; i < p.size(); ++i) p[i] = static_cast<std::uint16_t>(i * 37);
  std::vector<Bytes> seeds{test::encode_hnc(p, 24, 10)};
  fuzz("HNC", seeds, [](const Bytes& b) { parse_hnc(b.data(), b.size(), "fuzz.hnc"); }, 12);
}

TEST(Fuzz, Xim) {
  std::vector<Bytes> seeds{test::encode_xim(image(24, 12, 3), 24, 12, true), test::encode_xim(image(10, 6, 4), 10, 6, false),
                           test::encode_xim({}, 0, 0, false)};
  fuzz("XIM", seeds, [](const Bytes& b) { parse_xim(b.data(), b.size(), "fuzz.xim"); }, 13);
}

TEST(Fuzz, Vxp) {
  CT4D_REQUIRE_REAL_DATA();
  std::ifstream in(real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp"), std::ios::binary);
  std::string real((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::string head = real.substr(0, real.find("\n", 2000) + 1);  // header + ~60 samples
  std::vector<Bytes> seeds{text_bytes(head),
                           text_bytes("[Header]\nCRC=0\nVersion=1.5\nData_layout=amplitude,phase,timestamp,validflag,"
                                      "ttlin,mark\nScale_factor=10\n[Data]\n0.1,0,0,0,1,Z\n0.2,1,40,-1,0,\n0.3,2,80,-2,0,P\n")};
  fuzz("VXP", seeds, [](const Bytes& b) { parse_vxp(as_text(b), "fuzz.vxp"); }, 14);
}

TEST(Fuzz, Dat) {
  std::vector<Bytes> seeds{text_bytes("CRC=1234\nVERSION = 1.4\n0.5\n#TRUE#\n30 70\nx\nx\nx\nx\nx\n0.1 0.0 0 0 0 1 0\n"
                                      "0.2 0.5 40 0 1 0 1\n0.3 1.0 80 -1 2 0 1\n0.4 1.5 120 0 3 1 0\n")};
  fuzz("DAT", seeds, [](const Bytes& b) { parse_dat(as_text(b), "fuzz.dat"); }, 15);
}

TEST(Fuzz, AcquisitionXml) {
  std::vector<Bytes> seeds{
      text_bytes("<?xml version=\"1.0\"?>\n<ProjectionInfo><Geometry><CalibratedSAD>1000.5</CalibratedSAD>"
                 "<CalibratedSID>1536.2</CalibratedSID><CalibratedDetectorOffsetX>1.5</CalibratedDetectorOffsetX>"
                 "<CalibratedDetectorOffsetY>-0.5</CalibratedDetectorOffsetY><DetectorPosLat>148.0</DetectorPosLat>"
                 "<FanType>HalfFan</FanType></Geometry></ProjectionInfo>\n"),
      text_bytes("<Scan a=\"1\"><SAD>100</SAD><SID>150</SID><ImagerLat>160</ImagerLat><Fan>HalfFan</Fan>"
                 "<StartAngle>-180</StartAngle><!-- c --></Scan>")};
  fuzz("acquisition XML", seeds, [](const Bytes& b) { parse_acquisition_xml(as_text(b), "fuzz.xml"); }, 16);
}

TEST(Fuzz, DicomProjection) {
  std::vector<Bytes> seeds{small_dicom(false)};
  fuzz("DICOM RT Image", seeds, [](const Bytes& b) { parse_dicom_projection(b.data(), b.size(), "fuzz.dcm"); }, 17);
}

TEST(Fuzz, DicomCtSlice) {
  // Alone and beside a good slice (the series checks run on the pair).
  const Bytes good = small_dicom(true);
  fuzz("DICOM CT slice", {good},
       [&](const Bytes& b) {
         CtOptions o;
         o.allow_missing = true;
         o.allow_tilt = true;
         read_planning_ct_memory({{"fuzz.dcm", b}}, o);
         try {
           read_planning_ct_memory({{"good.dcm", good}, {"fuzz.dcm", b}}, o);
         } catch (const ct4d::Error&) {
         }
       },
       19);
}

TEST(Fuzz, DicomCineImage) {
  // Alone and beside a good image (the clock is unwrapped over the pair).
  const Bytes good = small_dicom(true);
  fuzz("DICOM cine CT image", {good},
       [&](const Bytes& b) {
         read_cine_ct_memory({{"fuzz.dcm", b}});
         try {
           read_cine_ct_memory({{"good.dcm", good}, {"fuzz.dcm", b}});
         } catch (const ct4d::Error&) {
         }
       },
       23);
}

TEST(Fuzz, RtkGeometryAndTraceSync) {
  // The whole-view path: line integrals of mutated-but-valid HND never hold NaN/Inf.
  std::mt19937_64 rng(18);
  const Bytes seed = test::encode_hnd(image(16, 8, 5), 16, 8);
  std::vector<float> out(16 * 8);
  const long n = std::max(1L, iterations() / 10);
  for (long i = 0; i < n; ++i) {
    const Bytes b = mutate(seed, {seed}, rng);
    try {
      const RawProjection r = parse_hnd(b.data(), b.size(), "fuzz.hnd");
      IntensityOptions o;
      out.resize(r.pixels.size());
      to_line_integrals(r.pixels.data(), r.width, r.height, o, NAN, NAN, out.data());
      for (float v : out) ASSERT_TRUE(std::isfinite(v)) << "iteration " << i;
    } catch (const ct4d::Error&) {
    }
  }
}
