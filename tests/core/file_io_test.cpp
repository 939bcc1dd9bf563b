#include <gtest/gtest.h>
#include <sys/mount.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/core/utf8.hpp"
#include "test_util.hpp"

namespace fs = std::filesystem;

TEST(Utf8, ValidUtf8PassesAndOtherBytesAreLatin1) {
  EXPECT_EQ(ct4d::utf8_from_bytes("plain ascii"), "plain ascii");
  EXPECT_EQ(ct4d::utf8_from_bytes("M\xc3\xbcller"), "M\xc3\xbcller");
  EXPECT_EQ(ct4d::utf8_from_bytes("M\xfcller"), "M\xc3\xbcller");
  EXPECT_EQ(ct4d::utf8_from_bytes("\xe9\xc3"), "\xc3\xa9\xc3\x83");   // a cut sequence at the end
  EXPECT_EQ(ct4d::utf8_from_bytes("\xed\xa0\x80"), "\xc3\xad\xc2\xa0\xc2\x80");  // a surrogate is not UTF-8
  EXPECT_EQ(ct4d::utf8_from_bytes("\xf0\x9f\x98\x80"), "\xf0\x9f\x98\x80");
}

TEST(FileIo, WritesAtomicallyAndReplaces) {
  const fs::path d = ct4d::test::fresh_temp("ct4d_file_io", "atomic");
  fs::create_directories(d);
  ct4d::write_file_atomic((d / "a.txt").string(), "first");
  ct4d::write_file_atomic((d / "a.txt").string(), "second");
  std::ifstream f(d / "a.txt");
  std::string s;
  std::getline(f, s);
  EXPECT_EQ(s, "second");
  EXPECT_EQ(std::distance(fs::directory_iterator(d), fs::directory_iterator()), 1);
  EXPECT_THROW(ct4d::write_file_atomic((d / "missing" / "a.txt").string(), "x"), ct4d::OutputError);
  EXPECT_THROW(ct4d::check_file_size((d / "a.txt").string(), 7), ct4d::OutputError);
  fs::remove_all(d);
}

TEST(FileIo, AFullDiskIsAnErrorAndLeavesTheOldFile) {
  const fs::path d = ct4d::test::fresh_temp("ct4d_file_io", "full");
  fs::create_directories(d);
  if (::mount("tmpfs", d.c_str(), "tmpfs", 0, "size=64k") != 0) {
    fs::remove_all(d);
    GTEST_SKIP() << "mounting a tmpfs is not allowed here";
  }
  ct4d::write_file_atomic((d / "a.bin").string(), "old");
  EXPECT_THROW(ct4d::write_file_atomic((d / "a.bin").string(), std::string(200000, 'x')), ct4d::OutputError);
  std::ifstream f(d / "a.bin");
  std::string s;
  std::getline(f, s);
  EXPECT_EQ(s, "old");
  EXPECT_EQ(std::distance(fs::directory_iterator(d), fs::directory_iterator()), 1) << "temporary file left behind";
  ::umount2(d.c_str(), MNT_DETACH);
  fs::remove_all(d);
}
