#include <gtest/gtest.h>

#include <atomic>

#include "ct4d/core.hpp"

using namespace ct4d;

TEST(Volume, CentredWorldAndIndexAgree) {
  Volume v = Volume::centred(10, 8, 6, {1.0, 2.0, 2.5}, {5, -3, 100});
  const Vec3 c = v.world(4.5, 3.5, 2.5);
  EXPECT_NEAR(c[0], 5, 1e-12);
  EXPECT_NEAR(c[1], -3, 1e-12);
  EXPECT_NEAR(c[2], 100, 1e-12);
  const Vec3 idx = v.continuous_index(v.world(1.25, 2, 3));
  EXPECT_NEAR(idx[0], 1.25, 1e-12);
  EXPECT_NEAR(idx[1], 2, 1e-12);
  EXPECT_NEAR(idx[2], 3, 1e-12);
  EXPECT_EQ(v.voxel_count(), 480u);
  EXPECT_NO_THROW(v.validate("v"));
  v.data.pop_back();
  EXPECT_THROW(v.validate("v"), InvalidArgument);
  EXPECT_THROW(Volume(0, 1, 1, {1, 1, 1}, {0, 0, 0}), InvalidArgument);
}

TEST(ProjectionStack, SubsetAndValidate) {
  ProjectionStack s;
  s.geometry.detector = DetectorGrid::centred(4, 3, 1, 1);
  s.geometry.views.resize(5);
  for (int p = 0; p < 5; ++p) s.geometry.views[p].gantry_angle_rad = p;
  s.allocate();
  for (int p = 0; p < 5; ++p) s.view(p)[0] = static_cast<float>(p);
  s.time_s = {0, 1, 2, 3, 4};
  const ProjectionStack t = s.subset({4, 1});
  ASSERT_EQ(t.count(), 2);
  EXPECT_EQ(t.view(0)[0], 4.f);
  EXPECT_EQ(t.view(1)[0], 1.f);
  EXPECT_DOUBLE_EQ(t.time_s[0], 4);
  EXPECT_NO_THROW(t.validate("t"));
  EXPECT_THROW(s.subset({7}), InvalidArgument);
  s.data.resize(3);
  EXPECT_THROW(s.validate("s"), InvalidArgument);
}

TEST(Parallel, CoversRangeOnceAndRethrows) {
  std::vector<std::atomic<int>> hits(1000);
  parallel_for(1000, [&](std::int64_t b, std::int64_t e) {
    for (auto i = b; i < e; ++i) hits[i]++;
  });
  for (auto& h : hits) EXPECT_EQ(h.load(), 1);
  EXPECT_THROW(parallel_for(10, [](std::int64_t, std::int64_t) { throw InvalidArgument("x"); }), InvalidArgument);
}

TEST(Signal, Validate) {
  BreathingSignal s;
  s.time_s = {0, 1, 2};
  s.value = {0, 1};
  EXPECT_THROW(s.validate("s"), InvalidArgument);
  s.value.push_back(3);
  EXPECT_NO_THROW(s.validate("s"));
  s.time_s[2] = 0.5;
  EXPECT_THROW(s.validate("s"), InvalidArgument);
}
