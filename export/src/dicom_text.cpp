#include "dicom_text.hpp"

#include <cctype>

#include "ct4d/core/utf8.hpp"

namespace ct4d::exporter::detail {

namespace {

std::size_t max_bytes(Vr vr) {
  switch (vr) {
    case Vr::AE: return 16;
    case Vr::AS: return 4;
    case Vr::CS: return 16;
    case Vr::DA: return 8;
    case Vr::DS: return 16;
    case Vr::IS: return 12;
    case Vr::LO: return 64;
    case Vr::LT: return 10240;
    case Vr::PN: return 64;  // per component group; ct4d writes one group
    case Vr::SH: return 16;
    case Vr::ST: return 1024;
    case Vr::TM: return 16;
    case Vr::UI: return 64;
    case Vr::UT: return 0xFFFFFFFEu;
  }
  return 64;
}

bool text_vr(Vr vr) { return vr == Vr::LT || vr == Vr::ST || vr == Vr::UT; }

/// The longest prefix of at most n bytes that ends on a UTF-8 character boundary.
std::string cut_utf8(const std::string& s, std::size_t n) {
  if (s.size() <= n) return s;
  std::size_t k = n;
  while (k > 0 && (static_cast<unsigned char>(s[k]) & 0xC0) == 0x80) --k;
  return s.substr(0, k);
}

}  // namespace

TextValue dicom_text(const std::string& input, Vr vr, const std::string& field) {
  TextValue out;
  std::string v = utf8_from_bytes(input);
  if (v != input) out.changes.push_back(field + ": bytes that were not UTF-8 read as Latin-1");
  std::string clean;
  bool ctrl = false, backslash = false;
  for (char c : v) {
    const unsigned char u = static_cast<unsigned char>(c);
    if (u < 0x20 || u == 0x7F) {
      if (text_vr(vr) && (c == '\r' || c == '\n' || c == '\t' || c == '\f')) {
        clean += c;
      } else {
        ctrl = true;
        clean += ' ';
      }
    } else if (c == '\\' && !text_vr(vr)) {
      backslash = true;
      clean += vr == Vr::PN ? '^' : ' ';
    } else {
      clean += c;
    }
  }
  if (ctrl) out.changes.push_back(field + ": control characters replaced by spaces");
  if (backslash)
    out.changes.push_back(field + (vr == Vr::PN ? ": backslash (a value separator) replaced by '^'"
                                                : ": backslash (a value separator) replaced by a space"));
  if (vr == Vr::CS) {
    std::string up;
    bool bad = false;
    for (char c : clean) {
      const char d = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
      if (!(std::isupper(static_cast<unsigned char>(d)) || std::isdigit(static_cast<unsigned char>(d)) || d == ' ' || d == '_')) {
        bad = true;
        up += '_';
      } else {
        up += d;
      }
    }
    if (up != clean) out.changes.push_back(field + (bad ? ": characters outside A-Z 0-9 space _ replaced" : ": upper-cased"));
    clean = up;
  }
  if (vr == Vr::PN) {  // at most five components (family^given^middle^prefix^suffix)
    std::size_t carets = 0, k = 0;
    for (; k < clean.size(); ++k)
      if (clean[k] == '^' && ++carets == 5) break;
    if (k < clean.size()) {
      clean = clean.substr(0, k);
      out.changes.push_back(field + ": more than five name components, cut at the fifth");
    }
  }
  const std::size_t n = max_bytes(vr);
  if (clean.size() > n) {
    clean = cut_utf8(clean, n);
    out.changes.push_back(field + ": longer than the " + std::to_string(n) + " bytes its value representation allows, cut");
  }
  for (char c : clean)
    if (static_cast<unsigned char>(c) >= 0x80) out.non_ascii = true;
  out.value = clean;
  return out;
}

}  // namespace ct4d::exporter::detail
