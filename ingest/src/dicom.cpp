// DICOM through DCMTK: RT Image and XA/DX-style projections, CT series.

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>
#include <tuple>

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcistrmb.h>
#include <dcmtk/dcmdata/dcuid.h>

#include "ct4d/ingest.hpp"
#include "dicom_internal.hpp"
#include "util.hpp"

namespace ct4d::ingest {

using detail::num;

namespace detail {

namespace {

/// Walks the Part 10 byte stream (meta group, then the dataset in its transfer syntax)
/// and refuses any element whose length runs past the end, before DCMTK allocates it.
void check_element_lengths(const std::uint8_t* b, std::size_t n, const std::string& source) {
  std::size_t pos = 132;
  bool explicit_vr = true, meta = true;
  auto u16 = [&](std::size_t at) { return static_cast<unsigned>(b[at] | (b[at + 1] << 8)); };
  auto u32 = [&](std::size_t at) {
    return static_cast<std::uint32_t>(b[at]) | (static_cast<std::uint32_t>(b[at + 1]) << 8) |
           (static_cast<std::uint32_t>(b[at + 2]) << 16) | (static_cast<std::uint32_t>(b[at + 3]) << 24);
  };
  std::string xfer;
  bool encapsulated = false;
  while (pos < n) {
    if (n - pos < 8) throw InputError(source, "DICOM element", "offset " + std::to_string(pos), "truncated element header");
    const unsigned group = u16(pos), elem = u16(pos + 2);
    if (meta && group != 0x0002) {
      meta = false;
      explicit_vr = xfer != "1.2.840.10008.1.2";
      if (xfer == "1.2.840.10008.1.2.2" || xfer == "1.2.840.10008.1.2.1.99") return;  // big endian / deflated: DCMTK alone
    }
    char tag[16];
    std::snprintf(tag, sizeof tag, "(%04X,%04X)", group, elem);
    std::uint64_t len;
    std::size_t head;
    bool sq = false;
    if (group == 0xFFFE) {
      len = u32(pos + 4);
      head = 8;
    } else if (explicit_vr) {
      const char vr[3] = {static_cast<char>(b[pos + 4]), static_cast<char>(b[pos + 5]), 0};
      const std::string v(vr);
      if (v == "OB" || v == "OW" || v == "OF" || v == "SQ" || v == "UT" || v == "UN" || v == "UC" || v == "UR" ||
          v == "OD" || v == "OL" || v == "OV" || v == "SV" || v == "UV") {
        if (n - pos < 12) throw InputError(source, std::string("element ") + tag, "offset " + std::to_string(pos), "truncated element header");
        len = u32(pos + 8);
        head = 12;
        sq = v == "SQ";
      } else {
        len = u16(pos + 6);
        head = 8;
      }
    } else {
      len = u32(pos + 4);
      head = 8;
    }
    pos += head;
    if (len == 0xFFFFFFFFu) {  // undefined length: its contents follow as elements
      // Encapsulated (compressed) pixel data: items of fragments, not elements, up to the
      // sequence delimiter. Each fragment must fit in the file; its bytes are DCMTK's.
      if (group == 0x7FE0 && elem == 0x0010) encapsulated = true;
      continue;
    }
    if (len > n - pos)
      throw InputError(source, std::string(encapsulated && group == 0xFFFE ? "pixel data fragment " : "element ") + tag + " length",
                       std::to_string(len) + " bytes",
                       "runs past the end of the file (" + std::to_string(n - pos) + " bytes left)" +
                           (encapsulated ? ": a compressed file cut short" : ""));
    if (encapsulated && group == 0xFFFE) {
      if (elem == 0xE0DD) encapsulated = false;  // sequence delimiter
      pos += static_cast<std::size_t>(len);      // a fragment (or the offset table)
      continue;
    }
    if (group == 0x0002 && elem == 0x0010) xfer = detail::trim(std::string(reinterpret_cast<const char*>(b + pos), static_cast<std::size_t>(len)));
    if (xfer.size() && xfer.back() == '\0') xfer.pop_back();
    if (group == 0xFFFE && elem == 0xE000) continue;  // item: descend
    if (sq) continue;                                 // sequence: descend
    pos += static_cast<std::size_t>(len);
  }
}

}  // namespace

DicomFile::DicomFile() = default;
DicomFile::~DicomFile() { delete static_cast<DcmFileFormat*>(ff_); }

void DicomFile::load(const std::uint8_t* bytes, std::size_t size, const std::string& source) {
  source_ = source;
  if (size < 132 || std::memcmp(bytes + 128, "DICM", 4) != 0)
    throw InputError(source, "preamble", std::to_string(size) + " bytes", "not a DICOM Part 10 file (no DICM at 128)");
  check_element_lengths(bytes, size, source);
  auto* ff = new DcmFileFormat();
  ff_ = ff;
  DcmInputBufferStream is;
  is.setBuffer(bytes, static_cast<offile_off_t>(size));
  is.setEos();
  ff->transferInit();
  const OFCondition c = ff->read(is, EXS_Unknown, EGL_noChange, DCM_MaxReadLength);
  ff->transferEnd();
  if (c.bad()) throw InputError(source, "DICOM stream", c.text(), "cannot be parsed");
  ds_ = ff->getDataset();
  if (!ds_) throw InputError(source, "DICOM dataset", "(none)", "no dataset");
}

static DcmDataset* dset(void* p) { return static_cast<DcmDataset*>(p); }

std::string DicomFile::str(const DcmTagKey& tag) const {
  OFString v;
  if (dset(ds_)->findAndGetOFStringArray(tag, v).bad()) return {};
  return trim(std::string(v.c_str()));
}

bool DicomFile::has(const DcmTagKey& tag) const { return dset(ds_)->tagExistsWithValue(tag); }

std::vector<double> DicomFile::numbers(const DcmTagKey& tag, const char* name) const {
  const std::string s = str(tag);
  std::vector<double> out;
  if (s.empty()) return out;
  for (const auto& part : split(s, '\\')) out.push_back(to_double(part, source_, name));
  return out;
}

double DicomFile::number(const DcmTagKey& tag, const char* name, double fallback) const {
  const auto v = numbers(tag, name);
  return v.empty() ? fallback : v[0];
}

std::vector<float> DicomFile::pixels(std::int64_t& rows, std::int64_t& cols) const {
  DcmDataset* ds = dset(ds_);
  Uint16 r = 0, c = 0, bits = 0, rep = 0, spp = 1;
  if (ds->findAndGetUint16(DCM_Rows, r).bad() || r == 0)
    throw InputError(source_, "Rows (0028,0010)", std::to_string(r), "missing or zero");
  if (ds->findAndGetUint16(DCM_Columns, c).bad() || c == 0)
    throw InputError(source_, "Columns (0028,0011)", std::to_string(c), "missing or zero");
  ds->findAndGetUint16(DCM_BitsAllocated, bits);
  ds->findAndGetUint16(DCM_PixelRepresentation, rep);
  ds->findAndGetUint16(DCM_SamplesPerPixel, spp);
  if (spp != 1) throw InputError(source_, "Samples per Pixel (0028,0002)", std::to_string(spp), "only 1 is supported");
  const std::string frames = str(DCM_NumberOfFrames);
  if (!frames.empty() && frames != "1")
    throw InputError(source_, "Number of Frames (0028,0008)", frames, "only single-frame images are supported");
  if (bits != 8 && bits != 16 && bits != 32)
    throw InputError(source_, "Bits Allocated (0028,0100)", std::to_string(bits), "only 8, 16 or 32");
  const std::size_t n = static_cast<std::size_t>(r) * c;
  const std::size_t bytes = n * (bits / 8);
  DcmElement* el = nullptr;
  if (ds->findAndGetElement(DCM_PixelData, el).bad() || !el)
    throw InputError(source_, "Pixel Data (7FE0,0010)", "(missing)", "no pixel data");
  const E_TransferSyntax xfer = ds->getOriginalXfer();
  const DcmXfer xf(xfer);
  if (xf.isEncapsulated())
    throw InputError(source_, "Transfer Syntax", xf.getXferID(), "compressed pixel data is not supported");
  if (el->getLength() < bytes)
    throw InputError(source_, "Pixel Data (7FE0,0010)", std::to_string(el->getLength()) + " bytes",
                     "shorter than Rows x Columns x Bits Allocated (" + std::to_string(bytes) + ")");
  if (el->getLength() > bytes + (bytes & 1))  // one pad byte makes an odd length even
    throw InputError(source_, "Rows x Columns x Bits Allocated",
                     std::to_string(r) + " x " + std::to_string(c) + " x " + std::to_string(bits),
                     "describe " + std::to_string(bytes) + " bytes but Pixel Data (7FE0,0010) holds " +
                         std::to_string(el->getLength()) + ": the header disagrees with the data");
  std::vector<float> out(n);
  if (bits == 8) {
    Uint8* p = nullptr;
    if (el->getUint8Array(p).bad() || !p) throw InputError(source_, "Pixel Data", "8 bit", "cannot be read");
    for (std::size_t i = 0; i < n; ++i) out[i] = rep ? static_cast<float>(static_cast<std::int8_t>(p[i])) : p[i];
  } else if (bits == 16) {
    Uint16* p = nullptr;
    if (el->getUint16Array(p).bad() || !p) {
      Uint8* b = nullptr;
      if (el->getUint8Array(b).bad() || !b) throw InputError(source_, "Pixel Data", "16 bit", "cannot be read");
      p = reinterpret_cast<Uint16*>(b);
    }
    for (std::size_t i = 0; i < n; ++i) {
      Uint16 v;
      std::memcpy(&v, reinterpret_cast<const std::uint8_t*>(p) + 2 * i, 2);
      out[i] = rep ? static_cast<float>(static_cast<std::int16_t>(v)) : v;
    }
  } else {
    Uint8* b = nullptr;
    if (el->getUint8Array(b).bad() || !b) throw InputError(source_, "Pixel Data", "32 bit", "cannot be read");
    for (std::size_t i = 0; i < n; ++i) {
      std::uint32_t v;
      std::memcpy(&v, b + 4 * i, 4);
      out[i] = rep ? static_cast<float>(static_cast<std::int32_t>(v)) : static_cast<float>(v);
    }
  }
  const double slope = number(DCM_RescaleSlope, "Rescale Slope (0028,1053)", 1.0);
  const double icpt = number(DCM_RescaleIntercept, "Rescale Intercept (0028,1052)", 0.0);
  if (slope != 1.0 || icpt != 0.0)
    for (auto& v : out) v = static_cast<float>(v * slope + icpt);
  rows = r;
  cols = c;
  return out;
}

void DicomFile::dump(std::vector<std::pair<std::string, std::string>>& out) const {
  DcmDataset* ds = dset(ds_);
  for (unsigned long i = 0; i < ds->card(); ++i) {
    DcmElement* e = ds->getElement(i);
    if (!e) continue;
    DcmTag t = e->getTag();
    if (t.getXTag() == DCM_PixelData) continue;
    if (e->ident() == EVR_SQ) continue;
    OFString v;
    if (e->getOFStringArray(v).bad()) continue;
    std::string s(v.c_str());
    if (s.size() > 256) s = s.substr(0, 256) + "...";
    char key[16];
    std::snprintf(key, sizeof key, "(%04X,%04X)", t.getGTag(), t.getETag());
    std::string name = t.getTagName() ? t.getTagName() : "Unknown";
    out.emplace_back(std::string(key) + " " + name, printable(s.data(), s.size()));
  }
}

/// Seconds since 1970-01-01 (UTC assumed) of DICOM DA + TM; NaN when absent.
double dicom_time_s(const std::string& da, const std::string& tm) {
  if (da.size() < 8 || tm.size() < 2) return NAN;
  long long y, m, d;
  if (!parse_int(da.substr(0, 4), y) || !parse_int(da.substr(4, 2), m) || !parse_int(da.substr(6, 2), d)) return NAN;
  if (m < 1 || m > 12 || d < 1 || d > 31) return NAN;
  y -= m <= 2;
  const long long era = (y >= 0 ? y : y - 399) / 400;
  const long long yoe = y - era * 400;
  const long long doy = (153 * (m + (m > 2 ? -3 : 9)) + 2) / 5 + d - 1;
  const long long doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
  const long long days = era * 146097 + doe - 719468;
  long long hh = 0, mm = 0;
  double ss = 0;
  std::string t = tm;
  t.erase(std::remove(t.begin(), t.end(), ':'), t.end());
  if (!parse_int(t.substr(0, 2), hh)) return NAN;
  if (t.size() >= 4 && !parse_int(t.substr(2, 2), mm)) return NAN;
  if (t.size() > 4 && !parse_double(t.substr(4), ss)) return NAN;
  return days * 86400.0 + hh * 3600.0 + mm * 60.0 + ss;
}

}  // namespace detail

RawProjection parse_dicom_projection(const std::uint8_t* bytes, std::size_t size, const std::string& source) {
  detail::DicomFile f;
  f.load(bytes, size, source);
  RawProjection r;
  r.file = source;
  r.format = "DICOM";
  f.dump(r.header);
  const std::string sop = f.str(DCM_SOPClassUID);
  const bool rt = sop == UID_RTImageStorage || f.has(DCM_RTImageSID);
  r.pixels = f.pixels(r.height, r.width);
  if (rt) {
    // The one conical geometry of the RT Image IOD: the imaging source at Gantry Angle,
    // the receptor opposite it, rows from +Y_r (top, superior at gantry 0 for a
    // head-first patient) down, columns along +X_r. Geometry the model does not hold is
    // refused, never ignored.
    r.gantry_deg = f.number(DCM_GantryAngle, "Gantry Angle (300A,011E)", NAN);
    r.rtk_angle_deg = r.gantry_deg;
    const std::string plane = f.str(DCM_RTImagePlane);
    if (!plane.empty() && plane != "NORMAL")
      throw InputError(source, "RT Image Plane (3002,000C)", plane, "only NORMAL (receptor perpendicular to the beam axis) is supported");
    const double rot = f.number(DCM_XRayImageReceptorAngle, "X-Ray Image Receptor Angle (3002,000E)", 0.0);
    if (std::abs(std::remainder(rot, 360.0)) > 0.01)
      throw InputError(source, "X-Ray Image Receptor Angle (3002,000E)", num(rot), "a rotated receptor is not supported");
    const double pitch = f.number(DCM_GantryPitchAngle, "Gantry Pitch Angle (300A,014A)", 0.0);
    if (std::abs(pitch) > 0.01)
      throw InputError(source, "Gantry Pitch Angle (300A,014A)", num(pitch), "a pitched gantry is not supported");
    r.sdd_mm = f.number(DCM_RTImageSID, "RT Image SID (3002,0026)", NAN);
    r.sad_mm = f.number(DCM_RadiationMachineSAD, "Radiation Machine SAD (3002,0022)", NAN);
    const auto ps = f.numbers(DCM_ImagePlanePixelSpacing, "Image Plane Pixel Spacing (3002,0011)");
    if (ps.size() == 2) {
      r.pixel_v_mm = ps[0];
      r.pixel_u_mm = ps[1];
    }
    const auto pos = f.numbers(DCM_RTImagePosition, "RT Image Position (3002,0012)");
    if (pos.size() == 2 && ps.size() == 2) {
      r.detector_lat_mm = pos[0] + 0.5 * (r.width - 1) * r.pixel_u_mm;
      r.detector_lng_mm = pos[1] - 0.5 * (r.height - 1) * r.pixel_v_mm;
    }
    const auto tr = f.numbers(DCM_XRayImageReceptorTranslation, "X-Ray Image Receptor Translation (3002,000D)");
    if (tr.size() >= 2 && !std::isfinite(r.detector_lat_mm)) {
      r.detector_lat_mm = tr[0];
      r.detector_lng_mm = tr[1];
    }
  } else {
    r.gantry_deg = f.number(DCM_PositionerPrimaryAngle, "Positioner Primary Angle (0018,1510)", NAN);
    r.rtk_angle_deg = r.gantry_deg;
    r.sdd_mm = f.number(DCM_DistanceSourceToDetector, "Distance Source to Detector (0018,1110)", NAN);
    r.sad_mm = f.number(DCM_DistanceSourceToPatient, "Distance Source to Patient (0018,1111)", NAN);
    const auto ps = f.numbers(DCM_ImagerPixelSpacing, "Imager Pixel Spacing (0018,1164)");
    if (ps.size() == 2) {
      r.pixel_v_mm = ps[0];
      r.pixel_u_mm = ps[1];
    }
  }
  r.kv = f.number(DCM_KVP, "KVP (0018,0060)", NAN);
  const std::string dt = f.str(DCM_AcquisitionDateTime);
  if (dt.size() >= 10)
    r.time_s = detail::dicom_time_s(dt.substr(0, 8), dt.substr(8));
  else
    r.time_s = detail::dicom_time_s(f.str(DCM_AcquisitionDate), f.str(DCM_AcquisitionTime));
  for (double v : {r.gantry_deg, r.sdd_mm, r.sad_mm, r.pixel_u_mm, r.pixel_v_mm})
    if (std::isfinite(v) && std::abs(v) > 1e7)
      throw InputError(source, "geometry", num(v), "implausible value");
  return r;
}

// ---------------------------------------------------------------------------------
// CT series
// ---------------------------------------------------------------------------------

namespace {

struct Slice {
  std::string file;
  std::string series, frame;
  DicomIdentity id;
  std::int64_t rows = 0, cols = 0;
  Vec3 pos{}, row_dir{}, col_dir{};
  double ps_row = 0, ps_col = 0;
  double thickness = NAN;
  std::vector<float> hu;
  double along = 0;
};

Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

bool is_ct(const detail::DicomFile& f) {
  const std::string sop = f.str(DCM_SOPClassUID), mod = f.str(DCM_Modality);
  return sop == UID_CTImageStorage || sop == UID_EnhancedCTImageStorage || mod == "CT";
}

Slice slice_of(const detail::DicomFile& f, const std::string& path) {
  Slice s;
  s.file = path;
  if (!is_ct(f)) {
    const std::string sop = f.str(DCM_SOPClassUID);
    throw InputError(path, "SOP Class UID (0008,0016)", sop.empty() ? f.str(DCM_Modality) : sop, "not a CT image");
  }
  s.series = f.str(DCM_SeriesInstanceUID);
  s.frame = f.str(DCM_FrameOfReferenceUID);
  s.id.patient_name = f.str(DCM_PatientName);
  s.id.patient_id = f.str(DCM_PatientID);
  s.id.patient_birth_date = f.str(DCM_PatientBirthDate);
  s.id.patient_sex = f.str(DCM_PatientSex);
  s.id.study_instance_uid = f.str(DCM_StudyInstanceUID);
  s.id.study_id = f.str(DCM_StudyID);
  s.id.study_date = f.str(DCM_StudyDate);
  s.id.study_time = f.str(DCM_StudyTime);
  s.id.accession_number = f.str(DCM_AccessionNumber);
  s.id.study_description = f.str(DCM_StudyDescription);
  s.id.frame_of_reference_uid = s.frame;
  s.id.patient_position = f.str(DCM_PatientPosition);
  const auto ipp = f.numbers(DCM_ImagePositionPatient, "Image Position (Patient) (0020,0032)");
  if (ipp.size() != 3) throw InputError(path, "Image Position (Patient) (0020,0032)", std::to_string(ipp.size()) + " values", "need 3");
  const auto iop = f.numbers(DCM_ImageOrientationPatient, "Image Orientation (Patient) (0020,0037)");
  if (iop.size() != 6) throw InputError(path, "Image Orientation (Patient) (0020,0037)", std::to_string(iop.size()) + " values", "need 6");
  const auto ps = f.numbers(DCM_PixelSpacing, "Pixel Spacing (0028,0030)");
  if (ps.size() != 2 || !(ps[0] > 0) || !(ps[1] > 0))
    throw InputError(path, "Pixel Spacing (0028,0030)", f.str(DCM_PixelSpacing), "need two positive values");
  s.pos = {ipp[0], ipp[1], ipp[2]};
  s.row_dir = {iop[0], iop[1], iop[2]};
  s.col_dir = {iop[3], iop[4], iop[5]};
  const double nr = std::sqrt(dot(s.row_dir, s.row_dir)), nc = std::sqrt(dot(s.col_dir, s.col_dir));
  if (std::abs(nr - 1) > 1e-3 || std::abs(nc - 1) > 1e-3 || std::abs(dot(s.row_dir, s.col_dir)) > 1e-3)
    throw InputError(path, "Image Orientation (Patient) (0020,0037)", f.str(DCM_ImageOrientationPatient),
                     "not two orthonormal vectors");
  s.ps_row = ps[0];
  s.ps_col = ps[1];
  s.thickness = f.number(DCM_SliceThickness, "Slice Thickness (0018,0050)", NAN);
  const double sbs = f.number(DCM_SpacingBetweenSlices, "Spacing Between Slices (0018,0088)", NAN);
  if (std::isfinite(sbs) && sbs > 0) s.thickness = sbs;
  s.hu = f.pixels(s.rows, s.cols);
  return s;
}

Slice read_slice(const std::uint8_t* data, std::size_t size, const std::string& path) {
  detail::DicomFile f;
  f.load(data, size, path);
  return slice_of(f, path);
}

}  // namespace

namespace {
PlanningCt assemble(std::vector<Slice> sl, const CtOptions& opt);
}

void mu_from_hu(Volume& v, double mu_water_per_mm) {
  if (!(mu_water_per_mm > 0)) throw ConfigError("physics.mu_water_per_mm", num(mu_water_per_mm), "must be positive");
  for (auto& x : v.data) x = static_cast<float>(std::max(0.0, mu_water_per_mm * (1.0 + x / 1000.0)));
}

PlanningCt read_planning_ct(const std::vector<std::string>& files, const CtOptions& opt) {
  if (files.empty()) throw InputError("(planning CT)", "files", "0", "no CT files given");
  if (!(opt.mu_water_per_mm > 0)) throw ConfigError("physics.mu_water_per_mm", num(opt.mu_water_per_mm), "must be positive");
  std::vector<Slice> sl;
  for (const auto& f : files) {
    const auto bytes = detail::read_file_bytes(f);
    sl.push_back(read_slice(bytes.data(), bytes.size(), f));
  }
  return assemble(std::move(sl), opt);
}

PlanningCt read_planning_ct_memory(const std::vector<std::pair<std::string, std::vector<std::uint8_t>>>& files,
                                   const CtOptions& opt) {
  if (files.empty()) throw InputError("(planning CT)", "files", "0", "no CT files given");
  if (!(opt.mu_water_per_mm > 0)) throw ConfigError("physics.mu_water_per_mm", num(opt.mu_water_per_mm), "must be positive");
  std::vector<Slice> sl;
  for (const auto& [name, bytes] : files) sl.push_back(read_slice(bytes.data(), bytes.size(), name));
  return assemble(std::move(sl), opt);
}

namespace {
PlanningCt assemble(std::vector<Slice> sl, const CtOptions& opt) {
  const Slice& a = sl.front();
  for (const auto& s : sl) {
    if (s.series != a.series)
      throw InputError(s.file, "Series Instance UID (0020,000E)", s.series, "mixed series: " + a.file + " has " + a.series);
    const std::pair<const char*, std::string DicomIdentity::*> same[] = {
        {"Patient's Name (0010,0010)", &DicomIdentity::patient_name},
        {"Patient ID (0010,0020)", &DicomIdentity::patient_id},
        {"Study Instance UID (0020,000D)", &DicomIdentity::study_instance_uid},
        {"Frame of Reference UID (0020,0052)", &DicomIdentity::frame_of_reference_uid},
        {"Patient Position (0018,5100)", &DicomIdentity::patient_position}};
    for (const auto& [name, field] : same)
      if (s.id.*field != a.id.*field)
        throw InputError(s.file, name, s.id.*field, "differs within one series: " + a.file + " has '" + a.id.*field + "'");
    if (s.rows != a.rows || s.cols != a.cols)
      throw InputError(s.file, "Rows x Columns", std::to_string(s.rows) + " x " + std::to_string(s.cols),
                       "mixed sizes: " + a.file + " has " + std::to_string(a.rows) + " x " + std::to_string(a.cols));
    if (std::abs(s.ps_row - a.ps_row) > 1e-4 || std::abs(s.ps_col - a.ps_col) > 1e-4)
      throw InputError(s.file, "Pixel Spacing (0028,0030)", num(s.ps_row) + "\\" + num(s.ps_col), "differs from " + a.file);
    for (int k = 0; k < 3; ++k)
      if (std::abs(s.row_dir[k] - a.row_dir[k]) > 1e-4 || std::abs(s.col_dir[k] - a.col_dir[k]) > 1e-4)
        throw InputError(s.file, "Image Orientation (Patient) (0020,0037)", "", "differs from " + a.file);
  }
  const Vec3 normal = cross(a.row_dir, a.col_dir);
  for (auto& s : sl) s.along = dot(s.pos, normal);
  std::sort(sl.begin(), sl.end(), [](const Slice& x, const Slice& y) { return x.along < y.along; });
  PlanningCt ct;
  CtSeriesReport& rep = ct.report;
  rep.series_uid = a.series;
  rep.frame_of_reference_uid = a.frame;
  rep.identity = a.id;
  rep.slices = sl.size();
  std::vector<double> d;
  for (std::size_t i = 1; i < sl.size(); ++i) {
    const double g = sl[i].along - sl[i - 1].along;
    if (g < opt.spacing_tolerance_mm)
      throw InputError(sl[i].file, "Image Position (Patient) (0020,0032)", num(sl[i].along) + " mm along the normal",
                       "duplicate slice position (also " + sl[i - 1].file + ")");
    d.push_back(g);
  }
  double dz;
  if (d.empty()) {
    dz = std::isfinite(a.thickness) && a.thickness > 0 ? a.thickness : 1.0;
    rep.warnings.push_back("one slice: slice spacing taken from Slice Thickness (" + num(dz) + " mm)");
  } else {
    std::vector<double> s = d;
    std::nth_element(s.begin(), s.begin() + s.size() / 2, s.end());
    dz = s[s.size() / 2];
    for (std::size_t i = 0; i < d.size(); ++i) {
      if (d[i] > 1.5 * dz) {
        rep.gaps.push_back(i);
      } else if (std::abs(d[i] - dz) > opt.spacing_tolerance_mm) {
        rep.uneven_spacing = true;
      }
    }
    if (!rep.gaps.empty()) {
      rep.uneven_spacing = true;
      const std::size_t g = rep.gaps.front();
      if (!opt.allow_missing)
        throw InputError(sl[g + 1].file, "Image Position (Patient) (0020,0032)", num(d[g]) + " mm from the previous slice",
                         "missing slice(s): the series spacing is " + num(dz) + " mm (" +
                             std::to_string(rep.gaps.size()) + " gaps)");
      rep.warnings.push_back(std::to_string(rep.gaps.size()) + " gaps filled by interpolation");
    }
    if (rep.uneven_spacing) rep.warnings.push_back("uneven slice spacing: resampled to " + num(dz) + " mm");
    // Tilt: the stacking direction against the slice normal.
    Vec3 st{sl.back().pos[0] - a.pos[0], sl.back().pos[1] - a.pos[1], sl.back().pos[2] - a.pos[2]};
    const double len = std::sqrt(dot(st, st));
    if (len > 0) {
      for (auto& v : st) v /= len;
      rep.tilt_rad = std::acos(std::min(1.0, std::abs(dot(st, normal))));
    }
    if (rep.tilt_rad > 1e-3) {
      if (!opt.allow_tilt)
        throw InputError(sl.back().file, "Image Position (Patient) (0020,0032)", num(rep.tilt_rad * 180 / kPi) + " degrees",
                         "gantry tilt: slices are not stacked along their normal");
      rep.warnings.push_back("gantry tilt " + num(rep.tilt_rad) + " rad: slices kept at their positions");
    }
  }
  rep.slice_spacing_mm = dz;
  const bool tilted = rep.tilt_rad > 1e-3;
  const std::int64_t nz =
      d.empty() ? 1
      : tilted  ? static_cast<std::int64_t>(sl.size())
                : static_cast<std::int64_t>(std::llround((sl.back().along - sl.front().along) / dz)) + 1;
  Volume& v = ct.volume;
  v.size = {a.cols, a.rows, nz};
  v.spacing_mm = {a.ps_col, a.ps_row, dz};
  const Slice& s0 = sl.front();
  Vec3 stack = normal;
  if (tilted) {
    Vec3 st{sl.back().pos[0] - s0.pos[0], sl.back().pos[1] - s0.pos[1], sl.back().pos[2] - s0.pos[2]};
    const double len = std::sqrt(dot(st, st));
    for (auto& x : st) x /= len;
    stack = st;
    v.spacing_mm[2] = len / static_cast<double>(nz - 1);
  }
  v.direction = {a.row_dir[0], a.col_dir[0], stack[0], a.row_dir[1], a.col_dir[1], stack[1],
                 a.row_dir[2], a.col_dir[2], stack[2]};
  v.origin_mm = s0.pos;
  const std::size_t plane = static_cast<std::size_t>(a.rows * a.cols);
  v.data.assign(plane * static_cast<std::size_t>(nz), 0.f);
  std::size_t lo = 0;
  for (std::int64_t k = 0; k < nz; ++k) {
    float* out = v.data.data() + plane * static_cast<std::size_t>(k);
    if (tilted) {
      std::copy(sl[static_cast<std::size_t>(k)].hu.begin(), sl[static_cast<std::size_t>(k)].hu.end(), out);
      continue;
    }
    const double z = s0.along + static_cast<double>(k) * dz;
    while (lo + 1 < sl.size() && sl[lo + 1].along <= z + 1e-6) ++lo;
    if (lo + 1 >= sl.size() || std::abs(sl[lo].along - z) < 1e-6) {
      std::copy(sl[lo].hu.begin(), sl[lo].hu.end(), out);
    } else {
      const double t = (z - sl[lo].along) / (sl[lo + 1].along - sl[lo].along);
      const float* p0 = sl[lo].hu.data();
      const float* p1 = sl[lo + 1].hu.data();
      for (std::size_t i = 0; i < plane; ++i) out[i] = static_cast<float>((1 - t) * p0[i] + t * p1[i]);
    }
  }
  if (opt.keep_hu) {
    ct.unit = "HU";
  } else {
    ct.unit = "1/mm";
    mu_from_hu(v, opt.mu_water_per_mm);
  }
  v.validate("planning CT");
  return ct;
}
}  // namespace

PlanningCt read_planning_ct_dir(const std::string& dir, const CtOptions& opt) {
  std::vector<std::string> files;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
    if (!e.is_regular_file()) continue;
    const std::string p = e.path().string();
    const std::string ext = detail::lower(e.path().extension().string());
    if (ext == ".dcm" || ext.empty()) files.push_back(p);
  }
  if (ec) throw InputError(dir, "folder", dir, "cannot be listed: " + ec.message());
  std::sort(files.begin(), files.end());
  return read_planning_ct(files, opt);
}

// ---------------------------------------------------------------------------------
// Cine 4D-CT
// ---------------------------------------------------------------------------------

namespace {

/// When one cine image was acquired: seconds since 1970 of its date at midnight (NaN when
/// the file has no date) and its time of day.
struct CineTime {
  double day = NAN, time_of_day = NAN;
};

CineTime cine_time(const detail::DicomFile& f, const std::string& path) {
  auto split = [](const std::string& da, std::string tm) {
    // A DateTime's time may end in a UTC offset (+HHMM / -HHMM): the scanner's clock is kept.
    const auto z = tm.find_first_of("+-");
    if (z != std::string::npos) tm.erase(z);
    CineTime t;
    t.time_of_day = detail::dicom_time_s("19700101", tm);
    if (std::isfinite(t.time_of_day) && da.size() >= 8) {
      t.day = detail::dicom_time_s(da.substr(0, 8), "000000");
      if (!std::isfinite(t.day)) t.time_of_day = NAN;  // a date that is there but broken
    }
    return t;
  };
  const std::string dt = f.str(DCM_AcquisitionDateTime);
  if (dt.size() >= 10) {
    const CineTime t = split(dt.substr(0, 8), dt.substr(8));
    if (std::isfinite(t.time_of_day)) return t;
    throw InputError(path, "Acquisition DateTime (0008,002A)", dt, "not a DICOM date and time");
  }
  for (const auto& [date_tag, time_tag, name] :
       {std::tuple<DcmTagKey, DcmTagKey, const char*>{DCM_AcquisitionDate, DCM_AcquisitionTime, "Acquisition Time (0008,0032)"},
        std::tuple<DcmTagKey, DcmTagKey, const char*>{DCM_ContentDate, DCM_ContentTime, "Content Time (0008,0033)"}}) {
    const std::string tm = f.str(time_tag);
    if (tm.empty()) continue;
    const CineTime t = split(f.str(date_tag), tm);
    if (std::isfinite(t.time_of_day)) return t;
    throw InputError(path, name, tm + " (date " + f.str(date_tag) + ")", "not a DICOM time (or its date is broken)");
  }
  throw InputError(path, "Acquisition Time (0008,0032)", "(missing)",
                   "a cine image needs Acquisition DateTime, Acquisition Time or Content Time");
}

/// Seconds since midnight of the series' first day; see read_cine_ct_memory.
void cine_clock(std::vector<CineImage>& im, const std::vector<CineTime>& t) {
  bool dated = true;
  for (const auto& x : t) dated = dated && std::isfinite(x.day);
  if (dated) {
    double first = INFINITY;
    for (const auto& x : t) first = std::min(first, x.day);
    for (std::size_t i = 0; i < im.size(); ++i) im[i].acquisition_time_s = t[i].day - first + t[i].time_of_day;
    return;
  }
  // Times of day alone: the series starts after the largest gap of the 24-hour circle.
  std::vector<double> tod;
  for (const auto& x : t) tod.push_back(x.time_of_day);
  std::sort(tod.begin(), tod.end());
  double gap = tod.front() + 86400.0 - tod.back(), start = tod.front();
  for (std::size_t i = 1; i < tod.size(); ++i)
    if (tod[i] - tod[i - 1] > gap) gap = tod[i] - tod[i - 1], start = tod[i];
  for (std::size_t i = 0; i < im.size(); ++i)
    im[i].acquisition_time_s = t[i].time_of_day + (t[i].time_of_day < start ? 86400.0 : 0.0);
}

}  // namespace

CineCt read_cine_ct_memory(const std::vector<std::pair<std::string, std::vector<std::uint8_t>>>& files) {
  CineCt out;
  std::vector<CineTime> times;
  for (const auto& [name, bytes] : files) {
    detail::DicomFile f;
    f.load(bytes.data(), bytes.size(), name);
    if (!is_ct(f)) {
      out.skipped.push_back(name + ": modality " + f.str(DCM_Modality) + ", SOP class " + f.str(DCM_SOPClassUID));
      continue;
    }
    const Slice s = slice_of(f, name);
    // The body-area step reads the image as an axial slice: rows along y, columns along x.
    if (std::abs(s.row_dir[0]) < 0.99 || std::abs(s.col_dir[1]) < 0.99)
      throw InputError(name, "Image Orientation (Patient) (0020,0037)", f.str(DCM_ImageOrientationPatient),
                       "a cine image must be axial (its rows along x, its columns along y)");
    CineImage im;
    im.file = name;
    im.nx = s.cols;
    im.ny = s.rows;
    im.hu = s.hu;
    im.pixel_spacing_mm[0] = s.ps_col;
    im.pixel_spacing_mm[1] = s.ps_row;
    im.origin_mm = s.pos;
    im.slice_location_mm = s.pos[2];
    out.images.push_back(std::move(im));
    times.push_back(cine_time(f, name));
  }
  if (out.images.empty())
    throw InputError(files.empty() ? "(cine 4D-CT)" : files.front().first, "files", std::to_string(files.size()),
                     "no DICOM CT image among them");
  cine_clock(out.images, times);
  return out;
}

CineCt read_cine_ct_dir(const std::string& dir) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw InputError(dir, "folder", dir, "not a folder");
  std::vector<std::string> paths;
  for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec))
    if (it->is_regular_file()) paths.push_back(it->path().string());
  if (ec) throw InputError(dir, "folder", dir, "cannot be listed: " + ec.message());
  std::sort(paths.begin(), paths.end());
  std::vector<std::pair<std::string, std::vector<std::uint8_t>>> files;
  for (const auto& p : paths) {
    auto bytes = detail::read_file_bytes(p);
    if (bytes.size() >= 132 && std::memcmp(bytes.data() + 128, "DICM", 4) == 0) files.emplace_back(p, std::move(bytes));
  }
  if (files.empty()) throw InputError(dir, "files", std::to_string(paths.size()), "no DICOM file (DICM preamble) in the folder");
  return read_cine_ct_memory(files);
}

}  // namespace ct4d::ingest
