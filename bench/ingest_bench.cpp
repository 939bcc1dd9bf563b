// Ingest speed: P compressed HND views of 1024x768 (the real OBI projection, its
// angle and time patched per view) decoded, corrected, binned 2x2 and converted to line
// integrals. Prints decode MB/s and the whole ingest time. Usage:
//   ingest_bench [--views 680] [--binning 2] [--hnd FILE] [--keep DIR]
#include <chrono>
#include <ctime>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <string>
#include <thread>
#include <vector>

#include <unistd.h>

#include "ct4d/ingest.hpp"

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

double secs(Clock::time_point a) { return std::chrono::duration<double>(Clock::now() - a).count(); }

}  // namespace

int main(int argc, char** argv) {
  int views = 680, binning = 2;
  std::string hnd = std::string(CT4D_SHARED_DIR) + "/data/real/hnd/winkpoke_test_data_1.hnd";
  std::string keep;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--views") views = std::atoi(argv[i + 1]);
    else if (a == "--binning") binning = std::atoi(argv[i + 1]);
    else if (a == "--hnd") hnd = argv[i + 1];
    else if (a == "--keep") keep = argv[i + 1];
  }
  try {
    std::ifstream in(hnd, std::ios::binary);
    std::vector<char> base((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    if (base.size() < 1024) {
      std::fprintf(stderr, "cannot read %s\n", hnd.c_str());
      return 1;
    }
    const fs::path dir = keep.empty() ? fs::temp_directory_path() / ("ct4d_ingest_bench_" + std::to_string(::getpid())) : fs::path(keep);
    fs::create_directories(dir);
    std::vector<std::string> files;
    std::uint64_t bytes = 0;
    for (int k = 0; k < views; ++k) {
      std::vector<char> b = base;
      const double gantry = -90.0 + 360.0 * k / views + 90.0, angle = gantry - 90.0, t = 1.56e9 + k / 11.0;
      std::memcpy(b.data() + 168, &gantry, 8);
      std::memcpy(b.data() + 432, &angle, 8);
      std::memcpy(b.data() + 448, &t, 8);
      char name[32];
      std::snprintf(name, sizeof name, "Proj_%05d.hnd", k);
      const fs::path p = dir / name;
      std::ofstream(p, std::ios::binary).write(b.data(), static_cast<std::streamsize>(b.size()));
      files.push_back(p.string());
      bytes += b.size();
    }
    // Decode only (one thread, from memory).
    std::vector<std::uint8_t> mem(base.begin(), base.end());
    const int reps = 20;
    auto t0 = Clock::now();
    for (int r = 0; r < reps; ++r) {
      const auto px = ct4d::ingest::decode_hnd_pixels(mem.data(), mem.size(), 1024, 768, hnd);
      if (px[0] != 4877u) return 3;
    }
    const double dec = secs(t0) / reps;
    // The whole ingest (threads: all cores).
    ct4d::ingest::IngestOptions opt;
    opt.intensity.binning = binning;
    t0 = Clock::now();
    const std::clock_t c0 = std::clock();
    const auto res = ct4d::ingest::ingest_projections(files, opt);
    const double total = secs(t0);
    const double cpu = static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC;
    std::printf("ingest_bench: %s, %u hardware threads\n", cpu_name().c_str(), std::thread::hardware_concurrency());
    std::printf("  decode (1 thread, in memory): %.2f ms per view, %.0f MB/s compressed, %.0f MB/s decoded\n", dec * 1e3,
                mem.size() / dec / 1e6, 1024.0 * 768 * 4 / dec / 1e6);
    std::printf("  ingest %d views 1024x768 -> %lldx%lld (binning %d): %.2f s, %.1f views/s, %.0f MB/s of HND read\n", views,
                static_cast<long long>(res.stack.nu()), static_cast<long long>(res.stack.nv()), binning, total,
                views / total, bytes / total / 1e6);
    std::printf("  CPU time of the ingest (all threads): %.2f s (%.2f s of wall time on 2 otherwise idle cores)\n", cpu,
                cpu / 2);
    std::printf("  goal: 680 views binned to 512x384 in < 5 s on 2 cores: %s\n",
                (views == 680 && binning == 2) ? (total < 5 ? "met" : "NOT met") : "n/a (other settings)");
    if (keep.empty()) fs::remove_all(dir);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "ingest_bench: %s\n", e.what());
    return 1;
  }
}
