// Benchmark of the restore (speed beside error), on the path clinical data takes: a
// sorted phase bin (every tenth of each breath of a 680-view turn: clustered, irregular
// angles), the exact projector pair, the thorax phantom at end exhale as the prior and at
// end inhale as the phase. Prints the time of one cost and one gradient evaluation by
// part (with the bytes each part moves against the card's memory bandwidth), one NLCG
// iteration with its line search, then a whole restore of the phase with its error
// against the truth beside the prior's.
//   bench_restore [cpu|cuda] [nx ny nz] [views of the full turn] [nu nv] [reps] [sweep]
// `sweep` adds the time against error of the restore with one setting changed at a time
// (levels, control spacing, iterations, active control points, views, a darker prior).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <utility>
#include <vector>

#if defined(CT4D_BENCH_CUDA)
#include <cuda_runtime.h>
#endif

#include "bench_common.hpp"
#include "ct4d/phantom/model.hpp"
#include "ct4d/restore.hpp"
#include "engine.hpp"

using namespace ct4d;
using namespace ct4d::restore;

namespace {

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

using bench::ncc;

/// The wall seconds of `reps` cost evaluations and of `reps` gradient evaluations of slot
/// 0, alternating (each gradient at the state of the cost before it).
std::pair<double, double> time_evaluations(detail::Engine& e, int reps) {
  double wc = 0, wg = 0;
  for (int r = 0; r < reps; ++r) {
    double a = now();
    e.cost(0, true, true);
    wc += now() - a;
    a = now();
    e.gradient(detail::Weights{1, 1e-3, 1}, 1);
    wg += now() - a;
  }
  return {wc, wg};
}
double rmse_hu(const FloatBuffer& a, const FloatBuffer& b, const std::vector<std::size_t>& idx) {
  double s = 0;
  for (auto i : idx) s += (double(a[i]) - b[i]) * (double(a[i]) - b[i]);
  return 1000.0 * std::sqrt(s / double(idx.size())) / phantom::kMuWaterPerMm;
}

}  // namespace

int main(int argc, char** argv) {
  const std::string dev = argc > 1 ? argv[1] : "cuda";
  const int nx = argc > 4 ? std::atoi(argv[2]) : 256, ny = argc > 4 ? std::atoi(argv[3]) : 256, nz = argc > 4 ? std::atoi(argv[4]) : 256;
  const int full_views = argc > 5 ? std::atoi(argv[5]) : 680;
  const int nu = argc > 7 ? std::atoi(argv[6]) : 512, nv = argc > 7 ? std::atoi(argv[7]) : 384;
  const int reps = argc > 8 ? std::atoi(argv[8]) : 5;
  const bool sweep = argc > 9 && std::strcmp(argv[9], "sweep") == 0;
  const Device device = dev == "cpu" ? Device::Cpu : Device::Cuda;
  if (nx < 8 || ny < 8 || nz < 8 || full_views < 20 || nu < 8 || nv < 8 || reps < 1) {
    std::fprintf(stderr, "usage: bench_restore [cpu|cuda] [nx ny nz] [views] [nu nv] [reps]\n");
    return 2;
  }
  double bandwidth = 0;
  std::string card = "CPU (" + std::to_string(cpu_threads()) + " threads)";
#if defined(CT4D_BENCH_CUDA)
  if (device == Device::Cuda) {
    cudaDeviceProp prop{};
    if (cudaGetDeviceProperties(&prop, 0) != cudaSuccess) {
      std::printf("no CUDA device\n");
      return 1;
    }
    int mem_khz = 0, bus = 0;
    cudaDeviceGetAttribute(&mem_khz, cudaDevAttrMemoryClockRate, 0);
    cudaDeviceGetAttribute(&bus, cudaDevAttrGlobalMemoryBusWidth, 0);
    bandwidth = 2.0 * mem_khz * 1e3 * bus / 8.0;
    card = prop.name;
  }
#endif
  // The detector covers the grid's field with margin: 0.776 mm pixels at 512 across, scaled.
  const double fov_mm = 500.0, pixel = 0.776 * 512.0 / nu;
  const double sxy = fov_mm / 2.0 / nx * 1.0, sz = std::min(sxy * 1.0, 200.0 / nz * 1.0);
  Volume grid = Volume::centred(nx, ny, nz, {sxy, sxy, sz});
  std::printf("restore benchmark on %s: grid %dx%dx%d at %.2fx%.2fx%.2f mm\n", card.c_str(), nx, ny, nz, sxy, sxy, sz);

  // The phantom: prior at end exhale (s = 0), phase at end inhale (s = 1).
  phantom::Thorax thorax;
  phantom::BreathingState exhale, inhale;
  inhale.s = 1.0;
  double t = now();
  Volume prior = grid, truth = grid;
  phantom::voxelise(thorax.at(exhale), prior, 1);
  phantom::voxelise(thorax.at(inhale), truth, 1);
  // The phase bin: views whose breathing phase (4 s period over 60 s) is in the first
  // tenth of its cycle.
  using ct4d::kPi;
  ProjectionStack views;
  views.geometry.detector = DetectorGrid::centred(nu, nv, pixel, pixel);
  for (int k = 0; k < full_views; ++k) {
    const double time_s = 60.0 * k / full_views, phase = std::fmod(time_s / 4.0, 1.0);
    if (phase >= 0.1) continue;
    ViewGeometry g;
    g.gantry_angle_rad = 2 * kPi * k / full_views;
    views.geometry.views.push_back(g);
  }
  views.allocate();
  phantom::project(thorax.at(inhale), views);
  std::printf("phase bin: %lld of %d views (clustered angles) of %dx%d at %.3f mm; phantom %.1f s\n",
              static_cast<long long>(views.count()), full_views, nu, nv, pixel, now() - t);

  // One cost and one gradient evaluation at full resolution, 30 mm control spacing.
  detail::LevelProblem p;
  p.prior = prior;
  p.views = views;
  std::int64_t used = 0;
  p.weights = detail::data_weights(p.views, p.prior, &used);
  for (std::size_t i = 0; i < p.weights.size(); ++i)
    if (p.weights[i] == 0.f) p.views.data[i] = 0.f;
  std::array<int, 3> n{};
  for (int a = 0; a < 3; ++a) n[a] = detail::control_count(grid.size[a], grid.spacing_mm[a], 30.0);
  p.control = detail::make_control_grid(p.prior, 30.0, {0, 0, 0}, n);
  auto e = device == Device::Cuda ? detail::make_cuda_engine(p, 0) : detail::make_cpu_engine(p);
  e->zero(0);
  e->cost(0, true, true);
  e->gradient(detail::Weights{1, 1e-3, 1}, 1);  // warm up
  const detail::PartTimes t0 = e->times();
  double wall_cost = 0, wall_grad = 0;
  for (int r = 0; r < reps; ++r) {
    const double a = now();
    e->cost(0, true, true);
    wall_cost += now() - a;
  }
  const detail::PartTimes t1 = e->times();
  for (int r = 0; r < reps; ++r) {  // the gradient at the state of the last cost
    const double a = now();
    e->gradient(detail::Weights{1, 1e-3, 1}, 1);
    wall_grad += now() - a;
  }
  const detail::PartTimes t2 = e->times();
  const double N = double(grid.voxel_count()), M = double(views.data.size());
  auto line = [&](const char* what, double s, double bytes) {
    const double ms = s / reps * 1e3;
    if (bandwidth > 0)
      std::printf("  %-36s %8.2f ms  %7.2f GB moved  %6.0f GB/s = %3.0f%% of %.0f GB/s\n", what, ms, bytes * 1e-9,
                  bytes / (ms * 1e-3) * 1e-9, 100.0 * bytes / (ms * 1e-3) / bandwidth, bandwidth * 1e-9);
    else
      std::printf("  %-36s %8.2f ms  %7.2f GB moved\n", what, ms, bytes * 1e-9);
  };
  std::printf("parts, mean of %d evaluations (control grid %dx%dx%d, %lld rays used of %.0f):\n", reps, n[0], n[1], n[2],
              static_cast<long long>(used), M);
  // Bytes: what each part must read and write at least once (trilinear neighbours from cache).
  std::printf(" cost:\n");
  line("B-spline field, x and y stages", t1.bspline - t0.bspline, 0);
  line("z stage + warp (f out)", t1.warp - t0.warp, 4 * N * (1 + 1));
  line("forward projection (exact) + residual", t1.forward - t0.forward, 4 * (N + 3 * M));
  line("TV", t1.tv - t0.tv, 4 * N);
  std::printf(" gradient:\n");
  line("adjoint (exact back projection)", t2.adjoint - t1.adjoint, 4 * (2 * N + M));
  // On the card the combine (adjoint and TV gradient) runs in the chain rule's pass.
  line("TV gradient + combine", t2.tv - t1.tv, device == Device::Cuda ? 0 : 4 * N * 3);
  line(device == Device::Cuda ? "combine + chain rule (one pass)" : "chain rule (adj x prior'(x + D))", t2.warp - t1.warp,
       device == Device::Cuda ? 4 * N * (1 + 1 + 1 + 3) : 4 * N * (1 + 3 + 1 + 3));
  line("B-spline transpose", t2.bspline - t1.bspline, 4 * N * 3);
  std::printf("cost evaluation %.2f ms, gradient evaluation %.2f ms (wall, scalars back to the host)\n", wall_cost / reps * 1e3,
              wall_grad / reps * 1e3);
  std::printf("one NLCG iteration (gradient + line search of 1 / 2 trials): %.2f / %.2f ms\n", (wall_grad + wall_cost) / reps * 1e3,
              (wall_grad + 2 * wall_cost) / reps * 1e3);
  // The same at a displaced state, as the solver's iterations past the first see it: the
  // coefficients drawn in [-2, 2] mm (at 0 every sample sits on a grid plane, where the
  // chain rule takes the central difference: four cells a voxel instead of one).
  {
    std::vector<float> phi(e->size());
    std::uint32_t seed = 12345u;
    for (auto& c : phi) {
      seed = seed * 1664525u + 1013904223u;
      c = 4.f * (static_cast<float>(seed >> 8) / 16777216.f) - 2.f;
    }
    e->upload(0, phi);
    e->cost(0, true, true);
    e->gradient(detail::Weights{1, 1e-3, 1}, 1);
    const detail::PartTimes u0 = e->times();
    const auto [wc, wg] = time_evaluations(*e, reps);
    const detail::PartTimes u1 = e->times();
    std::printf("at displaced coefficients (within 2 mm): cost evaluation %.2f ms, gradient evaluation %.2f ms (warp + chain rule %.2f ms); "
                "one NLCG iteration (gradient + 1 / 2 trials): %.2f / %.2f ms\n", wc / reps * 1e3, wg / reps * 1e3,
                (u1.warp - u0.warp) / reps * 1e3, (wc + wg) / reps * 1e3, (2 * wc + wg) / reps * 1e3);
  }
  e.reset();

  // The image refinement's iteration at full resolution: its engine over the voxels.
  {
    detail::ImageProblem ip;
    ip.start = prior;
    ip.views = p.views;
    ip.weights = p.weights;
    auto ie = device == Device::Cuda ? detail::make_cuda_image_engine(ip, 0) : detail::make_cpu_image_engine(ip);
    const std::vector<float> x0(prior.data.begin(), prior.data.end());
    ie->upload(0, x0);
    ie->cost(0, true, true);
    ie->gradient(detail::Weights{1, 1e-3, 1}, 1);  // warm up
    const auto [wc, wg] = time_evaluations(*ie, reps);
    std::printf("image refinement: cost evaluation %.2f ms, gradient evaluation %.2f ms; one iteration (gradient + 1 / 2 trials): "
                "%.2f / %.2f ms\n", wc / reps * 1e3, wg / reps * 1e3, (wc + wg) / reps * 1e3, (2 * wc + wg) / reps * 1e3);
  }

  // The whole restore of the phase (default options), time beside error.
  RestoreOptions o;
  o.device = device;
  t = now();
  const RestoreResult r = restore::restore(prior, views, o);
  const double secs = now() - t;
  std::vector<std::size_t> body;
  for (std::size_t q = 0; q < truth.voxel_count(); ++q)
    if (truth.data[q] > 0.3 * phantom::kMuWaterPerMm || prior.data[q] > 0.3 * phantom::kMuWaterPerMm) body.push_back(q);
  std::printf("restore: %.2f s (%d iterations, %d cost and %d gradient evaluations, %s), levels:", secs, r.summary.iterations,
              r.summary.cost_evaluations, r.summary.gradient_evaluations, to_string(r.summary.termination).c_str());
  for (std::size_t l = 0; l < r.summary.level_iterations.size(); ++l)
    std::printf(" %g mm (image /%d, views /%d)/%d it", r.summary.levels[l].control_spacing_mm, r.summary.levels[l].image_downsample,
                r.summary.levels[l].detector_binning, r.summary.level_iterations[l]);
  if (o.refine_iterations > 0)
    std::printf(", image refinement %d it (%s, %.2f s)", r.summary.refine_iterations, to_string(r.summary.refine_termination).c_str(),
                r.summary.seconds_refine);
  std::printf("\n  inside the body: prior NCC %.4f RMSE %.1f HU; restored NCC %.4f RMSE %.1f HU; data %.4g -> %.4g\n",
              ncc(prior.data, truth.data, body), rmse_hu(prior.data, truth.data, body), ncc(r.volume.data, truth.data, body),
              rmse_hu(r.volume.data, truth.data, body), r.summary.initial_data, r.summary.final_data);
  const auto& m = r.summary;
  const double kernels = m.seconds_warp + m.seconds_forward + m.seconds_adjoint + m.seconds_bspline + m.seconds_tv;
  std::printf("  parts (s): setup %.2f, coarser levels' setup %.2f, result %.2f; kernels: warp %.2f forward %.2f adjoint %.2f "
              "bspline %.2f tv %.2f; the rest (solver on the host, copies, waits) %.2f\n",
              m.seconds_setup, m.seconds_levels, m.seconds_result, m.seconds_warp, m.seconds_forward, m.seconds_adjoint,
              m.seconds_bspline, m.seconds_tv, m.seconds_total - m.seconds_setup - m.seconds_levels - m.seconds_result - kernels);
  std::printf("  timeline (s from the start):");
  for (const auto& [what, t] : m.timeline) std::printf(" %s %.3f;", what.c_str(), t);
  std::printf("\n");
  // The same with the image refinement after the warp off (or on, against a default
  // without it), and with twice its iterations.
  for (const int alt : {o.refine_iterations > 0 ? 0 : 20, 2 * o.refine_iterations}) {
    if (alt == 0 && o.refine_iterations == 0) continue;
    RestoreOptions o2 = o;
    o2.refine_iterations = alt;
    t = now();
    const RestoreResult r2 = restore::restore(prior, views, o2);
    const double s2 = now() - t;
    std::printf("restore with refine_iterations %d: %.2f s (refinement %.2f s: %d iterations, %s; data %.4g -> %.4g); restored NCC %.4f "
                "RMSE %.1f HU\n", o2.refine_iterations, s2, r2.summary.seconds_refine, r2.summary.refine_iterations,
                to_string(r2.summary.refine_termination).c_str(), r2.summary.refine_initial_data, r2.summary.refine_final_data,
                ncc(r2.volume.data, truth.data, body), rmse_hu(r2.volume.data, truth.data, body));
  }
  if (!sweep) return 0;

  // Time against error: the default restore with one thing changed at a time.
  std::printf("\ntime against error (one setting changed from the default; NCC and RMSE inside the body):\n");
  std::printf("| variant | s | iterations | stop | NCC | RMSE HU | active / all coefficients (finest) |\n|---|---|---|---|---|---|---|\n");
  auto run = [&](const char* name, RestoreOptions v, const ProjectionStack& y, const Volume& pr) {
    v.device = device;
    const double a = now();
    const RestoreResult x = restore::restore(pr, y, v);
    const double sec = now() - a;
    const auto& q = x.summary;
    std::printf("| %s | %.2f | %d | %s | %.4f | %.1f | %d / %d |\n", name, sec, q.iterations, to_string(q.termination).c_str(),
                ncc(x.volume.data, truth.data, body), rmse_hu(x.volume.data, truth.data, body),
                q.level_active.empty() ? 0 : q.level_active.back(), q.level_coefficients.empty() ? 0 : q.level_coefficients.back());
    std::fflush(stdout);
  };
  auto with_levels = [](std::vector<double> h) {
    RestoreOptions v;
    v.levels.clear();
    for (double x : h) v.levels.push_back(Level{x, 0, 0});
    return v;
  };
  run("default: levels 60, 30, 15 mm, 40 iterations a level", RestoreOptions{}, views, prior);
  run("levels 60, 30 mm", with_levels({60, 30}), views, prior);
  run("levels 30, 15 mm", with_levels({30, 15}), views, prior);
  run("one level, 15 mm", with_levels({15}), views, prior);
  run("one level, 30 mm", with_levels({30}), views, prior);
  run("levels 60, 30, 15, 7.5 mm", with_levels({60, 30, 15, 7.5}), views, prior);
  for (int it : {10, 20, 80}) {
    RestoreOptions v;
    v.max_iterations = it;
    const std::string name = std::to_string(it) + " iterations a level";
    run(name.c_str(), v, views, prior);
  }
  {
    RestoreOptions v;
    v.active_threshold = 0.05;
    run("active control points (threshold 0.05)", v, views, prior);
  }
  for (int every : {2, 4, 8}) {
    ProjectionStack y;
    y.geometry.detector = views.geometry.detector;
    for (std::int64_t k = 0; k < views.count(); k += every) y.geometry.views.push_back(views.geometry.views[static_cast<std::size_t>(k)]);
    y.allocate();
    for (std::int64_t k = 0, q = 0; k < views.count(); k += every, ++q)
      std::copy(views.view(k), views.view(k) + views.nu() * views.nv(), y.view(q));
    const std::string name = std::to_string(y.count()) + " views (one in " + std::to_string(every) + " of the bin)";
    run(name.c_str(), RestoreOptions{}, y, prior);
  }
  {
    Volume dark = prior;
    for (auto& v : dark.data) v *= 0.9f;
    run("prior 10% too dark", RestoreOptions{}, views, dark);
  }
  return 0;
}
