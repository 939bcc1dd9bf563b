#include <gtest/gtest.h>

#include <random>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/xml_lite.hpp"

using namespace ct4d;

TEST(XmlLite, ParsesElementsAttributesText) {
  const auto root = xml_lite::parse(
      "<?xml version='1.0'?><!-- c --><A x=\"1\" y='two'><B>  3.5 </B><C/><B>&lt;b&amp;</B></A>", "t.xml");
  const auto* a = root.find("A");
  ASSERT_NE(a, nullptr);
  EXPECT_EQ(*a->attribute("y"), "two");
  EXPECT_EQ(a->find("B")->text, "3.5");
  EXPECT_EQ(a->children[2].text, "<b&");
  EXPECT_NE(root.find_deep("C"), nullptr);
  EXPECT_DOUBLE_EQ(xml_lite::to_double(a->find("B")->text, "t.xml", "B"), 3.5);
  EXPECT_THROW(xml_lite::to_double("nan", "t.xml", "B"), InputError);
  EXPECT_THROW(xml_lite::to_double("1x", "t.xml", "B"), InputError);
}

TEST(XmlLite, RejectsBrokenDocuments) {
  for (const char* bad : {"", "<A>", "<A></B>", "<A x=1/>", "text", "<A><!-- </A>", "<A>&foo;</A>"})
    EXPECT_THROW(xml_lite::parse(bad, "b.xml"), InputError) << bad;
}

TEST(XmlLite, MutatedInputsNeverCrash) {
  const std::string seed =
      "<RTKThreeDCircularGeometry version=\"3\"><Projection><GantryAngle>1</GantryAngle></Projection>"
      "<![CDATA[x]]></RTKThreeDCircularGeometry>";
  std::mt19937 rng(7);
  int parsed = 0;
  for (int n = 0; n < 20000; ++n) {
    std::string s = seed;
    const int edits = 1 + static_cast<int>(rng() % 4);
    for (int e = 0; e < edits; ++e) {
      const std::size_t pos = rng() % (s.size() + 1);
      switch (rng() % 3) {
        case 0: if (pos < s.size()) s.erase(pos, 1 + rng() % 8); break;
        case 1: s.insert(pos, 1, "<>/=\"'&![]ax"[rng() % 12]); break;
        default: if (pos < s.size()) s[pos] = static_cast<char>(rng() % 256); break;
      }
    }
    try {
      xml_lite::parse(s, "fuzz.xml");
      ++parsed;
    } catch (const InputError&) {
    }
  }
  EXPECT_GT(parsed, 0);
}
