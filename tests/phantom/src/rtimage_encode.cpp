// A DICOM RT Image encoder written from PS3.5 (explicit VR little endian) and PS3.10
// (file meta information), independent of DCMTK on purpose: ingest reads these files
// through DCMTK, so the two sides check each other.
#include <cmath>
#include <cstdio>
#include <map>

#include "ct4d/core/errors.hpp"
#include "ct4d/phantom/acquisition.hpp"

namespace ct4d::phantom {

namespace {

using Bytes = std::vector<std::uint8_t>;
using Tag = std::pair<std::uint16_t, std::uint16_t>;

struct Element {
  std::string vr;
  Bytes value;
};

void put16(Bytes& b, std::uint16_t v) {
  b.push_back(static_cast<std::uint8_t>(v));
  b.push_back(static_cast<std::uint8_t>(v >> 8));
}
void put32(Bytes& b, std::uint32_t v) {
  for (int k = 0; k < 4; ++k) b.push_back(static_cast<std::uint8_t>(v >> (8 * k)));
}

/// PS3.5 7.1.2: these VRs have two reserved bytes and a 32-bit length.
bool long_form(const std::string& vr) { return vr == "OB" || vr == "OW" || vr == "SQ" || vr == "UN" || vr == "UT"; }

void encode(Bytes& out, const Tag& t, const Element& e) {
  put16(out, t.first);
  put16(out, t.second);
  out.push_back(static_cast<std::uint8_t>(e.vr[0]));
  out.push_back(static_cast<std::uint8_t>(e.vr[1]));
  Bytes v = e.value;
  if (v.size() % 2) v.push_back(e.vr == "UI" || e.vr == "OB" ? 0 : ' ');  // PS3.5 6.2: even lengths
  if (long_form(e.vr)) {
    put16(out, 0);
    put32(out, static_cast<std::uint32_t>(v.size()));
  } else {
    if (v.size() > 0xFFFF) throw InvalidArgument("encode_rt_image: value too long for " + e.vr);
    put16(out, static_cast<std::uint16_t>(v.size()));
  }
  out.insert(out.end(), v.begin(), v.end());
}

class Dataset {
 public:
  void text(std::uint16_t g, std::uint16_t e, const std::string& vr, const std::string& s) {
    el_[{g, e}] = {vr, Bytes(s.begin(), s.end())};
  }
  void ds(std::uint16_t g, std::uint16_t e, std::initializer_list<double> v) {
    std::string s;
    for (double x : v) {
      char buf[32];
      std::snprintf(buf, sizeof buf, "%.10g", x);  // DS: at most 16 characters a value
      std::string one(buf);
      if (one.size() > 16) {
        std::snprintf(buf, sizeof buf, "%.8g", x);
        one = buf;
      }
      s += (s.empty() ? "" : "\\") + one;
    }
    text(g, e, "DS", s);
  }
  void us(std::uint16_t g, std::uint16_t e, std::uint16_t v) {
    Bytes b;
    put16(b, v);
    el_[{g, e}] = {"US", b};
  }
  void raw(std::uint16_t g, std::uint16_t e, const std::string& vr, Bytes b) { el_[{g, e}] = {vr, std::move(b)}; }
  Bytes bytes() const {
    Bytes out;
    for (const auto& [t, e] : el_) encode(out, t, e);  // std::map keeps tags ascending (PS3.5 7.1)
    return out;
  }

 private:
  std::map<Tag, Element> el_;
};

void need_uid(const std::string& uid, const char* what) {
  bool ok = !uid.empty() && uid.size() <= 64;
  for (char c : uid) ok = ok && ((c >= '0' && c <= '9') || c == '.');
  if (!ok) throw InvalidArgument(std::string("encode_rt_image: ") + what + " '" + uid + "' is not a UID");
}

}  // namespace

std::vector<std::uint8_t> encode_rt_image(const RtImageFields& f, const std::uint16_t* pixels, std::uint32_t w,
                                          std::uint32_t h) {
  if (w == 0 || h == 0 || w > 65535 || h > 65535)
    throw InvalidArgument("encode_rt_image: size " + std::to_string(w) + "x" + std::to_string(h));
  need_uid(f.study_uid, "study UID");
  need_uid(f.series_uid, "series UID");
  need_uid(f.sop_uid, "SOP instance UID");
  const std::string sop_class = "1.2.840.10008.5.1.4.1.1.481.1";  // RT Image Storage
  const std::string explicit_le = "1.2.840.10008.1.2.1";

  Dataset d;
  d.text(0x0008, 0x0008, "CS", "ORIGINAL\\PRIMARY\\RADIOGRAPH");
  d.text(0x0008, 0x0016, "UI", sop_class);
  d.text(0x0008, 0x0018, "UI", f.sop_uid);
  d.text(0x0008, 0x0020, "DA", f.acquisition_date);
  d.text(0x0008, 0x0022, "DA", f.acquisition_date);
  d.text(0x0008, 0x0030, "TM", f.acquisition_time);
  d.text(0x0008, 0x0032, "TM", f.acquisition_time);
  d.text(0x0008, 0x0050, "SH", "");
  d.text(0x0008, 0x0060, "CS", "RTIMAGE");
  d.text(0x0008, 0x0064, "CS", "DI");
  d.text(0x0008, 0x0070, "LO", "ct4d phantom");
  d.text(0x0008, 0x0090, "PN", "");
  d.text(0x0010, 0x0010, "PN", f.patient_name);
  d.text(0x0010, 0x0020, "LO", f.patient_id);
  d.text(0x0010, 0x0030, "DA", "");
  d.text(0x0010, 0x0040, "CS", "");
  d.text(0x0008, 0x1070, "PN", "");  // Operators' Name
  d.text(0x300A, 0x00B3, "CS", "");  // Primary Dosimeter Unit (a kV image has none)
  d.text(0x0020, 0x000D, "UI", f.study_uid);
  d.text(0x0020, 0x000E, "UI", f.series_uid);
  d.text(0x0020, 0x0010, "SH", "1");
  d.text(0x0020, 0x0011, "IS", std::to_string(f.series_number));
  d.text(0x0020, 0x0013, "IS", std::to_string(f.instance_number));
  d.text(0x0020, 0x0020, "CS", "");
  d.us(0x0028, 0x0002, 1);
  d.text(0x0028, 0x0004, "CS", "MONOCHROME2");
  d.us(0x0028, 0x0010, static_cast<std::uint16_t>(h));
  d.us(0x0028, 0x0011, static_cast<std::uint16_t>(w));
  d.us(0x0028, 0x0100, 16);
  d.us(0x0028, 0x0101, 16);
  d.us(0x0028, 0x0102, 15);
  d.us(0x0028, 0x0103, 0);
  d.ds(0x0028, 0x1052, {f.rescale_intercept});
  d.ds(0x0028, 0x1053, {f.rescale_slope});
  d.text(0x0028, 0x1054, "LO", "US");  // Rescale Type: unspecified (detector counts)
  d.text(0x3002, 0x0002, "SH", "kV " + std::to_string(f.instance_number));
  d.text(0x3002, 0x000C, "CS", f.image_plane);
  d.ds(0x3002, 0x000D, {f.detector_dx_mm, f.detector_dy_mm, f.sad_mm - f.sid_mm});
  d.ds(0x3002, 0x000E, {f.receptor_angle_deg});
  d.ds(0x3002, 0x0011, {f.pixel_mm, f.pixel_mm});
  d.ds(0x3002, 0x0012, {f.detector_dx_mm - 0.5 * (w - 1.0) * f.pixel_mm, f.detector_dy_mm + 0.5 * (h - 1.0) * f.pixel_mm});
  d.text(0x3002, 0x0020, "SH", "PHANTOM-OBI");
  d.ds(0x3002, 0x0022, {f.sad_mm});
  d.ds(0x3002, 0x0026, {f.sid_mm});
  d.ds(0x300A, 0x011E, {f.gantry_deg});
  d.ds(0x300A, 0x0120, {0.0});
  d.ds(0x300A, 0x0122, {0.0});
  Bytes px;
  px.reserve(2 * static_cast<std::size_t>(w) * h);
  for (std::size_t i = 0; i < static_cast<std::size_t>(w) * h; ++i) put16(px, pixels[i]);
  d.raw(0x7FE0, 0x0010, "OW", std::move(px));

  Dataset meta;
  meta.raw(0x0002, 0x0001, "OB", {0, 1});
  meta.text(0x0002, 0x0002, "UI", sop_class);
  meta.text(0x0002, 0x0003, "UI", f.sop_uid);
  meta.text(0x0002, 0x0010, "UI", explicit_le);
  meta.text(0x0002, 0x0012, "UI", "2.25.278381037801238846896530444161049438002");  // a UUID-derived UID (PS3.5 B.2)
  meta.text(0x0002, 0x0013, "SH", "CT4D_PHANTOM");
  const Bytes mb = meta.bytes();
  Bytes out(128, 0);
  for (char c : std::string("DICM")) out.push_back(static_cast<std::uint8_t>(c));
  Bytes len;
  put32(len, static_cast<std::uint32_t>(mb.size()));
  encode(out, {0x0002, 0x0000}, {"UL", len});
  out.insert(out.end(), mb.begin(), mb.end());
  const Bytes db = d.bytes();
  out.insert(out.end(), db.begin(), db.end());
  return out;
}

}  // namespace ct4d::phantom
