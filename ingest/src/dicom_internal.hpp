#pragma once
// DCMTK wrapper private to the ingest stage (keeps DCMTK headers out of other files).

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

class DcmTagKey;

namespace ct4d::ingest::detail {

/// One DICOM Part 10 file parsed from memory.
class DicomFile {
 public:
  DicomFile();
  ~DicomFile();
  DicomFile(const DicomFile&) = delete;
  DicomFile& operator=(const DicomFile&) = delete;
  void load(const std::uint8_t* bytes, std::size_t size, const std::string& source);
  std::string str(const DcmTagKey& tag) const;
  bool has(const DcmTagKey& tag) const;
  std::vector<double> numbers(const DcmTagKey& tag, const char* name) const;
  double number(const DcmTagKey& tag, const char* name, double fallback) const;
  /// Pixels after Rescale Slope/Intercept, row-major.
  std::vector<float> pixels(std::int64_t& rows, std::int64_t& cols) const;
  void dump(std::vector<std::pair<std::string, std::string>>& out) const;

 private:
  void* ff_ = nullptr;
  void* ds_ = nullptr;
  std::string source_;
};

double dicom_time_s(const std::string& da, const std::string& tm);

}  // namespace ct4d::ingest::detail
