// Varian projection files: HND (compressed), HNC (uint16), XIM (TrueBeam).

#include <cmath>
#include <cstring>

#include "ct4d/ingest.hpp"
#include "util.hpp"

namespace ct4d::ingest {

using detail::ByteReader;
using detail::num;
using detail::printable;

namespace {

constexpr std::uint32_t kMaxSide = 16384;
constexpr std::size_t kHndHeader = 1024;
constexpr std::size_t kHncHeader = 512;

bool available(double v) { return std::isfinite(v) && v != kVarianNotAvailable; }

void check_size(std::uint32_t w, std::uint32_t h, const std::string& source, const char* fx, const char* fy) {
  if (w == 0 || w > kMaxSide) throw InputError(source, fx, std::to_string(w), "outside 1.." + std::to_string(kMaxSide));
  if (h == 0 || h > kMaxSide) throw InputError(source, fy, std::to_string(h), "outside 1.." + std::to_string(kMaxSide));
}

/// The core of Varian's lossless scheme: a 2-bit code table and a stream of W+1 raw
/// 32-bit pixels followed by one 1/2/4-byte signed difference per pixel.
std::vector<std::uint32_t> decode_stream(const std::uint8_t* table, std::size_t table_size,
                                         const std::uint8_t* stream, std::size_t stream_size,
                                         std::uint32_t w, std::uint32_t h, const std::string& source,
                                         std::size_t& stream_used) {
  const std::uint64_t n = static_cast<std::uint64_t>(w) * h;
  const std::uint64_t ndiff = n > w + 1ull ? n - w - 1 : 0;
  if ((ndiff + 3) / 4 > table_size)
    throw InputError(source, "lookup table", std::to_string(table_size) + " bytes",
                     "too short for " + std::to_string(ndiff) + " pixel codes");
  const std::uint64_t raw = 4ull * std::min<std::uint64_t>(n, w + 1ull);
  if (raw > stream_size)
    throw InputError(source, "first row", std::to_string(raw) + " bytes",
                     "runs past the end of the pixel stream (" + std::to_string(stream_size) + " bytes)");
  // Every length is known from the table: check the stream once, then decode unchecked.
  static const std::uint8_t kBytes[4] = {1, 2, 4, 0};
  std::uint64_t need = raw;
  const std::uint64_t full = ndiff / 4;
  for (std::uint64_t k = 0; k < full; ++k) {
    const std::uint8_t c = table[k];
    const std::uint8_t b0 = kBytes[c & 3], b1 = kBytes[(c >> 2) & 3], b2 = kBytes[(c >> 4) & 3], b3 = kBytes[c >> 6];
    if (!(b0 && b1 && b2 && b3))
      throw InputError(source, "lookup table byte " + std::to_string(k), std::to_string(c), "holds code 3 (undefined)");
    need += b0 + b1 + b2 + b3;
  }
  for (std::uint64_t k = full * 4; k < ndiff; ++k) {
    const std::uint8_t c = (table[k >> 2] >> (2 * (k & 3))) & 3;
    if (c == 3) throw InputError(source, "lookup table byte " + std::to_string(k >> 2), "code 3", "undefined code");
    need += kBytes[c];
  }
  if (need > stream_size)
    throw InputError(source, "pixel stream", std::to_string(need) + " bytes needed",
                     "runs past the end of the file (" + std::to_string(stream_size) + " bytes available)");
  std::vector<std::uint32_t> p(n);
  const std::size_t nraw = static_cast<std::size_t>(raw / 4);
  std::memcpy(p.data(), stream, raw);
  const std::uint8_t* s = stream + raw;
  std::uint32_t* q = p.data();
  std::size_t i = nraw;
  auto step = [&](unsigned c) {
    std::uint32_t d;
    if (c == 0) {
      d = static_cast<std::uint32_t>(static_cast<std::int32_t>(static_cast<std::int8_t>(*s)));
      s += 1;
    } else if (c == 1) {
      std::int16_t v;
      std::memcpy(&v, s, 2);
      d = static_cast<std::uint32_t>(static_cast<std::int32_t>(v));
      s += 2;
    } else {
      std::memcpy(&d, s, 4);
      s += 4;
    }
    q[i] = q[i - 1] + q[i - w] - q[i - w - 1] + d;
    ++i;
  };
  for (std::uint64_t k = 0; k < full; ++k) {  // four pixels per table byte
    const unsigned c = table[k];
    step(c & 3);
    step((c >> 2) & 3);
    step((c >> 4) & 3);
    step(c >> 6);
  }
  for (std::uint64_t k = full * 4; k < ndiff; ++k) step((table[k >> 2] >> (2 * (k & 3))) & 3);
  stream_used = static_cast<std::size_t>(need);
  return p;
}

void fill_from_hnd(RawProjection& r, const HndHeader& h) {
  r.width = h.size_x;
  r.height = h.size_y;
  r.gantry_deg = available(h.gantry_rtn) ? h.gantry_rtn : NAN;
  if (available(h.ct_projection_angle))
    r.rtk_angle_deg = h.ct_projection_angle;
  else if (available(h.gantry_rtn))
    r.rtk_angle_deg = h.gantry_rtn - 90.0;
  r.sad_mm = available(h.sad) ? 10.0 * h.sad : NAN;
  if (available(h.sfd) && h.sfd > 0)
    r.sdd_mm = 10.0 * h.sfd;
  else if (available(h.sad) && available(h.idu_pos_vrt))
    r.sdd_mm = 10.0 * (h.sad - h.idu_pos_vrt);
  r.pixel_u_mm = available(h.idu_resolution_x) ? h.idu_resolution_x : NAN;
  r.pixel_v_mm = available(h.idu_resolution_y) ? h.idu_resolution_y : NAN;
  r.detector_lat_mm = available(h.idu_pos_lat) ? 10.0 * h.idu_pos_lat : NAN;
  r.detector_lng_mm = available(h.idu_pos_lng) ? 10.0 * h.idu_pos_lng : NAN;
  r.norm_chamber = available(h.ct_norm_chamber) ? h.ct_norm_chamber : NAN;
  r.kv = available(h.xray_kv) ? h.xray_kv : NAN;
  r.ma = available(h.xray_ma) ? h.xray_ma : NAN;
  r.time_s = available(h.gating_time_tag) ? h.gating_time_tag : NAN;
  auto& o = r.header;
  auto s = [&](const char* k, const std::string& v) { o.emplace_back(k, v); };
  auto u = [&](const char* k, std::uint32_t v) { o.emplace_back(k, std::to_string(v)); };
  auto d = [&](const char* k, double v) { o.emplace_back(k, num(v)); };
  s("sFileType", h.file_type); u("FileLength", h.file_length); s("sChecksumSpec", h.checksum_spec);
  u("nCheckSum", h.checksum); s("sCreationDate", h.creation_date); s("sCreationTime", h.creation_time);
  s("sPatientID", h.patient_id); u("nPatientSer", h.patient_ser); s("sSeriesID", h.series_id);
  u("nSeriesSer", h.series_ser); s("sSliceID", h.slice_id); u("nSliceSer", h.slice_ser);
  u("SizeX", h.size_x); u("SizeY", h.size_y); d("dSliceZPos", h.slice_z_pos); s("sModality", h.modality);
  u("nWindow", h.window); u("nLevel", h.level); u("nPixelOffset", h.pixel_offset); s("sImageType", h.image_type);
  d("dGantryRtn", h.gantry_rtn); d("dSAD", h.sad); d("dSFD", h.sfd); d("dCollX1", h.coll_x1);
  d("dCollX2", h.coll_x2); d("dCollY1", h.coll_y1); d("dCollY2", h.coll_y2); d("dCollRtn", h.coll_rtn);
  d("dFieldX", h.field_x); d("dFieldY", h.field_y); d("dBladeX1", h.blade_x1); d("dBladeX2", h.blade_x2);
  d("dBladeY1", h.blade_y1); d("dBladeY2", h.blade_y2); d("dIDUPosLng", h.idu_pos_lng);
  d("dIDUPosLat", h.idu_pos_lat); d("dIDUPosVrt", h.idu_pos_vrt); d("dIDUPosRtn", h.idu_pos_rtn);
  d("dPatientSupportAngle", h.patient_support_angle); d("dTableTopEccentricAngle", h.table_top_eccentric_angle);
  d("dCouchVrt", h.couch_vrt); d("dCouchLng", h.couch_lng); d("dCouchLat", h.couch_lat);
  d("dIDUResolutionX", h.idu_resolution_x); d("dIDUResolutionY", h.idu_resolution_y);
  d("dImageResolutionX", h.image_resolution_x); d("dImageResolutionY", h.image_resolution_y);
  d("dEnergy", h.energy); d("dDoseRate", h.dose_rate); d("dXRayKV", h.xray_kv); d("dXRayMA", h.xray_ma);
  d("dMetersetExposure", h.meterset_exposure); d("dAcqAdjustment", h.acq_adjustment);
  d("dCTProjectionAngle", h.ct_projection_angle); d("dCTNormChamber", h.ct_norm_chamber);
  d("dGatingTimeTag", h.gating_time_tag); d("dGating4DInfoX", h.gating_4d_info_x);
  d("dGating4DInfoY", h.gating_4d_info_y); d("dGating4DInfoZ", h.gating_4d_info_z);
  d("dGating4DInfoTime", h.gating_4d_info_time);
}

}  // namespace

HndHeader parse_hnd_header(const std::uint8_t* bytes, std::size_t size, const std::string& source) {
  if (size < 488) throw InputError(source, "header", std::to_string(size) + " bytes", "shorter than the 488-byte HND header");
  HndHeader h;
  auto str = [&](std::size_t off, std::size_t n) { return printable(reinterpret_cast<const char*>(bytes + off), n); };
  auto u32 = [&](std::size_t off) {
    std::uint32_t v;
    std::memcpy(&v, bytes + off, 4);
    return v;
  };
  auto f64 = [&](std::size_t off) {
    double v;
    std::memcpy(&v, bytes + off, 8);
    return v;
  };
  h.file_type = str(0, 32);
  h.file_length = u32(32);
  h.checksum_spec = str(36, 4);
  h.checksum = u32(40);
  h.creation_date = str(44, 8);
  h.creation_time = str(52, 8);
  h.patient_id = str(60, 16);
  h.patient_ser = u32(76);
  h.series_id = str(80, 16);
  h.series_ser = u32(96);
  h.slice_id = str(100, 16);
  h.slice_ser = u32(116);
  h.size_x = u32(120);
  h.size_y = u32(124);
  h.slice_z_pos = f64(128);
  h.modality = str(136, 16);
  h.window = u32(152);
  h.level = u32(156);
  h.pixel_offset = u32(160);
  h.image_type = str(164, 4);
  double* fields[] = {&h.gantry_rtn, &h.sad, &h.sfd, &h.coll_x1, &h.coll_x2, &h.coll_y1, &h.coll_y2, &h.coll_rtn,
                      &h.field_x, &h.field_y, &h.blade_x1, &h.blade_x2, &h.blade_y1, &h.blade_y2, &h.idu_pos_lng,
                      &h.idu_pos_lat, &h.idu_pos_vrt, &h.idu_pos_rtn, &h.patient_support_angle,
                      &h.table_top_eccentric_angle, &h.couch_vrt, &h.couch_lng, &h.couch_lat,
                      &h.idu_resolution_x, &h.idu_resolution_y, &h.image_resolution_x, &h.image_resolution_y,
                      &h.energy, &h.dose_rate, &h.xray_kv, &h.xray_ma, &h.meterset_exposure, &h.acq_adjustment,
                      &h.ct_projection_angle, &h.ct_norm_chamber, &h.gating_time_tag, &h.gating_4d_info_x,
                      &h.gating_4d_info_y, &h.gating_4d_info_z, &h.gating_4d_info_time};
  for (std::size_t k = 0; k < sizeof fields / sizeof fields[0]; ++k) *fields[k] = f64(168 + 8 * k);
  return h;
}

std::vector<std::uint32_t> decode_hnd_pixels(const std::uint8_t* bytes, std::size_t size, std::uint32_t w,
                                             std::uint32_t h, const std::string& source, std::size_t* consumed) {
  check_size(w, h, source, "SizeX", "SizeY");
  const std::uint64_t table = static_cast<std::uint64_t>(h - 1) * w / 4;
  const std::uint64_t n = static_cast<std::uint64_t>(w) * h;
  // Smallest possible file: header, table, W+1 raw pixels, one byte per difference.
  const std::uint64_t min_size = kHndHeader + table + 4ull * std::min<std::uint64_t>(n, w + 1ull) +
                                 (n > w + 1ull ? n - w - 1 : 0);
  if (min_size > size)
    throw InputError(source, "SizeX x SizeY", std::to_string(w) + " x " + std::to_string(h),
                     "needs at least " + std::to_string(min_size) + " bytes, the file has " + std::to_string(size));
  std::size_t used = 0;
  auto p = decode_stream(bytes + kHndHeader, static_cast<std::size_t>(table), bytes + kHndHeader + table,
                         size - kHndHeader - static_cast<std::size_t>(table), w, h, source, used);
  const std::size_t end = kHndHeader + static_cast<std::size_t>(table) + used;
  // Size fields that leave much of the stream unread describe another image than the one
  // stored (a few bytes of padding pass).
  const std::size_t unread = size - end, stream = size - kHndHeader;
  if (unread > 64 && unread > stream / 10)
    throw InputError(source, "SizeX x SizeY", std::to_string(w) + " x " + std::to_string(h),
                     "decodes " + std::to_string(end) + " of the file's " + std::to_string(size) + " bytes (" +
                         std::to_string(unread) + " unread): the header disagrees with the data");
  if (consumed) *consumed = end;
  return p;
}

RawProjection parse_hnd(const std::uint8_t* bytes, std::size_t size, const std::string& source) {
  if (size < kHndHeader)
    throw InputError(source, "header", std::to_string(size) + " bytes", "shorter than the 1024-byte HND header");
  const HndHeader h = parse_hnd_header(bytes, size, source);
  RawProjection r;
  r.file = source;
  r.format = "HND";
  std::size_t used = 0;
  const auto px = decode_hnd_pixels(bytes, size, h.size_x, h.size_y, source, &used);
  fill_from_hnd(r, h);
  r.header.emplace_back("decoded_bytes", std::to_string(used));
  r.pixels.assign(px.begin(), px.end());
  return r;
}

RawProjection parse_hnc(const std::uint8_t* bytes, std::size_t size, const std::string& source) {
  if (size < kHncHeader)
    throw InputError(source, "header", std::to_string(size) + " bytes", "shorter than the 512-byte HNC header");
  const HndHeader h = parse_hnd_header(bytes, size, source);
  check_size(h.size_x, h.size_y, source, "SizeX", "SizeY");
  const std::uint64_t need = kHncHeader + 2ull * h.size_x * h.size_y;
  if (need > size)
    throw InputError(source, "SizeX x SizeY", std::to_string(h.size_x) + " x " + std::to_string(h.size_y),
                     "needs " + std::to_string(need) + " bytes, the file has " + std::to_string(size));
  RawProjection r;
  r.file = source;
  r.format = "HNC";
  fill_from_hnd(r, h);
  const std::size_t n = static_cast<std::size_t>(h.size_x) * h.size_y;
  r.pixels.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    std::uint16_t v;
    std::memcpy(&v, bytes + kHncHeader + 2 * i, 2);
    r.pixels[i] = v;
  }
  return r;
}

RawProjection parse_xim(const std::uint8_t* bytes, std::size_t size, const std::string& source,
                        std::vector<XimProperty>* properties) {
  ByteReader rd(bytes, size, source);
  RawProjection r;
  r.file = source;
  r.format = "XIM";
  const std::string ident = rd.chars(8, "identifier");
  const std::int32_t version = rd.i32("version");
  const std::int32_t w = rd.i32("width"), h = rd.i32("height");
  const std::int32_t bits = rd.i32("bitsPerPixel"), bpp = rd.i32("bytesPerPixel");
  const std::int32_t compression = rd.i32("compressionIndicator");
  auto& o = r.header;
  o.emplace_back("identifier", printable(ident.data(), 8));
  o.emplace_back("version", std::to_string(version));
  o.emplace_back("width", std::to_string(w));
  o.emplace_back("height", std::to_string(h));
  o.emplace_back("bitsPerPixel", std::to_string(bits));
  o.emplace_back("bytesPerPixel", std::to_string(bpp));
  o.emplace_back("compressionIndicator", std::to_string(compression));
  if (ident.compare(0, 6, "VMS.XI") != 0)
    throw InputError(source, "identifier", "'" + printable(ident.data(), 8) + "'", "not an XIM file (VMS.XI)");
  if (w < 0 || h < 0 || static_cast<std::uint32_t>(w) > kMaxSide || static_cast<std::uint32_t>(h) > kMaxSide)
    throw InputError(source, "width x height", std::to_string(w) + " x " + std::to_string(h), "outside 0..16384");
  r.width = w;
  r.height = h;
  r.empty_frame = (w == 0 || h == 0);
  const std::uint64_t n = static_cast<std::uint64_t>(w) * static_cast<std::uint64_t>(h);
  if (compression == 1) {
    const std::int32_t lut = rd.i32("lookUpTableSize");
    if (lut < 0) throw InputError(source, "lookUpTableSize", std::to_string(lut), "negative");
    rd.need(static_cast<std::size_t>(lut), "lookup table");
    const std::uint8_t* table = rd.here();
    rd.skip(static_cast<std::size_t>(lut), "lookup table");
    const std::int32_t csize = rd.i32("compressedPixelBufferSize");
    if (csize < 0) throw InputError(source, "compressedPixelBufferSize", std::to_string(csize), "negative");
    rd.need(static_cast<std::size_t>(csize), "compressed pixel buffer");
    const std::uint8_t* stream = rd.here();
    if (!r.empty_frame) {
      if (n > static_cast<std::uint64_t>(csize) + 3 * (w + 1ull))
        throw InputError(source, "width x height", std::to_string(w) + " x " + std::to_string(h),
                         "more pixels than the " + std::to_string(csize) + "-byte compressed buffer can hold");
      std::size_t used = 0;
      const auto px = decode_stream(table, static_cast<std::size_t>(lut), stream, static_cast<std::size_t>(csize),
                                    static_cast<std::uint32_t>(w), static_cast<std::uint32_t>(h), source, used);
      r.pixels.resize(px.size());
      for (std::size_t i = 0; i < px.size(); ++i) r.pixels[i] = static_cast<float>(static_cast<std::int32_t>(px[i]));
    }
    rd.skip(static_cast<std::size_t>(csize), "compressed pixel buffer");
    const std::int32_t usize = rd.i32("uncompressedPixelBufferSize");
    o.emplace_back("uncompressedPixelBufferSize", std::to_string(usize));
  } else if (compression == 0) {
    const std::int32_t usize = rd.i32("uncompressedPixelBufferSize");
    if (usize < 0) throw InputError(source, "uncompressedPixelBufferSize", std::to_string(usize), "negative");
    rd.need(static_cast<std::size_t>(usize), "pixel buffer");
    if (!r.empty_frame) {
      if (bpp != 1 && bpp != 2 && bpp != 4)
        throw InputError(source, "bytesPerPixel", std::to_string(bpp), "only 1, 2 or 4 are supported");
      if (n * static_cast<std::uint64_t>(bpp) > static_cast<std::uint64_t>(usize))
        throw InputError(source, "width x height", std::to_string(w) + " x " + std::to_string(h),
                         "needs " + std::to_string(n * bpp) + " bytes, the pixel buffer has " + std::to_string(usize));
      r.pixels.resize(static_cast<std::size_t>(n));
      const std::uint8_t* p = rd.here();
      for (std::size_t i = 0; i < n; ++i) {
        if (bpp == 4) {
          std::int32_t v;
          std::memcpy(&v, p + 4 * i, 4);
          r.pixels[i] = static_cast<float>(v);
        } else if (bpp == 2) {
          std::uint16_t v;
          std::memcpy(&v, p + 2 * i, 2);
          r.pixels[i] = v;
        } else {
          r.pixels[i] = p[i];
        }
      }
    }
    rd.skip(static_cast<std::size_t>(usize), "pixel buffer");
  } else {
    throw InputError(source, "compressionIndicator", std::to_string(compression), "expected 0 or 1");
  }
  const std::int32_t bins = rd.i32("histogram bins");
  if (bins < 0) throw InputError(source, "histogram bins", std::to_string(bins), "negative");
  rd.skip(4ull * static_cast<std::uint32_t>(bins), "histogram");
  const std::int32_t nprop = rd.i32("property count");
  if (nprop < 0) throw InputError(source, "property count", std::to_string(nprop), "negative");
  std::vector<XimProperty> props;
  for (std::int32_t k = 0; k < nprop; ++k) {
    const std::string where = "property " + std::to_string(k);
    const std::int32_t len = rd.i32(where + " name length");
    if (len < 0 || len > 4096) throw InputError(source, where + " name length", std::to_string(len), "outside 0..4096");
    XimProperty p;
    const std::string nm = rd.chars(static_cast<std::size_t>(len), where + " name");
    p.name = printable(nm.data(), nm.size());
    p.type = rd.i32(where + " type");
    const std::string field = "property " + p.name;
    switch (p.type) {
      case 0: p.number = rd.i32(field); break;
      case 1: p.number = rd.f64(field); break;
      case 2: {
        const std::int32_t l = rd.i32(field + " length");
        if (l < 0) throw InputError(source, field + " length", std::to_string(l), "negative");
        const std::string t = rd.chars(static_cast<std::size_t>(l), field);
        p.text = printable(t.data(), t.size());
        break;
      }
      case 4:
      case 5: {
        const std::int32_t l = rd.i32(field + " length");
        const int el = p.type == 4 ? 8 : 4;
        if (l < 0 || l % el != 0)
          throw InputError(source, field + " length", std::to_string(l), "not a multiple of " + std::to_string(el));
        rd.need(static_cast<std::size_t>(l), field);
        for (std::int32_t e = 0; e < l / el; ++e) p.numbers.push_back(p.type == 4 ? rd.f64(field) : rd.i32(field));
        break;
      }
      default: throw InputError(source, field + " type", std::to_string(p.type), "unknown property type");
    }
    props.push_back(std::move(p));
  }
  auto get = [&](const char* name) -> double {
    for (const auto& p : props)
      if (p.name == name && (p.type == 0 || p.type == 1)) return p.number;
    return NAN;
  };
  r.gantry_deg = get("GantryRtn");
  // TrueBeam's KVSourceRtn runs against RTK's gantry angle (as RTK's ProBeam reader takes it).
  r.rtk_angle_deg = 180.0 - get("KVSourceRtn");
  const double pw = get("PixelWidth"), ph = get("PixelHeight");
  r.pixel_u_mm = 10.0 * pw;
  r.pixel_v_mm = 10.0 * ph;
  r.detector_lat_mm = 10.0 * get("KVDetectorLat");
  r.detector_lng_mm = 10.0 * get("KVDetectorLng");
  r.norm_chamber = get("KVNormChamber");
  r.kv = get("KVKiloVolts");
  r.ma = get("KVMilliAmperes");
  for (const auto& p : props) {
    std::string v;
    if (p.type == 0 || p.type == 1) v = num(p.number);
    else if (p.type == 2) v = p.text;
    else v = "[" + std::to_string(p.numbers.size()) + " values]";
    o.emplace_back(p.name, v);
  }
  if (properties) *properties = std::move(props);
  return r;
}

}  // namespace ct4d::ingest
