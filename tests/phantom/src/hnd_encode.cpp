#include <cstring>

#include "ct4d/core/errors.hpp"
#include "ct4d/phantom/acquisition.hpp"

namespace ct4d::phantom {

namespace {

constexpr double kNotAvailable = 99999999.0;

void put_u32(std::vector<std::uint8_t>& b, std::size_t off, std::uint32_t v) {
  for (int k = 0; k < 4; ++k) b[off + k] = static_cast<std::uint8_t>(v >> (8 * k));
}
void put_f64(std::vector<std::uint8_t>& b, std::size_t off, double v) {
  std::uint64_t u;
  std::memcpy(&u, &v, 8);
  for (int k = 0; k < 8; ++k) b[off + k] = static_cast<std::uint8_t>(u >> (8 * k));
}
void put_str(std::vector<std::uint8_t>& b, std::size_t off, std::size_t n, const std::string& s) {
  for (std::size_t k = 0; k < n; ++k) b[off + k] = k < s.size() ? static_cast<std::uint8_t>(s[k]) : 0;
}

}  // namespace

std::vector<std::uint8_t> encode_hnd(const HndFields& h, const std::uint32_t* p, std::uint32_t w, std::uint32_t ht) {
  if (w < 4 || ht < 2 || w % 4 != 0)
    throw InvalidArgument("encode_hnd: size " + std::to_string(w) + "x" + std::to_string(ht) +
                          " (width must be a multiple of 4, at least 4x2)");
  const std::size_t n = static_cast<std::size_t>(w) * ht;
  const std::size_t table_bytes = static_cast<std::size_t>(ht - 1) * w / 4;
  std::vector<std::uint8_t> out(1024 + table_bytes, 0);
  // Header (offsets per formats.md).
  put_str(out, 0, 32, "VARIAN_VA_INTERNAL_HND_1.0");
  put_u32(out, 32, static_cast<std::uint32_t>(1024 + 4 * n));  // uncompressed length, as on the real file
  put_str(out, 44, 8, h.creation_date);
  put_str(out, 52, 8, h.creation_time);
  put_str(out, 60, 16, h.patient_id);
  put_u32(out, 120, w);
  put_u32(out, 124, ht);
  put_f64(out, 128, kNotAvailable);
  put_str(out, 136, 16, "CBCT");
  put_str(out, 164, 4, "SPI");
  const double f64[] = {h.gantry_rtn_deg, h.sad_cm, kNotAvailable, kNotAvailable, kNotAvailable, kNotAvailable,
                        kNotAvailable, kNotAvailable, kNotAvailable, kNotAvailable, -h.blade_x_mm, h.blade_x_mm,
                        -h.blade_y_mm, h.blade_y_mm, h.idu_pos_lng_cm, h.idu_pos_lat_cm, h.idu_pos_vrt_cm, 0.0,
                        kNotAvailable, kNotAvailable, kNotAvailable, kNotAvailable, kNotAvailable,
                        h.idu_resolution_x_mm, h.idu_resolution_y_mm, h.image_resolution_x_mm,
                        h.image_resolution_y_mm, 0.0, 0.0, h.kv, h.ma, 0.0015, 0.0015,
                        h.ct_projection_angle_deg, h.norm_chamber, h.gating_time_tag_s, 0.0, 0.0, 0.0, 0.0};
  static_assert(sizeof(f64) / sizeof(double) == 40, "40 doubles from offset 168 to 488");
  for (int k = 0; k < 40; ++k) put_f64(out, 168 + 8 * static_cast<std::size_t>(k), f64[k]);
  // Raw first row and first pixel of row 2.
  for (std::size_t i = 0; i <= w; ++i) {
    out.resize(out.size() + 4);
    put_u32(out, out.size() - 4, p[i]);
  }
  // One difference per remaining pixel; codes packed from the low bits of the table.
  std::uint8_t* table = out.data() + 1024;
  out.reserve(out.size() + (n - w - 1) * 2);
  for (std::size_t i = w + 1; i < n; ++i) {
    const std::uint32_t pred = p[i - 1] + p[i - w] - p[i - w - 1];
    const std::int32_t d = static_cast<std::int32_t>(p[i] - pred);
    const std::size_t k = i - (w + 1);
    int code;
    if (d >= -128 && d <= 127) {
      code = 0;
      out.push_back(static_cast<std::uint8_t>(static_cast<std::int8_t>(d)));
    } else if (d >= -32768 && d <= 32767) {
      code = 1;
      const std::uint16_t u = static_cast<std::uint16_t>(static_cast<std::int16_t>(d));
      out.push_back(static_cast<std::uint8_t>(u));
      out.push_back(static_cast<std::uint8_t>(u >> 8));
    } else {
      code = 2;
      const std::uint32_t u = static_cast<std::uint32_t>(d);
      for (int b = 0; b < 4; ++b) out.push_back(static_cast<std::uint8_t>(u >> (8 * b)));
    }
    table = out.data() + 1024;  // push_back may move the buffer
    table[k >> 2] = static_cast<std::uint8_t>(table[k >> 2] | (code << (2 * (k & 3))));
  }
  return out;
}

std::string vxp_text(const std::vector<VxpSample>& s, double rate, const std::string& patient_id, const std::string& date) {
  if (s.empty()) throw InvalidArgument("vxp_text: no samples");
  std::string t;
  t.reserve(s.size() * 36 + 256);
  char b[160];
  const double total = static_cast<double>(s.back().timestamp_ms - s.front().timestamp_ms) / 1000.0;
  t += "[Header]\r\nCRC=0\r\nVersion=1.6\r\nData_layout=amplitude,phase,timestamp,validflag,ttlin,mark,ttlout\r\n";
  t += "Patient_ID=" + patient_id + "\r\nDate=" + date + "\r\n";
  std::snprintf(b, sizeof b, "Total_study_time=%.3f\r\nSamples_per_second=%g\r\nScale_factor=10.0\r\n[Data]\r\n", total, rate);
  t += b;
  for (const VxpSample& x : s) {
    const char mark[2] = {x.mark, 0};
    std::snprintf(b, sizeof b, "%.4f,%.4f,%lld,%d,%d,%s,%d\r\n", x.amplitude_cm, x.phase_rad,
                  static_cast<long long>(x.timestamp_ms), x.validflag, x.ttlin, mark, x.ttlout);
    t += b;
  }
  return t;
}

}  // namespace ct4d::phantom
