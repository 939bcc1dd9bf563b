#pragma once
/// @file csv.hpp
/// CSV as RFC 4180 writes it: a field holding a comma, a quote or a line break is
/// quoted, quotes doubled. The tables ct4d writes (views.csv) and reads back use this, so
/// a file name with a comma never shifts a column.

#include <string>
#include <string_view>
#include <vector>

namespace ct4d::pipeline {

/// One field, quoted when it must be.
std::string csv_field(std::string_view s);

/// Every record of `text` (a header is the first record); a trailing "\r" is dropped and
/// blank lines skipped. Throws InputError naming `file` and the line of an unterminated
/// quote.
std::vector<std::vector<std::string>> parse_csv(std::string_view text, const std::string& file);

}  // namespace ct4d::pipeline
