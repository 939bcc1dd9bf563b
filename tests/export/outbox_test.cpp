// The outbox and the node list without a network: what enqueue accepts and keeps, the
// lock, and send.nodes parsing. Delivery to real peers is in send_test.py.
#include <gtest/gtest.h>

#include "test_util.hpp"

#include <filesystem>
#include <fstream>
#include <string>

#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"

namespace fs = std::filesystem;
using namespace ct4d;

namespace {

exporter::CtSeriesResult series(const fs::path& dir) {
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  return exporter::write_ct_series(Volume(8, 6, 3, {1, 1, 2}, {0, 0, 0}, -500.f), dir.string(), o);
}

}  // namespace

TEST(ExportNodes, ParsesAndRefusesWithTheEntry) {
  const auto n = exporter::parse_nodes(" tps=TPS_AE@10.1.2.3:104 , pacs=ORTHANC@pacs.local:4242");
  ASSERT_EQ(n.size(), 2u);
  EXPECT_EQ(n[0].name, "tps");
  EXPECT_EQ(n[0].ae_title, "TPS_AE");
  EXPECT_EQ(n[0].host, "10.1.2.3");
  EXPECT_EQ(n[0].port, 104);
  EXPECT_EQ(n[1].host, "pacs.local");
  EXPECT_FALSE(n[0].tls);
  const auto t = exporter::parse_nodes("sec=PACS@10.0.0.9:2762/tls");
  ASSERT_EQ(t.size(), 1u);
  EXPECT_TRUE(t[0].tls);
  EXPECT_EQ(t[0].port, 2762);
  EXPECT_TRUE(exporter::parse_nodes("").empty());
  for (const char* bad : {"tps", "tps=AE@host", "tps=@h:1", "tps=AE@h:0", "tps=AE@h:65536", "tps=AE@:104",
                          "tps=WAY_TOO_LONG_AE_TITLE@h:1", "a=X@h:1,a=Y@h:2", "tps=A\\B@h:1"}) {
    try {
      exporter::parse_nodes(bad);
      ADD_FAILURE() << bad << " was accepted";
    } catch (const InvalidArgument& e) {
      EXPECT_NE(std::string(e.what()).find("send.nodes"), std::string::npos) << e.what();
    }
  }
}

TEST(ExportOutbox, QueuesACopyThatOutlivesTheExportAndLocks) {
  const fs::path d = test::fresh_temp("ct4d_outbox", "queue");
  const auto s = series(d / "ct");
  const exporter::DicomNode node{"tps", "TPS", "127.0.0.1", 104};
  {
    exporter::Outbox box((d / "outbox").string());
    EXPECT_THROW(exporter::Outbox((d / "outbox").string()), Error);  // one sender at a time
    const auto job = box.enqueue(node, s.files, "CT 30%", d.string());
    EXPECT_EQ(job.instances, 3);
    EXPECT_EQ(job.series_instance_uid, s.series_instance_uid);
    // Not DICOM, or two series in one job: refused, nothing queued.
    std::ofstream(d / "junk.dcm") << "not dicom";
    EXPECT_THROW(box.enqueue(node, {(d / "junk.dcm").string()}, "x", ""), InputError);
    const auto other = series(d / "ct2");
    EXPECT_THROW(box.enqueue(node, {s.files[0], other.files[0]}, "x", ""), InputError);
    EXPECT_EQ(box.pending().size(), 1u);
  }
  fs::remove_all(d / "ct");
  const exporter::Outbox reader((d / "outbox").string(), false);
  const auto p = reader.pending();
  ASSERT_EQ(p.size(), 1u);
  EXPECT_EQ(p[0].accepted, 0);
  EXPECT_EQ(p[0].description, "CT 30%");
  EXPECT_EQ(p[0].node.ae_title, "TPS");
  std::size_t files = 0;
  for (const auto& e : fs::directory_iterator(d / "outbox" / "pending" / p[0].id)) files += e.path().extension() == ".dcm";
  EXPECT_EQ(files, 3u);
  std::ifstream j(d / "outbox" / "journal.jsonl");
  std::string line;
  ASSERT_TRUE(std::getline(j, line));
  EXPECT_NE(line.find("\"event\":\"queued\""), std::string::npos) << line;
  fs::remove_all(d);
}
