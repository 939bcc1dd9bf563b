#pragma once
// Private helpers of the ingest stage: strict number parsing, bounded binary reads,
// whole-file reads and atomic writes.

#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "ct4d/core/errors.hpp"
#include "ct4d/ingest.hpp"

namespace ct4d::ingest::detail {

/// Whole file into memory; InputError when it cannot be opened or read.
std::vector<std::uint8_t> read_file_bytes(const std::string& path);
std::string read_file_text(const std::string& path);

/// Writes `data` to path + ".tmp-XXXX" and renames it over `path`.
void write_file_atomic(const std::string& path, const std::string& data);

/// Strict parse: the whole (trimmed) text must be a finite number.
bool parse_double(const std::string& text, double& out);
bool parse_int(const std::string& text, long long& out);
double to_double(const std::string& text, const std::string& source, const std::string& field);
long long to_int(const std::string& text, const std::string& source, const std::string& field);

std::string trim(const std::string& s);
std::string lower(std::string s);
std::vector<std::string> split(const std::string& s, char sep);
/// Lines without their CR/LF ends.
std::vector<std::string> lines_of(const std::string& text);
/// Printable rendering of a fixed-size char field (junk bytes escaped as \xNN).
std::string printable(const char* p, std::size_t n);
std::string num(double v);

/// Little-endian bounded reader over a byte buffer.
class ByteReader {
 public:
  ByteReader(const std::uint8_t* data, std::size_t size, std::string source)
      : d_(data), n_(size), source_(std::move(source)) {}
  std::size_t pos() const { return pos_; }
  std::size_t size() const { return n_; }
  std::size_t left() const { return n_ - pos_; }
  const std::uint8_t* here() const { return d_ + pos_; }
  void need(std::size_t bytes, const std::string& field) const {
    if (bytes > n_ - pos_)
      throw InputError(source_, field, std::to_string(bytes) + " bytes at offset " + std::to_string(pos_),
                       "runs past the end of the file (" + std::to_string(n_) + " bytes)");
  }
  void skip(std::size_t bytes, const std::string& field) {
    need(bytes, field);
    pos_ += bytes;
  }
  std::int32_t i32(const std::string& field) {
    need(4, field);
    std::int32_t v;
    std::memcpy(&v, d_ + pos_, 4);
    pos_ += 4;
    return v;
  }
  double f64(const std::string& field) {
    need(8, field);
    double v;
    std::memcpy(&v, d_ + pos_, 8);
    pos_ += 8;
    return v;
  }
  std::string chars(std::size_t n, const std::string& field) {
    need(n, field);
    std::string s(reinterpret_cast<const char*>(d_ + pos_), n);
    pos_ += n;
    return s;
  }
  const std::string& source() const { return source_; }

 private:
  const std::uint8_t* d_;
  std::size_t n_;
  std::size_t pos_ = 0;
  std::string source_;
};

/// to_line_integrals that repairs bad pixels in `pixels` itself (no copy).
ViewCorrection to_line_integrals_in_place(float* pixels, std::int64_t width, std::int64_t height,
                                          const IntensityOptions& opt, double norm_chamber, double norm_reference,
                                          float* out);

}  // namespace ct4d::ingest::detail
