// Reading cine CT images (one DICOM CT image per file) for the cine body-area signal.

#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dctk.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/sorting.hpp"

namespace ct4d::sorting {
namespace {

// "HHMMSS.FFFFFF" (or a DateTime's time part) to seconds since midnight; NaN if bad.
double parse_tm(const std::string& s) {
  if (s.size() < 6) return NAN;
  for (int i = 0; i < 6; ++i)
    if (!std::isdigit(static_cast<unsigned char>(s[i]))) return NAN;
  const double h = std::stod(s.substr(0, 2)), m = std::stod(s.substr(2, 2));
  double sec = std::stod(s.substr(4, 2));
  if (s.size() > 7 && s[6] == '.') {
    std::string f = s.substr(7);
    while (!f.empty() && !std::isdigit(static_cast<unsigned char>(f.back()))) f.pop_back();
    if (!f.empty()) sec += std::stod("0." + f);
  }
  return h * 3600 + m * 60 + sec;
}

std::string get_string(DcmDataset* ds, const DcmTagKey& tag) {
  OFString v;
  if (ds->findAndGetOFStringArray(tag, v).good()) return std::string(v.c_str());
  return {};
}

}  // namespace

std::vector<CineImage> read_cine_folder(const std::string& folder) {
  namespace fs = std::filesystem;
  std::error_code ec;
  if (!fs::is_directory(folder, ec)) throw InputError(folder, "folder", "", "not a folder");
  std::vector<std::string> files;
  for (const auto& e : fs::recursive_directory_iterator(folder, ec))
    if (e.is_regular_file()) files.push_back(e.path().string());
  std::sort(files.begin(), files.end());
  std::vector<CineImage> out;
  for (const auto& f : files) {
    DcmFileFormat ff;
    if (ff.loadFile(f.c_str()).bad()) continue;  // not DICOM: skipped
    DcmDataset* ds = ff.getDataset();
    if (get_string(ds, DCM_Modality) != "CT") continue;
    CineImage im;
    im.file = f;
    Uint16 rows = 0, cols = 0, bits = 0, rep = 0;
    ds->findAndGetUint16(DCM_Rows, rows);
    ds->findAndGetUint16(DCM_Columns, cols);
    ds->findAndGetUint16(DCM_BitsAllocated, bits);
    ds->findAndGetUint16(DCM_PixelRepresentation, rep);
    if (rows == 0 || cols == 0)
      throw InputError(f, "Rows/Columns", std::to_string(rows) + "x" + std::to_string(cols), "empty image");
    if (bits != 16) throw InputError(f, "BitsAllocated", std::to_string(bits), "only 16-bit CT images are read");
    im.nx = cols;
    im.ny = rows;
    const Uint16* px = nullptr;
    unsigned long count = 0;
    if (ds->findAndGetUint16Array(DCM_PixelData, px, &count).bad() || px == nullptr)
      throw InputError(f, "PixelData", "", "missing or compressed pixel data");
    if (count < static_cast<unsigned long>(rows) * cols)
      throw InputError(f, "PixelData", std::to_string(count) + " values",
                       "expected " + std::to_string(static_cast<unsigned long>(rows) * cols));
    Float64 slope = 1, intercept = 0;
    ds->findAndGetFloat64(DCM_RescaleSlope, slope);
    ds->findAndGetFloat64(DCM_RescaleIntercept, intercept);
    im.hu.resize(static_cast<std::size_t>(rows) * cols);
    for (std::size_t i = 0; i < im.hu.size(); ++i) {
      const double raw = rep ? static_cast<double>(static_cast<Sint16>(px[i])) : static_cast<double>(px[i]);
      im.hu[i] = static_cast<float>(raw * slope + intercept);
    }
    Float64 ps0 = 1, ps1 = 1;
    if (ds->findAndGetFloat64(DCM_PixelSpacing, ps0, 0).good())
      ds->findAndGetFloat64(DCM_PixelSpacing, ps1, 1);
    else
      ps1 = ps0;
    im.pixel_spacing_mm[0] = ps1;  // column spacing (x)
    im.pixel_spacing_mm[1] = ps0;  // row spacing (y)
    Float64 ipp[3] = {0, 0, 0};
    bool have_ipp = true;
    for (int k = 0; k < 3; ++k) have_ipp &= ds->findAndGetFloat64(DCM_ImagePositionPatient, ipp[k], k).good();
    im.origin_mm = {ipp[0], ipp[1], ipp[2]};
    Float64 sl = 0;
    if (have_ipp)
      im.slice_location_mm = ipp[2];
    else if (ds->findAndGetFloat64(DCM_SliceLocation, sl).good())
      im.slice_location_mm = sl;
    else
      throw InputError(f, "ImagePositionPatient", "", "no slice position");
    double t = NAN;
    const std::string adt = get_string(ds, DCM_AcquisitionDateTime);
    if (adt.size() >= 14) t = parse_tm(adt.substr(8));
    if (!std::isfinite(t)) t = parse_tm(get_string(ds, DCM_AcquisitionTime));
    if (!std::isfinite(t)) t = parse_tm(get_string(ds, DCM_ContentTime));
    if (!std::isfinite(t))
      throw InputError(f, "AcquisitionTime", get_string(ds, DCM_AcquisitionTime), "no acquisition time");
    im.acquisition_time_s = t;
    out.push_back(std::move(im));
  }
  if (out.empty()) throw InputError(folder, "files", std::to_string(files.size()), "no DICOM CT images found");
  return out;
}

}  // namespace ct4d::sorting
