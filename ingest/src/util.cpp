#include "util.hpp"

#include "ct4d/core/file_io.hpp"

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>

namespace ct4d::ingest::detail {

std::vector<std::uint8_t> read_file_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw InputError(path, "file", path, "cannot be opened for reading");
  f.seekg(0, std::ios::end);
  const std::streamoff n = f.tellg();
  if (n < 0) throw InputError(path, "file", path, "size cannot be determined");
  f.seekg(0, std::ios::beg);
  std::vector<std::uint8_t> b(static_cast<std::size_t>(n));
  if (n > 0 && !f.read(reinterpret_cast<char*>(b.data()), n))
    throw InputError(path, "file", std::to_string(n) + " bytes", "read failed");
  return b;
}

std::string read_file_text(const std::string& path) {
  const auto b = read_file_bytes(path);
  return std::string(b.begin(), b.end());
}

void write_file_atomic(const std::string& path, const std::string& data) { ct4d::write_file_atomic(path, data); }

std::string trim(const std::string& s) {
  std::size_t a = 0, b = s.size();
  while (a < b && (s[a] == ' ' || s[a] == '\t' || s[a] == '\r' || s[a] == '\n')) ++a;
  while (b > a && (s[b - 1] == ' ' || s[b - 1] == '\t' || s[b - 1] == '\r' || s[b - 1] == '\n')) --b;
  return s.substr(a, b - a);
}

std::string lower(std::string s) {
  for (auto& c : s)
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  return s;
}

bool parse_double(const std::string& text, double& out) {
  const std::string t = trim(text);
  if (t.empty() || t.size() > 64) return false;
  for (char c : t)
    if (!((c >= '0' && c <= '9') || c == '.' || c == '-' || c == '+' || c == 'e' || c == 'E')) return false;
  char* end = nullptr;
  errno = 0;
  const double v = std::strtod(t.c_str(), &end);
  if (end != t.c_str() + t.size() || errno == ERANGE || !std::isfinite(v)) return false;
  out = v;
  return true;
}

bool parse_int(const std::string& text, long long& out) {
  const std::string t = trim(text);
  if (t.empty() || t.size() > 19) return false;
  for (std::size_t i = 0; i < t.size(); ++i)
    if (!((t[i] >= '0' && t[i] <= '9') || (i == 0 && (t[i] == '-' || t[i] == '+')))) return false;
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(t.c_str(), &end, 10);
  if (end != t.c_str() + t.size() || errno == ERANGE) return false;
  out = v;
  return true;
}

double to_double(const std::string& text, const std::string& source, const std::string& field) {
  double v;
  if (!parse_double(text, v)) throw InputError(source, field, "'" + trim(text).substr(0, 64) + "'", "not a number");
  return v;
}

long long to_int(const std::string& text, const std::string& source, const std::string& field) {
  long long v;
  if (!parse_int(text, v)) throw InputError(source, field, "'" + trim(text).substr(0, 64) + "'", "not an integer");
  return v;
}

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::size_t a = 0;
  for (;;) {
    const std::size_t b = s.find(sep, a);
    if (b == std::string::npos) {
      out.push_back(s.substr(a));
      return out;
    }
    out.push_back(s.substr(a, b - a));
    a = b + 1;
  }
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::size_t a = 0;
  while (a <= text.size()) {
    std::size_t b = text.find('\n', a);
    if (b == std::string::npos) b = text.size();
    std::string l = text.substr(a, b - a);
    if (!l.empty() && l.back() == '\r') l.pop_back();
    out.push_back(std::move(l));
    a = b + 1;
  }
  if (!out.empty() && out.back().empty()) out.pop_back();
  return out;
}

std::string printable(const char* p, std::size_t n) {
  std::string s;
  std::size_t len = 0;
  while (len < n && p[len] != '\0') ++len;
  for (std::size_t i = 0; i < len; ++i) {
    const unsigned char c = static_cast<unsigned char>(p[i]);
    if (c >= 32 && c < 127 && c != '\\') {
      s += static_cast<char>(c);
    } else {
      char b[8];
      std::snprintf(b, sizeof b, "\\x%02x", c);
      s += b;
    }
  }
  return s;
}

std::string num(double v) {
  char b[64];
  std::snprintf(b, sizeof b, "%.17g", v);
  return b;
}

}  // namespace ct4d::ingest::detail
