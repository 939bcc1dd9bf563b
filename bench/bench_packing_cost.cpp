// Accuracy cost of the two ways to put more than one value into a GPU texel that the
// packed-view kernel does not take (CPU, 2 cores are enough):
// - angle irregularity: the float2 kernel backprojects views k and k + P/2 from one
//   detector coordinate, which is exact only when they are half a turn apart. A scan
//   whose angles are not (a real Varian scan: frames come on time, not on angle) could
//   be packed by treating each view's partner as if it sat exactly opposite. Here the
//   partners are off by up to J/2 of the angle step, and the image of the snapped
//   angles is compared with the image of the true ones.
// - half precision: half2/half4 texels store the filtered projections as 16-bit floats.
//   Here the filtered stack is rounded to half precision before the backprojection.
// Both against the voxelised phantom too. Prints time beside error.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>

#include "bench_common.hpp"

using namespace ct4d;
using namespace ct4d::recon;

namespace {

constexpr double kWater = 0.0195;  // mu of the body's water, per mm

/// Rounds to the nearest IEEE half-precision value (ties to even), subnormals included;
/// beyond the largest half it gives infinity.
float to_half(float x) {
  if (x == 0.f || !std::isfinite(x)) return x;
  const double a = std::fabs(static_cast<double>(x));
  if (a >= 65520.0) return std::copysign(INFINITY, x);
  int e = 0;
  std::frexp(a, &e);                     // a = m 2^e, m in [0.5, 1)
  const int q = std::max(e - 11, -24);   // 11 significant bits; subnormal spacing 2^-24
  const double r = std::nearbyint(std::ldexp(a, -q));
  return static_cast<float>(std::copysign(std::ldexp(r, q), x));
}

double seconds_since(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

/// RMSE in HU against the truth inside the body's central part (r < 100 mm, |z| < 50 mm).
double rmse_hu(const Volume& v, const Volume& truth) {
  double s = 0;
  std::size_t n = 0;
  for (std::int64_t k = 0; k < v.size[2]; ++k)
    for (std::int64_t j = 0; j < v.size[1]; ++j)
      for (std::int64_t i = 0; i < v.size[0]; ++i) {
        const Vec3 p = v.world(double(i), double(j), double(k));
        if (std::hypot(p[0], p[1]) > 100 || std::fabs(p[2]) > 50) continue;
        const std::size_t q = v.index(i, j, k);
        const double d = (double(v.data[q]) - truth.data[q]) / kWater * 1000;
        s += d * d;
        ++n;
      }
  return std::sqrt(s / double(n));
}

/// Largest |a - b| in HU over the volume.
double max_hu(const FloatBuffer& a, const FloatBuffer& b) {
  double m = 0;
  for (std::size_t q = 0; q < a.size(); ++q) m = std::max(m, std::fabs(double(a[q]) - b[q]));
  return m / kWater * 1000;
}

}  // namespace

int main(int argc, char** argv) {
  const int views = argc > 1 ? std::atoi(argv[1]) : 360;
  if (views < 4 || views % 2) {
    std::fprintf(stderr, "bench_packing_cost: view count (argument 1) must be an even number >= 4, got '%s'\n", argc > 1 ? argv[1] : "");
    return 2;
  }
  const auto ph = bench::body();
  Volume truth = Volume::centred(128, 128, 64, {2, 2, 2});
  phantom::voxelise(ph, truth, 3);
  FdkOptions o;
  o.device = Device::Cpu;
  const double step = 2 * kPi / views;
  std::printf("case: %d views of 256 x 192 (1.552 mm), full turn, SID 1000, SDD 1500; volume 128 x 128 x 64 at 2 mm; "
              "RMSE in HU inside r < 100 mm, |z| < 50 mm\n",
              views);

  // Angle irregularity. Views k < P/2 on the regular grid; view k + P/2 off its exact
  // opposite by d_k, uniform in [-J step / 2, J step / 2] (J = 1: pairing each view with
  // the nearest opposite one of a scan whose angles fall anywhere).
  std::printf("\nangle irregularity (partner views snapped to the exact opposite angle):\n");
  std::printf("| J | largest offset | offset at 250 mm | rel. L2 snapped vs true angles | largest difference | RMSE true angles | RMSE snapped | time per FDK |\n");
  std::printf("|---|---|---|---|---|---|---|---|\n");
  std::mt19937 rng(7);
  for (double J : {0.0, 0.1, 0.25, 0.5, 1.0}) {
    ProjectionStack s = bench::scan(views, 256, 192, 1.552);
    std::uniform_real_distribution<double> u(-0.5 * J * step, 0.5 * J * step);
    double worst = 0;
    for (int k = views / 2; k < views; ++k) {
      const double d = u(rng);
      worst = std::max(worst, std::fabs(d));
      s.geometry.views[k].gantry_angle_rad = s.geometry.views[k - views / 2].gantry_angle_rad + kPi + d;
    }
    phantom::project(ph, s);
    Volume a = truth, b = truth;
    auto t0 = std::chrono::steady_clock::now();
    fdk(s, a, o);
    const double ta = seconds_since(t0);
    ProjectionStack snapped = s;
    for (int k = views / 2; k < views; ++k)
      snapped.geometry.views[k].gantry_angle_rad = s.geometry.views[k - views / 2].gantry_angle_rad + kPi;
    fdk(snapped, b, o);
    std::printf("| %.2f | %.3f deg | %.2f mm | %.2e | %.0f HU | %.1f | %.1f | %.2f s |\n", J, worst * 180 / kPi, worst * 250,
                bench::rel_l2(b.data, a.data), max_hu(b.data, a.data), rmse_hu(a, truth), rmse_hu(b, truth), ta);
  }

  // Half precision: the filtered stack rounded to 16-bit floats before backprojection,
  // as stored (the filter's own scale) and scaled so that its largest value is 1.
  {
    ProjectionStack s = bench::scan(views, 256, 192, 1.552);
    phantom::project(ph, s);
    auto t0 = std::chrono::steady_clock::now();
    const ProjectionStack f = fdk_weight_and_filter(s, o);
    const double tf = seconds_since(t0);
    Volume a = truth;
    t0 = std::chrono::steady_clock::now();
    fdk_backproject(f, a, o);
    const double tb = seconds_since(t0);
    float big = 0;
    for (float v : f.data) big = std::max(big, std::fabs(v));
    std::printf("\nhalf precision (filtered views rounded to IEEE half; largest |filtered value| %.3g; filter %.2f s, "
                "backprojection %.2f s):\n",
                big, tf, tb);
    std::printf("| scale before rounding | rel. L2 against float | largest difference | RMSE float | RMSE half |\n|---|---|---|---|---|\n");
    for (const double scale : {1.0, 1.0 / big}) {
      ProjectionStack h = f;
      for (float& v : h.data) v = static_cast<float>(to_half(static_cast<float>(v * scale)) / scale);
      Volume b = truth;
      fdk_backproject(h, b, o);
      std::printf("| %.3g | %.2e | %.1f HU | %.1f | %.1f |\n", scale, bench::rel_l2(b.data, a.data), max_hu(b.data, a.data),
                  rmse_hu(a, truth), rmse_hu(b, truth));
    }
  }
  return 0;
}
