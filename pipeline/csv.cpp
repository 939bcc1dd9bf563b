#include "csv.hpp"

#include "ct4d/core/errors.hpp"

namespace ct4d::pipeline {

std::string csv_field(std::string_view s) {
  if (s.find_first_of(",\"\r\n") == std::string_view::npos) return std::string(s);
  std::string o = "\"";
  for (char c : s) {
    if (c == '"') o += '"';
    o += c;
  }
  return o + "\"";
}

std::vector<std::vector<std::string>> parse_csv(std::string_view text, const std::string& file) {
  std::vector<std::vector<std::string>> rows;
  std::vector<std::string> row;
  std::string field;
  bool quoted = false, was_quoted = false;
  std::size_t line = 1, quote_line = 0;
  auto end_record = [&] {
    if (!field.empty() && field.back() == '\r' && !was_quoted) field.pop_back();
    row.push_back(std::move(field));
    field.clear();
    was_quoted = false;
    if (!(row.size() == 1 && row[0].empty())) rows.push_back(std::move(row));
    row.clear();
  };
  for (std::size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (quoted) {
      if (c == '"') {
        if (i + 1 < text.size() && text[i + 1] == '"') {
          field += '"';
          ++i;
        } else {
          quoted = false;
        }
      } else {
        if (c == '\n') ++line;
        field += c;
      }
    } else if (c == '"' && field.empty() && !was_quoted) {
      quoted = was_quoted = true;
      quote_line = line;
    } else if (c == ',') {
      row.push_back(std::move(field));
      field.clear();
      was_quoted = false;
    } else if (c == '\n') {
      end_record();
      ++line;
    } else if (c == '\r' && was_quoted) {
      // the line end after a quoted last field
    } else {
      field += c;
    }
  }
  if (quoted) throw InputError(file, "line " + std::to_string(quote_line), "\"", "quoted field never closed");
  if (!field.empty() || !row.empty() || was_quoted) end_record();
  return rows;
}

}  // namespace ct4d::pipeline
