// Export speed: 10 phases of 512x512x200 written as DICOM CT series (write_phase_series,
// one study, staged and renamed, every file fsynced), then optionally sent by C-STORE to
// a node through the outbox. Prints the time of each step and the machine. Usage:
//   export_bench --out DIR [--phases 10] [--nx 512] [--nz 200] [--node AET@HOST:PORT] [--associations N]
// bench/export_bench.sh starts a loopback Orthanc and runs it.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include "ct4d/export.hpp"

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

std::string cpu_name() {
  std::ifstream f("/proc/cpuinfo");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
  return "unknown CPU";
}

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

}  // namespace

int main(int argc, char** argv) {
  std::string out, node;
  int phases = 10, nx = 512, nz = 200, associations = 1;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i], v = argv[i + 1];
    if (k == "--out") out = v;
    else if (k == "--node") node = v;
    else if (k == "--phases") phases = std::stoi(v);
    else if (k == "--nx") nx = std::stoi(v);
    else if (k == "--nz") nz = std::stoi(v);
    else if (k == "--associations") associations = std::stoi(v);
    else {
      std::fprintf(stderr, "unknown option %s\n", k.c_str());
      return 2;
    }
  }
  if (out.empty() || fs::exists(out)) {
    std::fprintf(stderr, "usage: export_bench --out NEW_DIR [--phases 10] [--nx 512] [--nz 200] [--node AET@HOST:PORT]\n");
    return 2;
  }
  using namespace ct4d;
  // A thorax-like HU volume: body of water, two lungs, a bone, air outside; every phase
  // its own volume shifted by the phase so no two series are equal.
  std::vector<Volume> vols;
  for (int p = 0; p < phases; ++p) {
    Volume v = Volume::centred(nx, nx, nz, {0.9, 0.9, 1.5});
    for (int k = 0; k < nz; ++k)
      for (int j = 0; j < nx; ++j)
        for (int i = 0; i < nx; ++i) {
          const double x = (i - nx / 2.0) / (nx / 2.0), y = (j - nx / 2.0) / (nx / 2.0);
          const double dz = 0.02 * std::sin(6.283 * p / phases);
          float hu = -1000;
          if (x * x / 0.8 + y * y / 0.5 < 1) hu = 30;
          if ((x - 0.4) * (x - 0.4) / 0.06 + (y + dz) * (y + dz) / 0.12 < 1) hu = -800;
          if ((x + 0.4) * (x + 0.4) / 0.06 + (y + dz) * (y + dz) / 0.12 < 1) hu = -800;
          if (x * x + (y - 0.5) * (y - 0.5) < 0.004) hu = 900;
          v.at(i, j, k) = hu + static_cast<float>((i * 7 + j * 3 + k) % 11);
        }
    vols.push_back(std::move(v));
  }
  std::vector<exporter::PhaseSeries> ps;
  for (int p = 0; p < phases; ++p) ps.push_back({&vols[static_cast<std::size_t>(p)], p, "CT " + std::to_string(100 * p / phases) + "%", ""});
  exporter::CtSeriesOptions o;
  o.study_instance_uid = exporter::new_uid();
  o.frame_of_reference_uid = exporter::new_uid();
  o.series_number = 1;
  std::printf("export_bench: %d phases of %dx%dx%d on %s, %u hardware threads\n", phases, nx, nx, nz, cpu_name().c_str(),
              std::thread::hardware_concurrency());
  const auto t0 = Clock::now();
  const auto series = exporter::write_phase_series(ps, out, o);
  const double tw = seconds_since(t0);
  std::uintmax_t bytes = 0;
  std::size_t files = 0;
  for (const auto& s : series)
    for (const auto& f : s.files) {
      bytes += fs::file_size(f);
      ++files;
    }
  std::printf("  write: %zu files, %.0f MB in %.2f s (%.0f MB/s)\n", files, bytes / 1e6, tw, bytes / 1e6 / tw);
  if (node.empty()) return 0;
  const auto nodes = exporter::parse_nodes("bench=" + node);
  exporter::Outbox box((fs::path(out) / "outbox").string());
  const auto t1 = Clock::now();
  std::vector<std::string> jobs;
  for (const auto& s : series) jobs.push_back(box.enqueue(nodes[0], s.files, "bench", out).id);
  const double tq = seconds_since(t1);
  const auto t2 = Clock::now();
  exporter::SendOptions so;
  so.associations = associations;
  const auto r = box.deliver(so, jobs);
  const double ts = seconds_since(t2);
  std::printf("  queue: %.2f s; send to %s on %d associations: %zu series delivered, %zu queued in %.2f s (%.0f MB/s)\n",
              tq, node.c_str(), associations, r.delivered.size(), r.queued.size(), ts, bytes / 1e6 / ts);
  for (const auto& q : r.queued) std::printf("  NOT delivered: %s\n", q.last_error.c_str());
  return r.queued.empty() ? 0 : 1;
}
