// The compute of a whole 10-phase run on one device (or one worker per GPU): a 680-view acquisition of the
// breathing thorax phantom (4 s cycles over 60 s, every view at its own breathing
// state), the full-scan FDK (the motion-blurred prior), then for each of the ten phase
// bins (clustered, irregular angles) its FDK and its restore from the prior, each phase
// against its truth. What `ct4d run` computes between ingest and export; those two and
// the sorting run on the host (their CPU figures are in bench/RESULTS.md).
//   bench_phases [cpu|cuda] [nx ny nz] [views] [nu nv] [mc] [workers=N]
// `workers=N` runs the phases on N threads, one CUDA device each; `mc` adds restore.prior mc-fdk's second round: the motion-compensated FDK of all views
// through the first restores' fields, every phase restored again from it.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <thread>
#include <vector>

#include "ct4d/core/parallel.hpp"
#include "bench_common.hpp"
#include "ct4d/phantom/model.hpp"
#include "ct4d/recon.hpp"
#include "ct4d/restore.hpp"

using namespace ct4d;

namespace {

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

using bench::ncc;

}  // namespace

int main(int argc, char** argv) {
  const std::string dev = argc > 1 ? argv[1] : "cuda";
  const int nx = argc > 4 ? std::atoi(argv[2]) : 512, ny = argc > 4 ? std::atoi(argv[3]) : 512, nz = argc > 4 ? std::atoi(argv[4]) : 200;
  const int nviews = argc > 5 ? std::atoi(argv[5]) : 680;
  const int nu = argc > 7 ? std::atoi(argv[6]) : 512, nv = argc > 7 ? std::atoi(argv[7]) : 384;
  if (nx < 8 || ny < 8 || nz < 8 || nviews < 40 || nu < 8 || nv < 8) {
    std::fprintf(stderr, "usage: bench_phases [cpu|cuda] [nx ny nz] [views] [nu nv]\n");
    return 2;
  }
  const Device device = dev == "cpu" ? Device::Cpu : Device::Cuda;
  constexpr int kBins = 10;
  const double fov_mm = 500.0, pixel = 0.776 * 512.0 / nu;
  const double sxy = fov_mm / 2.0 / nx, sz = std::min(sxy, 200.0 / nz);
  const Volume grid = Volume::centred(nx, ny, nz, {sxy, sxy, sz});
  std::printf("10-phase run on %s: grid %dx%dx%d at %.2fx%.2fx%.2f mm, %d views of %dx%d at %.3f mm\n", dev.c_str(), nx, ny, nz,
              sxy, sxy, sz, nviews, nu, nv, pixel);

  // The acquisition: view k at t = 60 k / views s, breathing phase frac(t / 4 s),
  // amplitude s = (1 - cos(2 pi phase)) / 2 (0 at end exhale, 1 at end inhale).
  phantom::Thorax thorax;
  ProjectionStack all;
  all.geometry.detector = DetectorGrid::centred(nu, nv, pixel, pixel);
  std::vector<phantom::BreathingState> states(static_cast<std::size_t>(nviews));
  std::vector<int> bin(static_cast<std::size_t>(nviews));
  for (int k = 0; k < nviews; ++k) {
    const double t = 60.0 * k / nviews, ph = std::fmod(t / 4.0, 1.0);
    ViewGeometry g;
    g.gantry_angle_rad = 2 * kPi * k / nviews;
    all.geometry.views.push_back(g);
    states[static_cast<std::size_t>(k)].s = 0.5 * (1 - std::cos(2 * kPi * ph));
    states[static_cast<std::size_t>(k)].phase = ph;
    bin[static_cast<std::size_t>(k)] = std::min(kBins - 1, static_cast<int>(ph * kBins));
  }
  all.allocate();
  double t = now();
  phantom::project_4d(thorax, states, all);
  std::printf("phantom: %d views projected in %.1f s (host)\n", nviews, now() - t);

  recon::FdkOptions fo;
  fo.device = device;
  Volume prior = grid;
  t = now();
  recon::fdk(all, prior, fo);
  const double t_prior = now() - t;
  std::printf("full-scan FDK (the prior): %.2f s\n", t_prior);

  // The phases, on `workers` threads (workers=N among the arguments): worker w takes the
  // phases b = w, w + N, ... on CUDA device w (one worker per GPU, as `ct4d run
  // --devices` does) or its share of the CPU. The truth and the scores come after the
  // timed part.
  int workers = 1;
  bool mc_round = false;
  for (int a = 8; a < argc; ++a) {
    const std::string arg = argv[a];
    if (arg == "mc") mc_round = true;
    if (arg.rfind("workers=", 0) == 0) workers = std::max(1, std::atoi(arg.c_str() + 8));
  }
  struct Phase {
    std::vector<std::int64_t> idx;
    double mean_s = 0, tf = 0, tr = 0;
    Volume fdk;
    restore::RestoreResult r;
    double ncc = 0;  ///< the restore's, inside the body against the phase's truth
  };
  std::vector<Phase> phases(kBins);
  for (int b = 0; b < kBins; ++b) {
    Phase& P = phases[static_cast<std::size_t>(b)];
    for (int k = 0; k < nviews; ++k)
      if (bin[static_cast<std::size_t>(k)] == b) P.idx.push_back(k), P.mean_s += states[static_cast<std::size_t>(k)].s;
    if (!P.idx.empty()) P.mean_s /= double(P.idx.size());
  }
  auto work = [&](int w) {
    recon::FdkOptions wo = fo;
    restore::RestoreOptions ro;
    ro.device = device;
    if (device == Device::Cuda) wo.device_index = ro.device_index = w;
    for (int b = w; b < kBins; b += workers) {
      Phase& P = phases[static_cast<std::size_t>(b)];
      if (P.idx.size() < 2) continue;
      const ProjectionStack y = all.subset(P.idx);
      P.fdk = grid;
      double t0 = now();
      recon::fdk(y, P.fdk, wo);
      P.tf = now() - t0;
      t0 = now();
      P.r = restore::restore(prior, y, ro);
      P.tr = now() - t0;
    }
  };
  t = now();
  if (workers == 1) {
    work(0);
  } else {
    std::vector<std::thread> pool;
    for (int w = 0; w < workers; ++w) pool.emplace_back(work, w);
    for (auto& th : pool) th.join();
  }
  const double t_phases = now() - t;

  // The truth of a phase (the thorax at its views' mean state) and the body inside it.
  auto truth_of = [&](double mean_s, std::vector<std::size_t>& body) {
    phantom::BreathingState st;
    st.s = mean_s;
    Volume truth = grid;
    phantom::voxelise(thorax.at(st), truth, 1);
    body.clear();
    for (std::size_t q = 0; q < truth.voxel_count(); ++q)
      if (truth.data[q] > 0.5 * phantom::kMuWaterPerMm) body.push_back(q);
    return truth;
  };
  std::printf("| phase | views | FDK s | restore s | iterations | stop | NCC FDK | NCC prior | NCC restored |\n|---|---|---|---|---|---|---|---|---|\n");
  double t_fdk = 0, t_rest = 0;
  for (int b = 0; b < kBins; ++b) {
    Phase& P = phases[static_cast<std::size_t>(b)];
    if (P.idx.size() < 2) {
      std::printf("| %d | %zu | | | | too few views | | | |\n", b, P.idx.size());
      continue;
    }
    const restore::RestoreResult& r = P.r;
    t_fdk += P.tf, t_rest += P.tr;
    std::vector<std::size_t> body;
    const Volume truth = truth_of(P.mean_s, body);
    P.ncc = ncc(r.volume.data, truth.data, body);
    std::printf("| %d | %zu | %.2f | %.2f | %d | %s | %.4f | %.4f | %.4f |\n", b, P.idx.size(), P.tf, P.tr, r.summary.iterations,
                restore::to_string(r.summary.termination).c_str(), ncc(P.fdk.data, truth.data, body), ncc(prior.data, truth.data, body),
                P.ncc);
    std::fflush(stdout);
  }
  if (workers == 1)
    std::printf("compute of the run: prior FDK %.2f s + phase FDKs %.2f s + restores %.2f s = %.2f s\n", t_prior, t_fdk, t_rest,
                t_prior + t_fdk + t_rest);
  else
    std::printf("compute of the run on %d workers (%s): prior FDK %.2f s + the ten phases %.2f s (FDKs %.2f s and restores %.2f s "
                "summed over the workers) = %.2f s\n",
                workers, device == Device::Cuda ? "one GPU each" : "CPU", t_prior, t_phases, t_fdk, t_rest, t_prior + t_phases);
  if (mc_round) {
    // restore.prior mc-fdk: the motion-compensated FDK of all views through the inverses
    // of the ten fields (CPU), then every phase restored again from it; a phase keeps the
    // restore that fits its views better.
    t = now();
    std::vector<std::vector<float>> inv(kBins);
    std::vector<const std::vector<float>*> fp;
    for (int b = 0; b < kBins; ++b) {
      const std::vector<float>& field = phases[static_cast<std::size_t>(b)].r.displacement;
      if (!field.empty()) inv[static_cast<std::size_t>(b)] = restore::invert_field(grid, field);
      fp.push_back(inv[static_cast<std::size_t>(b)].empty() ? nullptr : &inv[static_cast<std::size_t>(b)]);
    }
    const double t_inv = now() - t;
    Volume mc = grid;
    t = now();
    recon::fdk_motion_compensated(all, mc, fo, bin, fp);
    std::printf("\nmotion-compensated prior: fields inverted in %.2f s, MC-FDK of %d views in %.2f s (host, %d threads)\n", t_inv,
                nviews, now() - t, cpu_threads());
    std::printf("| phase | restore s | NCC first | NCC second | data first | data second | kept |\n|---|---|---|---|---|---|---|\n");
    for (int b = 0; b < kBins; ++b) {
      const Phase& P = phases[static_cast<std::size_t>(b)];
      if (P.r.displacement.empty()) continue;
      const ProjectionStack y = all.subset(P.idx);
      restore::RestoreOptions ro;
      ro.device = device;
      t = now();
      const restore::RestoreResult r = restore::restore(mc, y, ro);
      const double tr = now() - t;
      std::vector<std::size_t> body;
      const Volume truth = truth_of(P.mean_s, body);
      const double first_data = P.r.summary.final_data;
      std::printf("| %d | %.2f | %.4f | %.4f | %.4g | %.4g | %s |\n", b, tr, P.ncc, ncc(r.volume.data, truth.data, body), first_data,
                  r.summary.final_data, r.summary.final_data < first_data ? "second" : "first");
      std::fflush(stdout);
    }
  }
  return 0;
}
