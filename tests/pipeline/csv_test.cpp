#include <gtest/gtest.h>

#include "csv.hpp"
#include "ct4d/core/errors.hpp"

using ct4d::pipeline::csv_field;
using ct4d::pipeline::parse_csv;

TEST(Csv, FieldsWithCommasQuotesAndLineBreaksRoundTrip) {
  const std::vector<std::string> fields = {"plain", "a,b", "say \"hi\"", "two\nlines", "", "M\xfcller", "cr\r"};
  std::string line;
  for (std::size_t i = 0; i < fields.size(); ++i) line += (i ? "," : "") + csv_field(fields[i]);
  const auto rows = parse_csv("h1,h2,h3,h4,h5,h6,h7\r\n" + line + "\n\n1,2,3,4,5,6,7", "t.csv");
  ASSERT_EQ(rows.size(), 3u);
  EXPECT_EQ(rows[1], fields);
  EXPECT_EQ(rows[0].back(), "h7");  // "\r\n" line ends
  EXPECT_EQ(rows[2].size(), 7u);
  EXPECT_EQ(csv_field("plain"), "plain");
  EXPECT_EQ(csv_field("a,b"), "\"a,b\"");
}

TEST(Csv, EmptyFieldsAndUnterminatedQuotes) {
  const auto rows = parse_csv("a,,c,\n", "t.csv");
  ASSERT_EQ(rows.size(), 1u);
  EXPECT_EQ(rows[0], (std::vector<std::string>{"a", "", "c", ""}));
  EXPECT_THROW(parse_csv("a,\"b\nc,d\n", "t.csv"), ct4d::InputError);
}
