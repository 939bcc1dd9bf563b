// Writes one FDK case for the comparison with RTK (rtk_compare.py): projections,
// geometry XML, our CPU FDK and the voxelised truth, as raw float32 with a text header.
// Usage: ct4d_recon_rtk_dump OUTDIR full|half|short
#include <cstdio>
#include <fstream>
#include <string>

#include "ct4d/core/errors.hpp"
#include "recon_test_util.hpp"

using namespace ct4d;
using namespace ct4d::recon;
using namespace ct4d::recon::test;

namespace {
void write_raw(const std::string& path, const FloatBuffer& v) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(float)));
  if (!f) throw Error("cannot write " + path);
}
}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: %s OUTDIR full|half|short\n", argv[0]);
    return 2;
  }
  const std::string dir = argv[1], which = argv[2];
  ProjectionStack p = which == "half"    ? make_scan(120, 360, 64, 96, 1.0, 24.0)
                      : which == "short" ? make_scan(81, 200, 112, 96, 1.0, 0.0, 0.0, false)
                                         : make_scan(120, 360, 112, 96, 1.0);
  const auto ph = make_phantom();
  phantom::project(ph, p);
  Volume v = make_grid();
  FdkOptions o;
  o.device = Device::Cpu;
  fdk(p, v, o);
  const Volume t = truth(ph, v);
  write_raw(dir + "/proj.raw", p.data);
  write_raw(dir + "/ours.raw", v.data);
  write_raw(dir + "/truth.raw", t.data);
  write_rtk_geometry(dir + "/geometry.xml", p.geometry.views);
  std::ofstream info(dir + "/info.txt");
  const auto& d = p.geometry.detector;
  info << d.nu << ' ' << d.nv << ' ' << p.count() << ' ' << d.spacing_u_mm << ' ' << d.spacing_v_mm << ' ' << d.origin_u_mm << ' '
       << d.origin_v_mm << '\n'
       << v.size[0] << ' ' << v.spacing_mm[0] << ' ' << v.origin_mm[0] << '\n';
  return 0;
}
