#pragma once
// DICOM string values checked against their value representation before they are
// written (PS3.5 6.2): the length limit of the VR (in bytes, cut at a UTF-8 character
// boundary), no backslash in a single value (it separates values), no control
// characters, CS in upper case. Non-ASCII text stays UTF-8 and the writer declares
// Specific Character Set ISO_IR 192. Every change is reported so the caller logs it:
// a value from the planning CT is never silently altered.
#include <string>
#include <vector>

namespace ct4d::exporter::detail {

enum class Vr { AE, AS, CS, DA, DS, IS, LO, LT, PN, SH, ST, TM, UI, UT };

struct TextValue {
  std::string value;
  std::vector<std::string> changes;  ///< what was done to the input, in words
  bool non_ascii = false;            ///< needs ISO_IR 192
};

/// The value made valid for `vr`; `field` names it in the change notes.
TextValue dicom_text(const std::string& input, Vr vr, const std::string& field);

}  // namespace ct4d::exporter::detail
