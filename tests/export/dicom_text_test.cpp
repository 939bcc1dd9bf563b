// DICOM string values made valid for their VR before they are written: lengths in bytes
// cut at a character boundary, separators and control characters replaced, CS upper
// case, UTF-8 flagged for ISO_IR 192; every change reported.
#include <gtest/gtest.h>

#include "dicom_text.hpp"

namespace ct4d::exporter::detail {
namespace {

TEST(DicomText, ValidValuesPassUnchanged) {
  const std::string id64(64, '7');
  const auto a = dicom_text(id64, Vr::LO, "PatientID");
  EXPECT_EQ(a.value, id64);
  EXPECT_TRUE(a.changes.empty());
  EXPECT_FALSE(a.non_ascii);
  const auto b = dicom_text("DOE^JANE", Vr::PN, "PatientName");
  EXPECT_EQ(b.value, "DOE^JANE");
  EXPECT_TRUE(b.changes.empty());
}

TEST(DicomText, InvalidValuesAreMadeValidAndReported) {
  const auto longid = dicom_text(std::string(65, 'A'), Vr::LO, "PatientID");
  EXPECT_EQ(longid.value.size(), 64u);
  ASSERT_EQ(longid.changes.size(), 1u);
  EXPECT_NE(longid.changes[0].find("PatientID"), std::string::npos);
  const auto bs = dicom_text("DOE\\JOHN", Vr::PN, "PatientName");
  EXPECT_EQ(bs.value, "DOE^JOHN");
  EXPECT_EQ(bs.changes.size(), 1u);
  EXPECT_EQ(dicom_text("a\\b", Vr::LO, "x").value, "a b");
  EXPECT_EQ(dicom_text("tab\there", Vr::SH, "x").value, "tab here");
  EXPECT_EQ(dicom_text("line\nbreak", Vr::LT, "x").value, "line\nbreak");  // allowed in text VRs
  EXPECT_EQ(dicom_text("hfs", Vr::CS, "PatientPosition").value, "HFS");
  EXPECT_EQ(dicom_text("a-b", Vr::CS, "x").value, "A_B");
  EXPECT_EQ(dicom_text("A^B^C^D^E^F", Vr::PN, "x").value, "A^B^C^D^E");
  EXPECT_EQ(dicom_text("12345678901234567", Vr::SH, "x").value.size(), 16u);
}

TEST(DicomText, Utf8IsKeptWholeAndFlagged) {
  const auto m = dicom_text("M\xC3\xBCLLER^ANNA", Vr::PN, "PatientName");  // Müller, UTF-8
  EXPECT_EQ(m.value, "M\xC3\xBCLLER^ANNA");
  EXPECT_TRUE(m.non_ascii);
  EXPECT_TRUE(m.changes.empty());
  const auto latin1 = dicom_text("M\xFCLLER", Vr::PN, "PatientName");  // Latin-1 byte: read as such
  EXPECT_EQ(latin1.value, "M\xC3\xBCLLER");
  EXPECT_EQ(latin1.changes.size(), 1u);
  // A cut never splits a character: 63 ASCII bytes and a two-byte character make 65.
  const auto cut = dicom_text(std::string(63, 'A') + "\xC3\xBC", Vr::LO, "x");
  EXPECT_EQ(cut.value, std::string(63, 'A'));
}

}  // namespace
}  // namespace ct4d::exporter::detail
