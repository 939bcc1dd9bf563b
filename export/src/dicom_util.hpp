#pragma once
// DICOM helpers shared by the export stage's writers (DCMTK stays inside export/src).
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"

namespace ct4d::exporter::detail {

/// A DS value of at most 16 characters.
inline std::string ds(double v) {
  char b[32];
  for (int prec = 10; prec >= 1; --prec) {
    std::snprintf(b, sizeof b, "%.*g", prec, v);
    if (std::strlen(b) <= 16) break;
  }
  return b;
}

inline std::string tm_string(double seconds_since_midnight) {
  double s = std::fmod(std::max(0.0, seconds_since_midnight), 86400.0);
  const int h = static_cast<int>(s / 3600);
  s -= h * 3600;
  const int m = static_cast<int>(s / 60);
  s -= m * 60;
  char b[32];
  std::snprintf(b, sizeof b, "%02d%02d%09.6f", h, m, s);
  return b;
}

inline void put(DcmItem* d, const DcmTagKey& tag, const std::string& v, const std::string& file) {
  const OFCondition c = d->putAndInsertString(tag, v.c_str());
  if (c.bad()) throw InputError(file, DcmTag(tag).getTagName(), v, std::string("DCMTK refused the value: ") + c.text());
}

inline bool valid_uid(const std::string& u) {
  if (u.empty() || u.size() > 64) return false;
  for (char c : u)
    if (!(c == '.' || (c >= '0' && c <= '9'))) return false;
  return true;
}

/// DCMTK does not report every failed write (a full disk leaves a short file): the file
/// must hold the whole encoding, and is fsynced.
inline void check_saved(DcmFileFormat& ff, const std::string& path) {
  check_file_size(path, ff.calcElementLength(EXS_LittleEndianExplicit, EET_ExplicitLength));
  sync_path(path);
}


}  // namespace ct4d::exporter::detail
