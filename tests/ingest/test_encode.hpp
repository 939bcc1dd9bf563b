#pragma once
// Test-only writers of Varian files (HND, HNC, XIM) and small text files.

#include <cstdint>
#include <algorithm>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

namespace ct4d::ingest::test {

struct HndFields {
  double gantry = 0, sad = 100, sfd = 99999999.0, idu_vrt = -50, idu_lat = 0, res_x = 0.388, res_y = 0.388;
  double ct_angle = 99999999.0, norm = 1164, kv = 100, ma = 80, gating = 99999999.0;
};

inline void put_f64(std::vector<std::uint8_t>& b, std::size_t off, double v) { std::memcpy(b.data() + off, &v, 8); }
inline void put_u32(std::vector<std::uint8_t>& b, std::size_t off, std::uint32_t v) { std::memcpy(b.data() + off, &v, 4); }
inline void append_i32(std::vector<std::uint8_t>& b, std::int32_t v) {
  const auto* p = reinterpret_cast<const std::uint8_t*>(&v);
  b.insert(b.end(), p, p + 4);
}
inline void append_f64(std::vector<std::uint8_t>& b, double v) {
  const auto* p = reinterpret_cast<const std::uint8_t*>(&v);
  b.insert(b.end(), p, p + 8);
}

inline std::vector<std::uint8_t> hnd_header(std::uint32_t w, std::uint32_t h, const HndFields& f, std::size_t size) {
  std::vector<std::uint8_t> b(size, 0);
  std::memcpy(b.data(), "VARIAN_VA_INTERNAL_HND_1.0", 26);
  put_u32(b, 120, w);
  put_u32(b, 124, h);
  for (int k = 0; k < 40; ++k) put_f64(b, 168 + 8 * k, 99999999.0);
  put_f64(b, 168, f.gantry);
  put_f64(b, 176, f.sad);
  put_f64(b, 184, f.sfd);
  put_f64(b, 280, 0.0);
  put_f64(b, 288, f.idu_lat);
  put_f64(b, 296, f.idu_vrt);
  put_f64(b, 352, f.res_x);
  put_f64(b, 360, f.res_y);
  put_f64(b, 400, f.kv);
  put_f64(b, 408, f.ma);
  put_f64(b, 432, f.ct_angle == 99999999.0 ? f.gantry - 90.0 : f.ct_angle);
  put_f64(b, 440, f.norm);
  put_f64(b, 448, f.gating);
  return b;
}

/// Table and stream of Varian's lossless scheme.
inline void varian_encode(const std::vector<std::uint32_t>& p, std::uint32_t w, std::uint32_t h,
                          std::vector<std::uint8_t>& table, std::vector<std::uint8_t>& stream) {
  const std::size_t n = static_cast<std::size_t>(w) * h;
  const std::size_t ndiff = n > w + 1u ? n - w - 1 : 0;
  table.assign((static_cast<std::size_t>(h - 1) * w) / 4, 0);
  stream.clear();
  for (std::size_t i = 0; i < std::min<std::size_t>(n, w + 1u); ++i) append_i32(stream, static_cast<std::int32_t>(p[i]));
  for (std::size_t k = 0; k < ndiff; ++k) {
    const std::size_t i = k + w + 1;
    const std::int32_t d = static_cast<std::int32_t>(p[i] - (p[i - 1] + p[i - w] - p[i - w - 1]));
    int code;
    if (d >= -128 && d <= 127) {
      code = 0;
      stream.push_back(static_cast<std::uint8_t>(static_cast<std::int8_t>(d)));
    } else if (d >= -32768 && d <= 32767) {
      code = 1;
      const std::int16_t v = static_cast<std::int16_t>(d);
      const auto* q = reinterpret_cast<const std::uint8_t*>(&v);
      stream.insert(stream.end(), q, q + 2);
    } else {
      code = 2;
      append_i32(stream, d);
    }
    table[k >> 2] = static_cast<std::uint8_t>(table[k >> 2] | (code << (2 * (k & 3))));
  }
}

inline std::vector<std::uint8_t> encode_hnd(const std::vector<std::uint32_t>& p, std::uint32_t w, std::uint32_t h,
                                            const HndFields& f = {}) {
  auto b = hnd_header(w, h, f, 1024);
  std::vector<std::uint8_t> table, stream;
  varian_encode(p, w, h, table, stream);
  b.insert(b.end(), table.begin(), table.end());
  b.insert(b.end(), stream.begin(), stream.end());
  return b;
}

inline std::vector<std::uint8_t> encode_hnc(const std::vector<std::uint16_t>& p, std::uint32_t w, std::uint32_t h,
                                            const HndFields& f = {}) {
  auto b = hnd_header(w, h, f, 512);
  const auto* q = reinterpret_cast<const std::uint8_t*>(p.data());
  b.insert(b.end(), q, q + 2 * p.size());
  return b;
}

struct XimFields {
  double kv_source_rtn = 0, gantry = 90, pixel_cm = 0.0388, det_lat_cm = 0, det_lng_cm = 0, norm = 1000;
};

inline std::vector<std::uint8_t> encode_xim(const std::vector<std::uint32_t>& p, std::int32_t w, std::int32_t h,
                                            bool compressed, const XimFields& f = {}) {
  const std::uint8_t id[8] = {'V', 'M', 'S', '.', 'X', 'I', 0, 0};
  std::vector<std::uint8_t> b(id, id + 8);
  append_i32(b, 2);
  append_i32(b, w);
  append_i32(b, h);
  append_i32(b, 32);
  append_i32(b, 4);
  append_i32(b, compressed ? 1 : 0);
  if (w * h > 0 && compressed) {
    std::vector<std::uint8_t> table, stream;
    varian_encode(p, static_cast<std::uint32_t>(w), static_cast<std::uint32_t>(h), table, stream);
    append_i32(b, static_cast<std::int32_t>(table.size()));
    b.insert(b.end(), table.begin(), table.end());
    append_i32(b, static_cast<std::int32_t>(stream.size()));
    b.insert(b.end(), stream.begin(), stream.end());
    append_i32(b, w * h * 4);
  } else if (w * h > 0) {
    append_i32(b, w * h * 4);
    for (auto v : p) append_i32(b, static_cast<std::int32_t>(v));
  } else {
    append_i32(b, 0);
  }
  append_i32(b, 2);  // histogram
  append_i32(b, 7);
  append_i32(b, 9);
  struct P {
    const char* name;
    double v;
  };
  const P props[] = {{"KVSourceRtn", f.kv_source_rtn}, {"GantryRtn", f.gantry}, {"PixelWidth", f.pixel_cm},
                     {"PixelHeight", f.pixel_cm},      {"KVDetectorLat", f.det_lat_cm}, {"KVNormChamber", f.norm},
                     {"KVDetectorLng", f.det_lng_cm}};
  append_i32(b, 9);
  for (const auto& pr : props) {
    append_i32(b, static_cast<std::int32_t>(std::strlen(pr.name)));
    b.insert(b.end(), pr.name, pr.name + std::strlen(pr.name));
    append_i32(b, 1);
    append_f64(b, pr.v);
  }
  const char* sn = "Label";
  append_i32(b, 5);
  b.insert(b.end(), sn, sn + 5);
  append_i32(b, 2);
  append_i32(b, 3);
  b.insert(b.end(), {'a', 'b', 'c'});
  const char* an = "Arr";
  append_i32(b, 3);
  b.insert(b.end(), an, an + 3);
  append_i32(b, 4);
  append_i32(b, 16);
  append_f64(b, 1.5);
  append_f64(b, 2.5);
  return b;
}

inline void write_bytes(const std::string& path, const std::vector<std::uint8_t>& b) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}
inline void write_text(const std::string& path, const std::string& s) {
  std::ofstream f(path, std::ios::binary);
  f << s;
}

}  // namespace ct4d::ingest::test
