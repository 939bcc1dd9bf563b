// The CUDA backend's entry points in a build without CUDA.
#include "ct4d/core/errors.hpp"
#include "cuda_backend.hpp"

namespace ct4d::recon::cuda {

namespace {
[[noreturn]] void none() { throw DeviceError("recon: this build has no CUDA backend"); }
}  // namespace

void release_cache() {}
void fdk(const ProjectionStack&, const detail::FdkPrep*, Volume&, const FdkOptions&, ReconSummary&) { none(); }
void forward(int, const Volume&, ProjectionStack&, double, bool, std::uint64_t, ReconSummary&) { none(); }
void back(int, const ProjectionStack&, Volume&, double, std::uint64_t, ReconSummary&) { none(); }
DeviceTimings forward_bench(const Volume&, ProjectionStack&, double, bool, int) { none(); }
double back_bench(const ProjectionStack&, Volume&, double, int) { none(); }
Tuning& tuning() {
  static Tuning t;
  return t;
}

}  // namespace ct4d::recon::cuda

#include "ct4d/recon_device.hpp"

namespace ct4d::recon {

struct DeviceProjector::Impl {};
DeviceProjector::DeviceProjector(const ScanGeometry&, const Volume&, double, int, bool) {
  throw DeviceError("recon: this build has no CUDA backend (DeviceProjector)");
}
DeviceProjector::~DeviceProjector() = default;
void DeviceProjector::forward(const float*, float*, void*) const {}
void DeviceProjector::forward_residual(const float*, const float*, const float*, float*, void*) const {}
void DeviceProjector::back(const float*, float*, void*) const {}
std::size_t DeviceProjector::voxels() const { return 0; }
std::size_t DeviceProjector::pixels() const { return 0; }
int DeviceProjector::device() const { return 0; }

}  // namespace ct4d::recon
