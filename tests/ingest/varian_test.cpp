#include <unistd.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>

#define XXH_INLINE_ALL
#include <xxhash.h>

#include "ct4d/ingest.hpp"
#include "test_encode.hpp"
#include "real_data.hpp"

using namespace ct4d;
using namespace ct4d::ingest;

namespace {
const std::string kHnd = real_data::file("hnd/winkpoke_test_data_1.hnd");
const std::string kRaw = real_data::file("hnd/winkpoke_test_data_1.decoded_u32le_1024x768.raw");

std::vector<std::uint8_t> slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::vector<std::uint8_t>((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
}

std::vector<std::uint32_t> random_image(std::uint32_t w, std::uint32_t h, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<std::uint32_t> p(static_cast<std::size_t>(w) * h);
  std::uniform_int_distribution<int> small(-50, 50);
  std::uniform_int_distribution<std::uint32_t> any;
  for (std::size_t i = 0; i < p.size(); ++i) {
    const int r = static_cast<int>(rng() % 100);
    if (r < 2) p[i] = any(rng);                          // 4-byte differences
    else if (r < 10) p[i] = 20000 + small(rng) * 300;    // 2-byte differences
    else p[i] = 20000 + static_cast<std::uint32_t>(small(rng));
  }
  return p;
}
}  // namespace

TEST(Hnd, RealFileDecodesBitExactAndConsumesEveryByte) {
  CT4D_REQUIRE_REAL_DATA();
  const auto b = slurp(kHnd);
  ASSERT_EQ(b.size(), 1225359u);
  const HndHeader h = parse_hnd_header(b.data(), b.size(), kHnd);
  ASSERT_EQ(h.size_x, 1024u);
  ASSERT_EQ(h.size_y, 768u);
  std::size_t used = 0;
  const auto px = decode_hnd_pixels(b.data(), b.size(), h.size_x, h.size_y, kHnd, &used);
  EXPECT_EQ(used, b.size());
  const auto raw = slurp(kRaw);
  ASSERT_EQ(raw.size(), px.size() * 4);
  std::size_t diff = 0;
  for (std::size_t i = 0; i < px.size(); ++i) {
    std::uint32_t v;
    std::memcpy(&v, raw.data() + 4 * i, 4);
    diff += v != px[i];
  }
  EXPECT_EQ(diff, 0u);
  EXPECT_EQ(px[0], 4877u);
  EXPECT_EQ(px[5], 5079u);
}

TEST(Hnd, RealHeaderAndGeometryFields) {
  CT4D_REQUIRE_REAL_DATA();
  const RawProjection r = read_projection(kHnd);
  EXPECT_EQ(r.format, "HND");
  EXPECT_NEAR(r.gantry_deg, 18.989, 1e-3);
  EXPECT_NEAR(r.rtk_angle_deg, -71.011, 1e-3);
  EXPECT_NEAR(r.rtk_angle_deg, r.gantry_deg - 90.0, 1e-9);
  EXPECT_NEAR(r.sad_mm, 1000.0, 1e-9);
  EXPECT_NEAR(r.sdd_mm, 1500.0, 1e-9);  // dSFD n/a: SAD - IDUPosVrt = 100 + 50 cm
  EXPECT_NEAR(r.pixel_u_mm, 0.388, 1e-12);
  EXPECT_NEAR(r.detector_lat_mm, 0.0, 1e-12);
  EXPECT_NEAR(r.norm_chamber, 1164.0, 0);
  EXPECT_GT(r.time_s, 1.5e9);  // dGatingTimeTag: epoch seconds
  float lo = 1e30f, hi = -1e30f;
  for (float v : r.pixels) {
    lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  EXPECT_EQ(lo, 0.f);
  EXPECT_EQ(hi, 88230.f);
}

TEST(Hnd, RoundTripOfAllCodeWidths) {
  for (auto [w, h] : {std::pair<std::uint32_t, std::uint32_t>{16, 9}, {1, 5}, {7, 1}, {64, 33}}) {
    const auto p = random_image(w, h, w * 31 + h);
    std::vector<std::uint8_t> b;
    if ((static_cast<std::size_t>(h - 1) * w) % 4 >= 2) continue;  // table one byte short: not produced by the scanner
    b = test::encode_hnd(p, w, h);
    std::size_t used = 0;
    const auto q = decode_hnd_pixels(b.data(), b.size(), w, h, "rt.hnd", &used);
    EXPECT_EQ(q, p) << w << "x" << h;
    EXPECT_EQ(used, b.size());
  }
}

TEST(Hnd, RefusesLiesAndTruncation) {
  auto b = test::encode_hnd(random_image(32, 16, 1), 32, 16);
  // A claimed 100000 x 100000 image fails before any allocation.
  auto big = b;
  test::put_u32(big, 120, 100000);
  test::put_u32(big, 124, 100000);
  try {
    parse_hnd(big.data(), big.size(), "big.hnd");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_EQ(e.file(), "big.hnd");
    EXPECT_NE(e.field().find("SizeX"), std::string::npos);
    EXPECT_NE(e.value().find("100000"), std::string::npos);
  }
  auto huge = b;  // fits the 16384 limit but not the file
  test::put_u32(huge, 120, 16000);
  test::put_u32(huge, 124, 16000);
  EXPECT_THROW(parse_hnd(huge.data(), huge.size(), "h.hnd"), InputError);
  for (std::size_t cut : {std::size_t(10), std::size_t(1023), std::size_t(1100), b.size() - 1}) {
    EXPECT_THROW(parse_hnd(b.data(), cut, "cut.hnd"), InputError) << cut;
  }
  auto code3 = b;
  code3[1024] = 0xFF;  // every code 3
  try {
    parse_hnd(code3.data(), code3.size(), "c3.hnd");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(e.field().find("lookup table"), std::string::npos) << e.what();
  }
  auto wide = b;  // all 4-byte codes: the stream runs past the end
  for (std::size_t k = 1024; k < 1024 + (15 * 32) / 4; ++k) wide[k] = 0xAA;
  try {
    parse_hnd(wide.data(), wide.size(), "w.hnd");
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("past the end"), std::string::npos) << e.what();
  }
  auto zero = b;
  test::put_u32(zero, 120, 0);
  EXPECT_THROW(parse_hnd(zero.data(), zero.size(), "z.hnd"), InputError);
}

TEST(Hnd, RefusesSizeFieldsThatLeaveMostOfTheStreamUnread) {
  const auto b = test::encode_hnd(random_image(64, 48, 5), 64, 48);
  EXPECT_NO_THROW(parse_hnd(b.data(), b.size(), "ok.hnd"));
  for (const auto& [w, h] : std::vector<std::pair<std::uint32_t, std::uint32_t>>{{64, 24}, {32, 48}, {64, 40}}) {
    auto lie = b;
    test::put_u32(lie, 120, w);
    test::put_u32(lie, 124, h);
    try {
      parse_hnd(lie.data(), lie.size(), "lie.hnd");
      ADD_FAILURE() << w << " x " << h << " of a 64 x 48 stream was read";
    } catch (const InputError& e) {
      EXPECT_NE(e.field().find("SizeX"), std::string::npos) << e.what();
      EXPECT_NE(e.reason().find("unread"), std::string::npos) << e.what();
    }
  }
  auto padded = b;  // a few bytes of padding are not a lie
  padded.resize(b.size() + 16, 0);
  EXPECT_NO_THROW(parse_hnd(padded.data(), padded.size(), "pad.hnd"));
}

TEST(Hnc, ReadsUint16) {
  std::vector<std::uint16_t> p(12 * 5);
  for (std::size_t i = 0; i < p.size(); ++i) p[i] = static_cast<std::uint16_t>(i * 1000 + 7);
  test::HndFields f;
  f.gantry = 45;
  const auto b = test::encode_hnc(p, 12, 5, f);
  const RawProjection r = parse_hnc(b.data(), b.size(), "a.hnc");
  ASSERT_EQ(r.pixels.size(), p.size());
  for (std::size_t i = 0; i < p.size(); ++i) EXPECT_EQ(r.pixels[i], p[i]);
  EXPECT_NEAR(r.rtk_angle_deg, -45.0, 1e-12);
  EXPECT_THROW(parse_hnc(b.data(), b.size() - 1, "short.hnc"), InputError);
}

TEST(Xim, CompressedAndUncompressedWithProperties) {
  const auto p = random_image(20, 11, 5);
  std::vector<std::uint32_t> q = p;
  for (auto& v : q) v &= 0x7FFFFF;  // exact in float
  test::XimFields f;
  f.kv_source_rtn = 123.5;
  f.det_lat_cm = 16.0;
  for (bool comp : {true, false}) {
    const auto b = test::encode_xim(q, 20, 11, comp, f);
    std::vector<XimProperty> props;
    const RawProjection r = parse_xim(b.data(), b.size(), "a.xim", &props);
    ASSERT_EQ(r.pixels.size(), q.size());
    for (std::size_t i = 0; i < q.size(); ++i) ASSERT_EQ(r.pixels[i], static_cast<float>(q[i])) << i;
    EXPECT_NEAR(r.rtk_angle_deg, 180.0 - 123.5, 1e-12);  // RTK's ProBeam convention
    EXPECT_NEAR(r.pixel_u_mm, 0.388, 1e-12);
    EXPECT_NEAR(r.detector_lat_mm, 160.0, 1e-12);
    ASSERT_EQ(props.size(), 9u);
    EXPECT_EQ(props[7].text, "abc");
    ASSERT_EQ(props[8].numbers.size(), 2u);
    EXPECT_EQ(props[8].numbers[1], 2.5);
    for (std::size_t cut = 0; cut < b.size(); cut += 7) EXPECT_THROW(parse_xim(b.data(), cut, "cut.xim"), InputError);
  }
  const auto e = test::encode_xim({}, 0, 0, false, f);
  const RawProjection r = parse_xim(e.data(), e.size(), "empty.xim");
  EXPECT_TRUE(r.empty_frame);
}

TEST(Sha256, KnownVectors) {
  const std::string a = "abc";
  EXPECT_EQ(sha256_hex(reinterpret_cast<const std::uint8_t*>(a.data()), a.size()),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  EXPECT_EQ(sha256_hex(nullptr, 0), "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  const std::string l = "abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq";
  EXPECT_EQ(sha256_hex(reinterpret_cast<const std::uint8_t*>(l.data()), l.size()),
            "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  const std::string m(1000000, 'a');
  EXPECT_EQ(sha256_hex(reinterpret_cast<const std::uint8_t*>(m.data()), m.size()),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
}

TEST(ContentHash, LargeFilesArePiecewiseAndEveryByteCounts) {
  const std::string path = ::testing::TempDir() + "content_hash_test_" + std::to_string(::getpid()) + ".bin";
  std::string bytes(1000, '\0');
  for (std::size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<char>(i * 131 % 251);
  auto write = [&](const std::string& b) { std::ofstream(path, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size())); };
  // An empty file: XXH3-128's published value for no input (canonical, high half first).
  write("");
  EXPECT_EQ(content_hash_file(path, 64), "xxh128:99aa06d3014798d86001c324468d497f");
  write(bytes);
  // Up to one piece: the file's XXH3-128, as the library computes it on the bytes.
  XXH128_canonical_t c;
  XXH128_canonicalFromHash(&c, XXH3_128bits(bytes.data(), bytes.size()));
  char hex[33];
  for (int i = 0; i < 16; ++i) std::snprintf(hex + 2 * i, 3, "%02x", c.digest[i]);
  EXPECT_EQ(content_hash_file(path, 1000), std::string("xxh128:") + hex);
  // Pieces of 64 bytes (16 of them, the last short): stable, and not the single hash.
  const std::string h = content_hash_file(path, 64);
  EXPECT_EQ(h.rfind("xxh128-tree:", 0), 0u);
  EXPECT_EQ(h, content_hash_file(path, 64));
  EXPECT_NE(h, content_hash_file(path, 128));
  // A change in the first piece, in a middle one, in the short last one, or one byte more:
  // each a different hash.
  for (std::size_t at : {std::size_t(0), std::size_t(500), std::size_t(999)}) {
    std::string c = bytes;
    c[at] = static_cast<char>(c[at] ^ 1);
    write(c);
    EXPECT_NE(content_hash_file(path, 64), h) << "byte " << at;
  }
  write(bytes + "x");
  EXPECT_NE(content_hash_file(path, 64), h);
  std::remove(path.c_str());
  EXPECT_THROW(content_hash_file(path, 64), InputError);
}

TEST(Sha256, RealFilesMatchShippedChecksums) {
  CT4D_REQUIRE_REAL_DATA();
  std::ifstream f(real_data::file("SHA256SUMS"));
  std::string sum, name;
  int checked = 0;
  while (f >> sum >> name) {
    if (name.rfind("./", 0) == 0) name = name.substr(2);
    if (name.rfind("hnd/", 0) != 0 && name.rfind("vxp/", 0) != 0) continue;
    EXPECT_EQ(sha256_file(real_data::file(name)), sum) << name;
    ++checked;
  }
  EXPECT_GE(checked, 3);
}
