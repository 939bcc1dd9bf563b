#pragma once
/// @file utf8.hpp
/// Bytes from other systems (file names, patient IDs in Varian headers and RPM files) as
/// UTF-8 for JSON and logs: valid UTF-8 passes unchanged, every other byte is taken as
/// ISO 8859-1 (Latin-1, what the Varian consoles write), so no name fails a run.

#include <string>
#include <string_view>

namespace ct4d {

/// `bytes` as valid UTF-8 (see the file comment).
std::string utf8_from_bytes(std::string_view bytes);

}  // namespace ct4d
