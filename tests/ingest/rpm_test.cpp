#include <gtest/gtest.h>

#include <cmath>

#include "ct4d/ingest.hpp"
#include "real_data.hpp"

using namespace ct4d;
using namespace ct4d::ingest;

namespace {
const std::string kSiro = real_data::file("vxp/SIRO_PT01_PT09-2_13112021.vxp");
const std::string kSine = real_data::file("vxp/plastimatch_sine_SYNTHETIC.vxp");

std::string vxp15(const std::string& data, const char* eol = "\n") {
  std::string h = std::string("[Header]") + eol + "CRC=0" + eol + "Version=1.5" + eol +
                  "Data_layout=amplitude,phase,timestamp,validflag,ttlin,mark" + eol + "Patient_ID=X" + eol +
                  "Date=01-02-2020" + eol + "Total_study_time=1" + eol + "Samples_per_second=25" + eol +
                  "Scale_factor=10.0" + eol + "[Data]" + eol;
  return h + data;
}
}  // namespace

TEST(Rpm, RealSiroVxp16) {
  CT4D_REQUIRE_REAL_DATA();
  const RpmTrace t = read_rpm(kSiro);
  EXPECT_EQ(t.format, "VXP");
  EXPECT_EQ(t.version, "1.6");
  ASSERT_EQ(t.signal.size(), 3823u);
  EXPECT_NEAR(t.signal.time_s.front(), 185.666, 1e-9);
  EXPECT_NEAR(t.signal.time_s.back(), 338.523, 1e-9);
  EXPECT_NEAR(t.samples_per_second, 25.0, 0);
  EXPECT_NEAR(t.signal.value[0], 2.617, 1e-12);  // 0.2617 cm * 10
  EXPECT_EQ(t.signal.unit, "mm");
  int z = 0, p = 0;
  for (const auto& m : t.marks) (m.kind == 'Z' ? z : p)++;
  EXPECT_EQ(z, 25);
  EXPECT_EQ(p, 25);
  EXPECT_EQ(t.invalid_samples, 5u + 1054u);
  std::size_t lost = 0, irr = 0;
  for (auto f : t.signal.flags) {
    lost += (f & kSignalTrackingLost) != 0;
    irr += (f & kSignalIrregular) != 0;
  }
  EXPECT_EQ(lost, 5u);
  EXPECT_EQ(irr, 1054u);
  const auto w = t.main_xray_window();
  ASSERT_TRUE(w.has_value());
  EXPECT_NEAR(w->start_s, 227.774, 1e-9);
  // ttlin is back to 1 at 332.364 s: the last low sample is just before it.
  EXPECT_LT(w->end_s, 332.364);
  EXPECT_GT(w->end_s, 332.364 - 0.1);
  EXPECT_EQ(t.ttlout.size(), t.signal.size());
}

TEST(Rpm, SyntheticSineLf) {
  CT4D_REQUIRE_REAL_DATA();
  const RpmTrace t = read_rpm(kSine);
  EXPECT_EQ(t.version, "1.6");
  ASSERT_GT(t.signal.size(), 100u);
  EXPECT_NEAR(t.samples_per_second, 40.0, 0);
  EXPECT_NEAR(t.signal.value[0], -10.0, 1e-12);
  EXPECT_NEAR(t.signal.time_s[1], 0.025, 1e-12);
  EXPECT_TRUE(t.xray_windows.empty());
}

TEST(Rpm, Vxp15CrlfAndLfAgree) {
  const std::string d = "0.1,0,0,0,1,Z\n0.2,1,40,-1,0,\n0.3,2,80,-2,0,P\n0.4,3,120,0,1,\n";
  std::string dc;
  for (char c : d) {
    if (c == '\n') dc += '\r';
    dc += c;
  }
  const RpmTrace a = parse_vxp(vxp15(d), "lf.vxp");
  const RpmTrace b = parse_vxp(vxp15(dc, "\r\n"), "crlf.vxp");
  ASSERT_EQ(a.signal.size(), 4u);
  ASSERT_EQ(b.signal.size(), 4u);
  EXPECT_TRUE(a.ttlout.empty());
  for (std::size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(a.signal.value[i], b.signal.value[i]);
    EXPECT_EQ(a.signal.flags[i], b.signal.flags[i]);
  }
  EXPECT_EQ(a.signal.flags[1], kSignalTrackingLost);
  EXPECT_EQ(a.signal.flags[2], kSignalIrregular);
  ASSERT_EQ(a.xray_windows.size(), 1u);
  EXPECT_EQ(a.xray_windows[0].first_sample, 1u);
  EXPECT_EQ(a.xray_windows[0].last_sample, 2u);
  ASSERT_EQ(a.marks.size(), 2u);
  EXPECT_EQ(a.marks[1].kind, 'P');
  EXPECT_EQ(a.marks[1].sample, 2u);
}

TEST(Rpm, RejectsBadInputNamingTheField) {
  auto expect_field = [](const std::string& text, const std::string& field_part) {
    try {
      parse_vxp(text, "bad.vxp");
      FAIL() << "accepted: " << field_part;
    } catch (const InputError& e) {
      EXPECT_EQ(e.file(), "bad.vxp");
      EXPECT_NE(e.field().find(field_part), std::string::npos) << e.what();
    }
  };
  expect_field(vxp15("0.1,0,abc,0,1,\n"), "timestamp");
  expect_field(vxp15("0.1,0,0,0,1,\n0.1,0,0,0,1,\n"), "timestamp");   // duplicate time
  expect_field(vxp15("0.1,0,40,0,1,\n0.1,0,0,0,1,\n"), "timestamp");  // decreasing
  expect_field(vxp15("nan,0,0,0,1,\n"), "amplitude");
  expect_field(vxp15("0.1,0,0,0,1\n"), "line 11");
  expect_field(vxp15("0.1,0,0,0,1,Q\n"), "mark");
  expect_field(vxp15(""), "[Data]");
  expect_field("hello\n", "line 1");
  expect_field("[Header]\nVersion=2.0\n[Data]\n", "Version");
}

TEST(Rpm, Dat14) {
  std::string txt = "CRC=1234\nVERSION = 1.4\n0.5\n#TRUE#\n30 70\nx\nx\nx\nx\nx\n";
  txt += "0.1 0.0 0 0 0 1 0\n0.2 0.5 40 0 1 0 1\n0.3 1.0 80 -1 2 0 1\n0.4 1.5 120 0 3 1 0\n";
  const RpmTrace t = parse_dat(txt, "a.dat");
  EXPECT_EQ(t.format, "DAT");
  EXPECT_TRUE(t.phase_gating);
  EXPECT_EQ(t.gate_window, "30 70");
  ASSERT_EQ(t.signal.size(), 4u);
  EXPECT_EQ(t.signal.flags[2], kSignalTrackingLost);
  ASSERT_EQ(t.xray_windows.size(), 1u);
  EXPECT_NEAR(t.xray_windows[0].start_s, 0.04, 1e-12);
  EXPECT_THROW(parse_dat("CRC=1\nVERSION = 1.7\n\n\n\n\n\n\n\n\n", "v.dat"), InputError);
  EXPECT_THROW(parse_dat(txt + "0.5 x 160 0 4 1 0\n", "t.dat"), InputError);
}

TEST(Rpm, SyncThroughXrayWindowAndCoverage) {
  CT4D_REQUIRE_REAL_DATA();
  const RpmTrace t = read_rpm(kSiro);
  std::vector<double> views;
  for (int k = 0; k < 100; ++k) views.push_back(k * 1.0);
  const TraceSync s = sync_trace(t, views);
  EXPECT_EQ(s.method, "xray-window");
  EXPECT_NEAR(s.view_trace_time_s[0], 227.774, 1e-9);
  EXPECT_NEAR(s.view_trace_time_s[99], 326.774, 1e-9);
  views.push_back(200.0);  // past the end of the trace
  try {
    sync_trace(t, views);
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(e.field().find("coverage"), std::string::npos);
  }
  const TraceSync o = sync_trace(t, {0.0, 1.0}, 190.0);
  EXPECT_EQ(o.method, "offset");
  EXPECT_NEAR(o.view_trace_time_s[1], 191.0, 1e-12);
}
