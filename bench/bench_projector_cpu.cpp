// CPU benchmark of the projector pair (the restore's engine where no GPU answers):
// forward and back projection of 68 views of 256 x 192 (1.552 mm) through 128^3 at 2 mm,
// step one voxel. Prints the time of each beside its error: the adjoint mismatch
// <P x, y> / <x, P^T y> - 1 on random data and the forward projection of the voxelised
// phantom against its exact line integrals.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>

#include "bench_common.hpp"

using namespace ct4d;
using namespace ct4d::recon;

namespace {

double seconds() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

}  // namespace

int main(int argc, char** argv) {
  const int reps = argc > 1 ? std::atoi(argv[1]) : 3;
  const auto ph = bench::body();
  Volume x = Volume::centred(128, 128, 128, {2, 2, 2});
  phantom::voxelise(ph, x, 2);
  ProjectionStack exact = bench::scan(68, 256, 192, 1.552);
  phantom::project(ph, exact);

  ProjectorOptions o;
  o.device = Device::Cpu;
  const auto P = make_projector(o);
  ProjectionStack y = exact;
  Volume b = x;
  double tf = 1e30, tb = 1e30;
  for (int r = 0; r < reps; ++r) {
    double a = seconds();
    P->forward(x, y);
    tf = std::min(tf, seconds() - a);
    a = seconds();
    P->back(exact, b);
    tb = std::min(tb, seconds() - a);
  }
  const double err = bench::rel_l2(y.data, exact.data);
  // Adjointness on random data of the same sizes.
  std::mt19937 g(5);
  std::uniform_real_distribution<float> u(-1, 1);
  Volume xr = x;
  for (auto& v : xr.data) v = u(g);
  ProjectionStack yr = exact;
  for (auto& v : yr.data) v = u(g);
  ProjectionStack px = exact;
  P->forward(xr, px);
  Volume pty = x;
  P->back(yr, pty);
  double lhs = 0, rhs = 0;
  for (std::size_t q = 0; q < px.data.size(); ++q) lhs += double(px.data[q]) * yr.data[q];
  for (std::size_t q = 0; q < pty.data.size(); ++q) rhs += double(pty.data[q]) * xr.data[q];
  std::printf("CPU projector, %d threads, 68 views 256x192 through 128^3 (2 mm), step 1 voxel (best of %d):\n", cpu_threads(), reps);
  std::printf("  forward %.3f s, back %.3f s; forward of the voxelised phantom against exact line integrals %.4f relative L2; "
              "adjoint mismatch %.2e\n",
              tf, tb, err, lhs / rhs - 1);
  return 0;
}
