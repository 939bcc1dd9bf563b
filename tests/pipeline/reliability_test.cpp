// Reliability of the ct4d command as a hostile user and a full disk see it: inputs are
// never deleted, a failed write never reports success or leaves a file under its final
// name, output paths are checked before the compute, exit codes are the documented ones.
#include <gtest/gtest.h>

#include <sys/mount.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <map>
#include <sstream>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include "csv.hpp"
#include "test_util.hpp"

namespace fs = std::filesystem;

namespace {

struct Result {
  int code;
  std::string out;
};

/// Runs ct4d; `limit_s` > 0 kills it after that many seconds (exit code 124).
Result run(const std::string& args, int limit_s = 0) {
  const std::string cmd =
      (limit_s > 0 ? "timeout -s KILL " + std::to_string(limit_s) + " " : std::string()) + CT4D_BIN + " " + args + " 2>&1";
  Result r{0, ""};
  FILE* p = popen(cmd.c_str(), "r");
  std::array<char, 4096> buf;
  while (p && fgets(buf.data(), buf.size(), p)) r.out += buf.data();
  const int st = pclose(p);
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return r;
}

std::string q(const fs::path& p) { return "'" + p.string() + "'"; }

/// Every regular file under `dir`, counted.
std::size_t count_files(const fs::path& dir) {
  std::size_t n = 0;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator(); ++it)
    n += it->is_regular_file() ? 1 : 0;
  return n;
}

/// Names under `dir` (not recursive), for "nothing left behind" checks.
std::string listing(const fs::path& dir) {
  std::string s;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) s += e.path().filename().string() + " ";
  return s;
}

const char* kGrid = "--set fdk.size_xy=64 --set fdk.size_z=48 --set fdk.spacing_xy_mm=4 --set fdk.spacing_z_mm=4";

/// The `fdk` arguments that reconstruct the k-th fullest bin of the sorting in `srt`
/// (export takes phase volumes, each labelled with its bin by fdk --phase).
std::string phase_args(const fs::path& srt, int k) {
  std::ifstream f(srt / "phases.csv");
  std::string line;
  std::getline(f, line);
  std::map<int, int> n;
  while (std::getline(f, line)) {
    std::stringstream ss(line);
    std::string c;
    for (int i = 0; std::getline(ss, c, ','); ++i)
      if (i == 6) ++n[std::stoi(c)];
  }
  std::vector<std::pair<int, int>> bins;
  for (const auto& [b, c] : n)
    if (b >= 0) bins.push_back({c, b});
  std::sort(bins.rbegin(), bins.rend());
  return " --phases '" + (srt / "phases.csv").string() + "' --phase " + std::to_string(bins.at(static_cast<std::size_t>(k)).second);
}

/// One tiny acquisition, ingested and sorted, shared by the tests (read-only to them).
class Reliability : public ::testing::Test {
 protected:
  static fs::path root, acq, ing, srt;
  static void SetUpTestSuite() {
    root = ct4d::test::fresh_temp("ct4d_rel", "suite");
    fs::create_directories(root);
    acq = root / "acq";
    ing = root / "ing";
    srt = root / "sorted";
    const Result p = run("phantom --preset tiny --set views=40 --out " + q(acq));
    ASSERT_EQ(p.code, 0) << p.out;
    const Result i = run("ingest " + q(acq) + " --out " + q(ing));
    ASSERT_EQ(i.code, 0) << i.out;
    const Result s = run("sort " + q(ing) + " --out " + q(srt));
    ASSERT_EQ(s.code, 0) << s.out;
  }
  static void TearDownTestSuite() {
    std::error_code ec;
    fs::remove_all(root, ec);
  }
  fs::path dir;  ///< this test's own folder
  void SetUp() override {
    dir = ct4d::test::fresh_temp("ct4d_rel", ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir);
  }
  void TearDown() override {
    for (const auto& m : mounts) ::umount2(m.c_str(), MNT_DETACH);
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  std::vector<std::string> mounts;
  /// A tmpfs of `kib` KiB at dir/name (a full disk on demand); false where mounting is
  /// not allowed.
  bool small_disk(const std::string& name, int kib, bool read_only = false) {
    const fs::path m = dir / name;
    fs::create_directories(m);
    const std::string opts = "size=" + std::to_string(kib) + "k" + (read_only ? ",ro" : "");
    if (::mount("tmpfs", m.c_str(), "tmpfs", read_only ? MS_RDONLY : 0, opts.c_str()) != 0) return false;
    mounts.push_back(m.string());
    return true;
  }
  /// A copy of the acquisition for tests that try to destroy it.
  fs::path copy_acquisition(const fs::path& to) {
    fs::create_directories(to.parent_path());
    fs::copy(acq, to, fs::copy_options::recursive);
    return to;
  }
};
fs::path Reliability::root, Reliability::acq, Reliability::ing, Reliability::srt;

// --- never delete an input ------------------------------------------------------------

TEST_F(Reliability, IngestRefusesItsOwnInputAsOutput) {
  const fs::path a = copy_acquisition(dir / "acq");
  const std::size_t n = count_files(a);
  const Result r = run("ingest " + q(a) + " --out " + q(a) + " --force");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("--out"), std::string::npos) << r.out;
  EXPECT_EQ(count_files(a), n) << "the acquisition lost files";
  // The same folder spelled differently (trailing slash, "./", a symbolic link).
  fs::create_directory_symlink(a, dir / "link");
  for (const std::string& o : {a.string() + "/", (a / ".").string(), (dir / "link").string()}) {
    const Result r2 = run("ingest " + q(a) + " --out " + q(o) + " --force");
    EXPECT_EQ(r2.code, 2) << o << ": " << r2.out;
    EXPECT_EQ(count_files(a), n) << o;
  }
}

TEST_F(Reliability, IngestRefusesAFolderAboveOrInsideItsInput) {
  const fs::path a = copy_acquisition(dir / "parent" / "acq");
  std::ofstream(dir / "parent" / "unrelated.txt") << "keep me\n";
  const std::size_t n = count_files(dir / "parent");
  const Result above = run("ingest " + q(a) + " --out " + q(dir / "parent") + " --force");
  EXPECT_EQ(above.code, 2) << above.out;
  const Result inside = run("ingest " + q(a) + " --out " + q(a / "acquisition" / "ing") + " --force");
  EXPECT_EQ(inside.code, 2) << inside.out;
  EXPECT_EQ(count_files(dir / "parent"), n);
  EXPECT_TRUE(fs::exists(dir / "parent" / "unrelated.txt"));
}

TEST_F(Reliability, ForceReplacesOnlyAFolderCt4dWrote) {
  // A folder someone else wrote: refused with --force, left as it was.
  fs::create_directories(dir / "theirs" / "sub");
  std::ofstream(dir / "theirs" / "sub" / "notes.txt") << "keep me\n";
  const Result r = run("ingest " + q(acq) + " --out " + q(dir / "theirs") + " --force");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("not written by ct4d"), std::string::npos) << r.out;
  EXPECT_TRUE(fs::exists(dir / "theirs" / "sub" / "notes.txt"));
  const Result p = run("phantom --preset tiny --set views=8 --out " + q(dir / "theirs") + " --force");
  EXPECT_EQ(p.code, 2) << p.out;
  EXPECT_TRUE(fs::exists(dir / "theirs" / "sub" / "notes.txt"));
  // A plain file in the way is never replaced by a folder.
  std::ofstream(dir / "afile") << "keep me\n";
  EXPECT_EQ(run("ingest " + q(acq) + " --out " + q(dir / "afile") + " --force").code, 2);
  EXPECT_TRUE(fs::is_regular_file(dir / "afile"));
  // What ct4d wrote, it may replace.
  const Result first = run("ingest " + q(acq) + " --out " + q(dir / "ours"));
  ASSERT_EQ(first.code, 0) << first.out;
  EXPECT_TRUE(fs::exists(dir / "ours" / ".ct4d-output"));
  const Result again = run("ingest " + q(acq) + " --out " + q(dir / "ours") + " --force");
  EXPECT_EQ(again.code, 0) << again.out;
  EXPECT_TRUE(fs::exists(dir / "ours" / "projections.mha"));
  const Result ph = run("phantom --preset tiny --set views=8 --out " + q(dir / "ph"));
  ASSERT_EQ(ph.code, 0) << ph.out;
  EXPECT_EQ(run("phantom --preset tiny --set views=8 --out " + q(dir / "ph") + " --force").code, 0);
  EXPECT_EQ(listing(dir).find(".partial"), std::string::npos) << listing(dir);
  EXPECT_EQ(listing(dir).find(".old"), std::string::npos) << listing(dir);
}

TEST_F(Reliability, StagingNeverRemovesAFolderOfTheSameName) {
  // Earlier versions staged into OUT.partial and removed whatever had that name first.
  fs::create_directories(dir / "ing.partial");
  std::ofstream(dir / "ing.partial" / "mine.txt") << "keep me\n";
  fs::create_directories(dir / ".part-dicom");
  std::ofstream(dir / ".part-dicom" / "mine.txt") << "keep me\n";
  ASSERT_EQ(run("ingest " + q(acq) + " --out " + q(dir / "ing")).code, 0);
  const fs::path vol = dir / "vol.mha";
  ASSERT_EQ(run("--set fdk.size_xy=16 --set fdk.size_z=2 fdk " + q(ing) + phase_args(srt, 0) + " --out " + q(vol)).code, 0);
  const Result e = run("export --out " + q(dir / "dicom") + " " + q(vol));
  EXPECT_EQ(e.code, 0) << e.out;
  EXPECT_TRUE(fs::exists(dir / "ing.partial" / "mine.txt"));
  EXPECT_TRUE(fs::exists(dir / ".part-dicom" / "mine.txt"));
}

TEST_F(Reliability, FdkNeverWritesOverItsInputs) {
  fs::create_directories(dir / "ing");
  for (const char* f : {"projections.mha", "geometry.xml"}) fs::copy_file(ing / f, dir / "ing" / f);
  const auto bytes = fs::file_size(dir / "ing" / "projections.mha");
  const Result r = run(std::string(kGrid) + " fdk " + q(dir / "ing") + " --out " + q(dir / "ing" / "projections.mha") +
                       " --force");
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_EQ(fs::file_size(dir / "ing" / "projections.mha"), bytes);
}

// --- a failed write is a failure, with nothing under the final name ----------------------

TEST_F(Reliability, FdkOnAFullDiskFailsAndLeavesNoFile) {
  if (!small_disk("disk", 256)) GTEST_SKIP() << "mounting a tmpfs is not allowed here";
  const fs::path out = dir / "disk" / "prior.mha";  // 64*64*48 floats: 786 kB
  const Result r = run(std::string(kGrid) + " fdk " + q(ing) + " --out " + q(out));
  EXPECT_NE(r.code, 0) << r.out;
  EXPECT_FALSE(fs::exists(out)) << "a truncated volume was published, " << fs::file_size(out) << " bytes";
  EXPECT_EQ(listing(dir / "disk"), "") << "temporary files left behind";
}

TEST_F(Reliability, ExportOnAFullDiskFailsAndLeavesNoSeries) {
  const fs::path vol = dir / "vol.mha", vol2 = dir / "vol2.mha";
  ASSERT_EQ(run(std::string(kGrid) + " fdk " + q(ing) + phase_args(srt, 0) + " --out " + q(vol)).code, 0);
  ASSERT_EQ(run(std::string(kGrid) + " fdk " + q(ing) + phase_args(srt, 1) + " --out " + q(vol2)).code, 0);
  if (!small_disk("disk", 200)) GTEST_SKIP() << "mounting a tmpfs is not allowed here";
  const fs::path out = dir / "disk" / "dicom";  // 2 series of 48 slices of 8 kB
  const Result r = run("export --out " + q(out) + " " + q(vol) + " " + q(vol2));
  EXPECT_NE(r.code, 0) << r.out;
  EXPECT_FALSE(fs::exists(out)) << "a truncated export was published";
  EXPECT_EQ(listing(dir / "disk"), "") << "temporary files left behind";
}

TEST_F(Reliability, ExportWhoseLastFileDoesNotFitFails) {
  // Room for the DICOM files but (almost) none for export.json: the summary must not be
  // published empty.
  const fs::path vol = dir / "vol.mha";
  ASSERT_EQ(run("--set fdk.size_xy=32 --set fdk.size_z=4 fdk " + q(ing) + phase_args(srt, 0) + " --out " + q(vol)).code, 0);
  bool failed_once = false;
  for (int kib = 16; kib <= 64 && !failed_once; kib += 4) {
    const std::string name = "disk" + std::to_string(kib);
    if (!small_disk(name, kib)) GTEST_SKIP() << "mounting a tmpfs is not allowed here";
    const fs::path out = dir / name / "dicom";
    const Result r = run("export --out " + q(out) + " " + q(vol));
    if (r.code != 0) {
      EXPECT_FALSE(fs::exists(out)) << kib << " KiB: " << r.out;
    } else {
      ASSERT_TRUE(fs::exists(out / "export.json"));
      EXPECT_GT(fs::file_size(out / "export.json"), 10u) << kib << " KiB: success over an empty export.json";
      for (const auto& e : fs::recursive_directory_iterator(out))
        if (e.path().extension() == ".dcm") EXPECT_GT(e.file_size(), 2048u) << e.path();
    }
    failed_once = r.code != 0;
  }
}

TEST_F(Reliability, IngestOnAFullDiskFailsAndLeavesNothing) {
  if (!small_disk("disk", 300)) GTEST_SKIP() << "mounting a tmpfs is not allowed here";
  const fs::path out = dir / "disk" / "ing";
  const Result r = run("ingest " + q(acq) + " --out " + q(out));
  EXPECT_NE(r.code, 0) << r.out;
  EXPECT_FALSE(fs::exists(out));
  EXPECT_EQ(listing(dir / "disk"), "") << "temporary files left behind";
}

TEST_F(Reliability, SortOnAFullDiskFails) {
  if (!small_disk("disk", 8)) GTEST_SKIP() << "mounting a tmpfs is not allowed here";
  const fs::path out = dir / "disk" / "sorted";
  const Result r = run("sort " + q(ing) + " --out " + q(out));
  EXPECT_NE(r.code, 0) << r.out;
  for (const char* f : {"phases.csv", "sort.png", "sort.json"})
    if (fs::exists(out / f)) EXPECT_GT(fs::file_size(out / f), 0u) << f;
}

// --- output paths checked before the compute ---------------------------------------------

TEST_F(Reliability, FdkChecksItsOutputBeforeTheCompute) {
  struct Case {
    std::string out, says;
  };
  fs::create_directories(dir / "afolder");
  const std::vector<Case> cases = {{(dir / "p.txt").string(), "extension"},
                                   {(dir / "missing" / "p.mha").string(), "does not exist"},
                                   {(dir / "p.mha/").string(), "trailing slash"},
                                   {(dir / "afolder").string(), "extension"}};
  for (const auto& c : cases) {
    const Result r = run(std::string(kGrid) + " fdk " + q(ing) + " --out " + q(c.out));
    EXPECT_EQ(r.code, 2) << c.out << ": " << r.out;
    EXPECT_NE(r.out.find(c.says), std::string::npos) << c.out << ": " << r.out;
    EXPECT_EQ(r.out.find("fdk: 0%"), std::string::npos) << c.out << ": the compute ran first\n" << r.out;
  }
  if (small_disk("ro", 64, true)) {
    const Result r = run(std::string(kGrid) + " fdk " + q(ing) + " --out " + q(dir / "ro" / "p.mha"));
    EXPECT_EQ(r.code, 2) << r.out;
    EXPECT_EQ(r.out.find("fdk: 0%"), std::string::npos) << "the compute ran first\n" << r.out;
  }
}

TEST_F(Reliability, IngestAndExportCheckTheirOutputBeforeTheWork) {
  const Result i = run("ingest " + q(acq) + " --out " + q(dir / "missing" / "ing"));
  EXPECT_EQ(i.code, 2) << i.out;
  EXPECT_EQ(i.out.find("ingest: 0%"), std::string::npos) << i.out;
  const Result t = run("ingest " + q(acq) + " --out " + q(dir / "ing2/"));
  EXPECT_EQ(t.code, 0) << "a trailing slash is the same folder: " << t.out;
  EXPECT_TRUE(fs::exists(dir / "ing2" / "projections.mha"));
  if (small_disk("ro", 64, true)) {
    const Result r = run("ingest " + q(acq) + " --out " + q(dir / "ro" / "ing"));
    EXPECT_EQ(r.code, 2) << r.out;
    EXPECT_EQ(r.out.find("ingest: 0%"), std::string::npos) << r.out;
  }
}

// --- names from other systems --------------------------------------------------------------

/// The column `name` of a CSV file, per row.
std::vector<std::string> column(const fs::path& csv, const std::string& name) {
  std::ifstream f(csv, std::ios::binary);
  const std::string text((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  const auto rows = ct4d::pipeline::parse_csv(text, csv.string());
  std::vector<std::string> out;
  if (rows.empty()) return out;
  const auto c = std::find(rows[0].begin(), rows[0].end(), name) - rows[0].begin();
  for (std::size_t i = 1; i < rows.size(); ++i) out.push_back(static_cast<std::size_t>(c) < rows[i].size() ? rows[i][c] : "?");
  return out;
}

TEST_F(Reliability, CommaAndLatin1InFileNamesChangeNothing) {
  const fs::path a = copy_acquisition(dir / "acq");
  const fs::path from = a / "acquisition" / "Proj_00003.hnd";
  ASSERT_TRUE(fs::exists(from)) << listing(a / "acquisition");
  fs::rename(from, a / "acquisition" / "Proj_00003,M\xfcller \"x\".hnd");
  const Result i = run("ingest " + q(a) + " --out " + q(dir / "ing"));
  ASSERT_EQ(i.code, 0) << i.out;
  const Result s = run("sort " + q(dir / "ing") + " --out " + q(dir / "sorted"));
  ASSERT_EQ(s.code, 0) << s.out;
  for (const char* c : {"time_s", "gantry_angle_deg", "i0"})
    EXPECT_EQ(column(dir / "ing" / "views.csv", c), column(ing / "views.csv", c)) << c;
  for (const char* c : {"time_s", "phase", "bin"})
    EXPECT_EQ(column(dir / "sorted" / "phases.csv", c), column(srt / "phases.csv", c)) << c;
  // The manifest is valid JSON with the name (its Latin-1 byte as UTF-8).
  std::ifstream m(dir / "ing" / "manifest.json");
  const std::string text((std::istreambuf_iterator<char>(m)), std::istreambuf_iterator<char>());
  EXPECT_NE(text.find("Proj_00003,M\xc3\xbcller"), std::string::npos);
}

TEST_F(Reliability, Latin1PatientIdInTheTraceIsReported) {
  const fs::path a = copy_acquisition(dir / "acq");
  const fs::path vxp = a / "rpm" / "trace.vxp";
  std::ifstream in(vxp, std::ios::binary);
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  in.close();
  const std::size_t k = text.find("Patient_ID=PHANTOM");
  ASSERT_NE(k, std::string::npos);
  text.replace(k, 18, "Patient_ID=M\xfcller\xe9");
  std::ofstream(vxp, std::ios::binary) << text;
  const Result r = run("info " + q(vxp));
  EXPECT_EQ(r.code, 0) << r.out;
  EXPECT_NE(r.out.find("M\xc3\xbcller\xc3\xa9"), std::string::npos) << r.out;
  const Result i = run("ingest " + q(a) + " --out " + q(dir / "ing"));
  EXPECT_EQ(i.code, 0) << i.out;
}

// --- what export refuses ------------------------------------------------------------------

/// A MetaImage written by hand (not by the code under test): 4 x 3 x 2 floats, labelled
/// as ct4d fdk labels a phase volume (bin `bin` of 10) or, with bin -1, a prior.
void write_mha(const fs::path& p, const std::vector<float>& v, int bin = 1) {
  std::ofstream f(p, std::ios::binary);
  f << "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\nDimSize = 4 3 2\n"
       "ElementSpacing = 2 2 3\nOffset = -10 -20 -30\nElementType = MET_FLOAT\n";
  if (bin < 0)
    f << "ct4d_kind = prior\n";
  else
    f << "ct4d_kind = fdk\nct4d_bin = " << bin << "\nct4d_bins = 10\nct4d_mode = phase\nct4d_bin_usable = true\n";
  f << "ElementDataFile = LOCAL\n";
  f.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(float)));
}

TEST_F(Reliability, ExportRefusesNaNAndInfVoxelsNamingHowManyAndWhere) {
  std::vector<float> v(24, 0.02f);
  write_mha(dir / "ok.mha", v);
  v[1 + 4 * 2 + 12 * 1] = NAN;  // voxel (1, 2, 1)
  v[23] = INFINITY;
  write_mha(dir / "bad.mha", v, 2);
  write_mha(dir / "bad_prior.mha", v, -1);
  const Result r = run("export --phantom --out " + q(dir / "dicom") + " " + q(dir / "ok.mha") + " " + q(dir / "bad.mha"));
  EXPECT_EQ(r.code, 3) << r.out;
  EXPECT_NE(r.out.find("bad.mha"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("2 of 24"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("(1, 2, 1)"), std::string::npos) << r.out;
  EXPECT_FALSE(fs::exists(dir / "dicom"));
  EXPECT_EQ(listing(dir).find("dicom"), std::string::npos) << listing(dir);
  const Result p =
      run("export --phantom --out " + q(dir / "dicom") + " --prior " + q(dir / "bad_prior.mha") + " " + q(dir / "ok.mha"));
  EXPECT_EQ(p.code, 3) << p.out;
  EXPECT_NE(p.out.find("2 of 24"), std::string::npos) << p.out;
  EXPECT_EQ(run("export --phantom --out " + q(dir / "dicom") + " " + q(dir / "ok.mha")).code, 0);
}

TEST_F(Reliability, AFifoIsRefusedNotWaitedOn) {
  ASSERT_EQ(::mkfifo((dir / "fifo.hnd").c_str(), 0600), 0);
  const auto t0 = std::chrono::steady_clock::now();
  const Result i = run("info " + q(dir / "fifo.hnd"), 20);
  EXPECT_EQ(i.code, 3) << i.out;
  ASSERT_EQ(::mkfifo((dir / "fifo.mha").c_str(), 0600), 0);
  const Result e = run("export --out " + q(dir / "dicom") + " " + q(dir / "fifo.mha"), 20);
  EXPECT_EQ(e.code, 3) << e.out;
  ASSERT_EQ(::mkfifo((dir / "phases.csv").c_str(), 0600), 0);
  const Result f = run(std::string(kGrid) + " fdk " + q(ing) + " --phases " + q(dir / "phases.csv") + " --phase 0 --out " +
                       q(dir / "p.mha"), 20);
  EXPECT_EQ(f.code, 3) << f.out;
  // A FIFO inside an acquisition folder is not a file of it: skipped, not read.
  const fs::path a = copy_acquisition(dir / "acq");
  ASSERT_EQ(::mkfifo((a / "acquisition" / "Proj_99999.hnd").c_str(), 0600), 0);
  EXPECT_EQ(run("ingest " + q(a) + " --out " + q(dir / "ing"), 60).code, 0);
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 60.0);
}

TEST_F(Reliability, FdkRefusesAGridThatCannotFitBeforeAllocating) {
  // 4096 x 4096 x 4096 floats: 256 GiB.
  const Result r = run("--set fdk.size_xy=4096 --set fdk.size_z=4096 fdk " + q(ing) + " --out " + q(dir / "big.mha"), 60);
  EXPECT_EQ(r.code, 2) << r.out;
  EXPECT_NE(r.out.find("GiB"), std::string::npos) << r.out;
  EXPECT_EQ(r.out.find("fdk: 0%"), std::string::npos) << r.out;
}

TEST_F(Reliability, AnEarlierExportInsideTheAcquisitionIsNotThePlanningCt) {
  const fs::path a = copy_acquisition(dir / "acq");
  const fs::path vol = dir / "vol.mha";
  ASSERT_EQ(run("--set fdk.size_xy=16 --set fdk.size_z=3 fdk " + q(ing) + phase_args(srt, 0) + " --out " + q(vol)).code, 0);
  // "a_export" sorts before "planning_ct": the first CT folder found.
  const Result e = run("export --out " + q(a / "a_export") + " " + q(vol));
  ASSERT_EQ(e.code, 0) << e.out;
  const Result i = run("ingest " + q(a) + " --out " + q(dir / "ing"));
  ASSERT_EQ(i.code, 0) << i.out;
  auto slices = [](const fs::path& manifest) {
    std::ifstream f(manifest);
    const std::string t((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    const std::size_t k = t.find("\"slices\":");
    return k == std::string::npos ? std::string("none") : t.substr(k, t.find(',', k) - k);
  };
  EXPECT_EQ(slices(dir / "ing" / "manifest.json"), slices(ing / "manifest.json"));
  EXPECT_NE(i.out.find("earlier ct4d export"), std::string::npos) << i.out;
}

TEST_F(Reliability, ANoiseTraceIsAWarningInTheSortResult) {
  // The RPM amplitudes replaced by noise: the trace still parses and still syncs.
  const fs::path i2 = dir / "ing";
  fs::copy(ing, i2, fs::copy_options::recursive);
  std::ifstream in(i2 / "trace.csv");
  std::string header, line, out;
  std::getline(in, header);
  out = header + "\n";
  const auto cols = ct4d::pipeline::parse_csv(header, "trace.csv").front();
  const auto ca = std::find(cols.begin(), cols.end(), "amplitude_mm") - cols.begin();
  const auto cp = std::find(cols.begin(), cols.end(), "phase_rad") - cols.begin();
  std::uint32_t x = 12345;
  while (std::getline(in, line)) {
    auto f = ct4d::pipeline::parse_csv(line, "trace.csv").front();
    x = x * 1664525u + 1013904223u;
    f[static_cast<std::size_t>(ca)] = std::to_string(static_cast<double>(x >> 8) / (1 << 24) * 10.0);
    f[static_cast<std::size_t>(cp)] = "";
    for (std::size_t k = 0; k < f.size(); ++k) out += (k ? "," : "") + f[k];
    out += "\n";
  }
  in.close();
  std::ofstream(i2 / "trace.csv") << out;
  const Result r = run("--set sorting.signal=rpm sort " + q(i2) + " --out " + q(dir / "sorted"));
  ASSERT_EQ(r.code, 0) << r.out;
  {
    std::ifstream j(dir / "sorted" / "sort.json");
    const std::string t((std::istreambuf_iterator<char>(j)), std::istreambuf_iterator<char>());
    EXPECT_NE(t.find("looks like noise"), std::string::npos) << t;
  }
  // The real trace carries no such warning.
  std::ifstream j(srt / "sort.json");
  const std::string t((std::istreambuf_iterator<char>(j)), std::istreambuf_iterator<char>());
  EXPECT_EQ(t.find("looks like noise"), std::string::npos) << t;
  EXPECT_EQ(t.find("another scan"), std::string::npos) << t;
}

// --- exit codes --------------------------------------------------------------------------

TEST_F(Reliability, UsageErrorsExitWithTheConfigurationCode) {
  for (const std::string& a : std::vector<std::string>{"", "nonsense", "ingest", "fdk --out x.mha", "--bogus config", "config --bogus",
                               "fdk " + ing.string() + " --out x.mha --phase notanumber", "export --out x", "sort", "restore",
                               "phantom --preset nonsense --out " + (dir / "p").string(), "config --set no.such.key=1",
                               "devices --bogus", "--device gpu config", "--threads -3 config", "--threads many config",
                               "sort " + ing.string() + " --signal nonsense --out " + (dir / "s").string(),
                               "restore " + ing.string() + " --phases x.csv --phase -1 --prior x.mha --out y.mha"}) {
    const Result r = run(a);
    EXPECT_EQ(r.code, 2) << "'" << a << "': " << r.out;
  }
  EXPECT_EQ(run("--help").code, 0);
  EXPECT_EQ(run("fdk --help").code, 0);
  EXPECT_EQ(run("--version").code, 0);
  // A missing input is an input error.
  EXPECT_EQ(run("ingest " + q(dir / "nothing") + " --out " + q(dir / "o")).code, 3);
  EXPECT_EQ(run("info " + q(dir / "nothing.hnd")).code, 3);
}

TEST_F(Reliability, FdkRefusesInconsistentPhaseArguments) {
  const std::string base = std::string(kGrid) + " fdk " + q(ing) + " ";
  const fs::path phases = srt / "phases.csv";
  const Result no_phase = run(base + "--phases " + q(phases) + " --out " + q(dir / "a.mha"));
  EXPECT_EQ(no_phase.code, 2) << no_phase.out;
  EXPECT_NE(no_phase.out.find("--phase"), std::string::npos) << no_phase.out;
  const Result negative = run(base + "--phases " + q(phases) + " --phase -1 --out " + q(dir / "b.mha"));
  EXPECT_EQ(negative.code, 2) << negative.out;
  const Result negative2 = run(base + "--phases " + q(phases) + " --phase -3 --out " + q(dir / "b.mha"));
  EXPECT_EQ(negative2.code, 2) << negative2.out;
  // Duplicate rows in the phase table: an input error naming the row.
  std::ifstream in(phases);
  std::string header, first, line, all;
  std::getline(in, header);
  std::getline(in, first);
  all = header + "\n" + first + "\n" + first + "\n";
  while (std::getline(in, line)) all += line + "\n";
  std::ofstream(dir / "dup.csv") << all;
  std::vector<std::string> cols;
  for (std::size_t a = 0, b; a <= first.size(); a = b + 1) {
    b = first.find(',', a);
    if (b == std::string::npos) b = first.size();
    cols.push_back(first.substr(a, b - a));
  }
  ASSERT_GE(cols.size(), 7u) << first;
  const std::string bin = cols[6];  // index,time_s,angle_deg,signal,phase,amplitude,bin,flags
  const Result dup = run(base + "--phases " + q(dir / "dup.csv") + " --phase " + (bin == "-1" ? "0" : bin) + " --out " +
                         q(dir / "c.mha"));
  EXPECT_EQ(dup.code, 3) << dup.out;
  EXPECT_NE(dup.out.find("row 2"), std::string::npos) << dup.out;
  EXPECT_FALSE(fs::exists(dir / "c.mha"));
  // An existing output needs --force.
  std::ofstream(dir / "exists.mha") << "old\n";
  const Result exists = run(base + "--out " + q(dir / "exists.mha"));
  EXPECT_EQ(exists.code, 2) << exists.out;
  std::ifstream old(dir / "exists.mha");
  std::getline(old, line);
  EXPECT_EQ(line, "old");
  EXPECT_EQ(run(base + "--out " + q(dir / "exists.mha") + " --force").code, 0);
}

}  // namespace
