#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"
#include "cuda_backend.hpp"
#include "recon_internal.hpp"

namespace ct4d::recon {

namespace {

void prepare_volume(Volume& v, const char* what, bool zero = true) {
  for (int a = 0; a < 3; ++a) {
    if (v.size[a] <= 0) throw InvalidArgument(std::string(what) + ": volume size must be positive on every axis");
    if (!(v.spacing_mm[a] > 0)) throw InvalidArgument(std::string(what) + ": volume spacing must be positive");
  }
  if (zero) fill_parallel(v.data, v.voxel_count(), 0.f);
  else v.data.resize(v.voxel_count());  // every voxel is written by the GPU path: no zeroing
}

void report(const ProgressFn& f, double x, const char* what) {
  if (f) f(x, what);
}

}  // namespace

ProjectionStack fdk_weight_and_filter(const ProjectionStack& proj, const FdkOptions& opt, ReconSummary* summary) {
  const double t0 = detail::now_s();
  const detail::FdkPrep prep = detail::prepare_fdk(proj, opt);
  ProjectionStack out;
  out.geometry = proj.geometry;
  out.geometry.detector = prep.out_grid;
  out.time_s = proj.time_s;
  const std::int64_t bad = detail::weight_filter_cpu(prep, proj.data, out.data);
  if (summary) {
    *summary = prep.summary;
    summary->device = Device::Cpu;
    if (bad) summary->notes += std::to_string(bad) + " non-finite pixels set to 0; ";
    summary->seconds_weight_filter = detail::now_s() - t0;
  }
  return out;
}

ReconSummary fdk_backproject(const ProjectionStack& filtered, Volume& volume, const FdkOptions& opt) {
  opt.validate();
  filtered.validate("fdk_backproject projections");
  prepare_volume(volume, "fdk_backproject");
  ReconSummary s;
  const double t0 = detail::now_s();
  s.device = resolve_device(opt.device);
  if (s.device == Device::Cuda) cuda::fdk(filtered, nullptr, volume, opt, s);
  else detail::fdk_backproject_cpu(filtered, volume), s.kernel = BackprojectKernel::Cpu;
  s.seconds_backproject = s.seconds_total = detail::now_s() - t0;
  return s;
}

ReconSummary fdk(const ProjectionStack& proj, Volume& volume, const FdkOptions& opt) {
  const double t0 = detail::now_s();
  const Device dev = resolve_device(opt.device);
  report(opt.progress, 0.0, "fdk: weights");
  detail::FdkPrep prep = detail::prepare_fdk(proj, opt);
  prepare_volume(volume, "fdk", dev != Device::Cuda);
  ReconSummary s = prep.summary;
  s.device = dev;
  if (dev == Device::Cuda) {
    cuda::fdk(proj, &prep, volume, opt, s);
  } else {
    ProjectionStack q;
    q.geometry = proj.geometry;
    q.geometry.detector = prep.out_grid;
    report(opt.progress, 0.05, "fdk: weighting and ramp filter");
    const double t1 = detail::now_s();
    const std::int64_t bad = detail::weight_filter_cpu(prep, proj.data, q.data);
    if (bad) s.notes += std::to_string(bad) + " non-finite pixels set to 0; ";
    const double t2 = detail::now_s();
    s.seconds_weight_filter = t2 - t1;
    report(opt.progress, 0.3, "fdk: backprojection");
    detail::fdk_backproject_cpu(q, volume);
    s.kernel = BackprojectKernel::Cpu;
    s.seconds_backproject = detail::now_s() - t2;
  }
  s.seconds_total = detail::now_s() - t0;
  report(opt.progress, 1.0, "fdk: done");
  return s;
}

ReconSummary fdk_motion_compensated(const ProjectionStack& proj, Volume& volume, const FdkOptions& opt,
                                    const std::vector<int>& field_of_view,
                                    const std::vector<const std::vector<float>*>& fields) {
  const double t0 = detail::now_s();
  if (static_cast<std::int64_t>(field_of_view.size()) != proj.count())
    throw InvalidArgument("fdk_motion_compensated: " + std::to_string(field_of_view.size()) + " field indices for " +
                          std::to_string(proj.count()) + " views");
  detail::require_orthonormal(volume, "fdk_motion_compensated volume");
  // The fields along the index axes in voxel units (field_in_voxels).
  const std::size_t nvox = static_cast<std::size_t>(volume.size[0] * volume.size[1] * volume.size[2]);
  std::vector<std::vector<float>> idx(fields.size());
  std::vector<const float*> ptr(fields.size(), nullptr);
  for (std::size_t f = 0; f < fields.size(); ++f) {
    if (!fields[f]) continue;
    if (fields[f]->size() != 3 * nvox)
      throw InvalidArgument("fdk_motion_compensated: field " + std::to_string(f) + " has " + std::to_string(fields[f]->size()) +
                            " values for " + std::to_string(nvox) + " voxels");
    idx[f] = field_in_voxels(volume, *fields[f]);
    ptr[f] = idx[f].data();
  }
  for (int v : field_of_view)
    if (v >= static_cast<int>(fields.size()))
      throw InvalidArgument("fdk_motion_compensated: field index " + std::to_string(v) + " of " + std::to_string(fields.size()));
  detail::FdkPrep prep = detail::prepare_fdk(proj, opt);
  prepare_volume(volume, "fdk_motion_compensated");
  ReconSummary s = prep.summary;
  s.device = Device::Cpu;
  s.kernel = BackprojectKernel::Cpu;
  ProjectionStack q;
  q.geometry = proj.geometry;
  q.geometry.detector = prep.out_grid;
  const double t1 = detail::now_s();
  const std::int64_t bad = detail::weight_filter_cpu(prep, proj.data, q.data);
  if (bad) s.notes += std::to_string(bad) + " non-finite pixels set to 0; ";
  const double t2 = detail::now_s();
  s.seconds_weight_filter = t2 - t1;
  detail::fdk_backproject_warped_cpu(q, volume, field_of_view, ptr);
  s.seconds_backproject = detail::now_s() - t2;
  s.seconds_total = detail::now_s() - t0;
  s.notes += "motion compensated; ";
  return s;
}

namespace {

class CpuProjector final : public Projector {
 public:
  explicit CpuProjector(const ProjectorOptions& o) : opt_(o) {}
  ReconSummary forward(const Volume& x, ProjectionStack& y) const override {
    x.validate("projector forward volume");
    const double t0 = detail::now_s();
    detail::forward_cpu(x, y, opt_.step_fraction);
    ReconSummary s;
    s.seconds_total = detail::now_s() - t0;
    return s;
  }
  ReconSummary back(const ProjectionStack& y, Volume& x) const override {
    y.validate("projector back projections");
    prepare_volume(x, "projector back");
    const double t0 = detail::now_s();
    detail::back_cpu(y, x, opt_.step_fraction);
    ReconSummary s;
    s.seconds_total = detail::now_s() - t0;
    return s;
  }
  Device device() const override { return Device::Cpu; }

 private:
  ProjectorOptions opt_;
};

class CudaProjector final : public Projector {
 public:
  explicit CudaProjector(const ProjectorOptions& o) : opt_(o) {}
  ReconSummary forward(const Volume& x, ProjectionStack& y) const override {
    x.validate("projector forward volume");
    ReconSummary s;
    s.device = Device::Cuda;
    const double t0 = detail::now_s();
    cuda::forward(opt_.device_index, x, y, opt_.step_fraction, opt_.interpolation == Interpolation::Texture,
                  opt_.device_memory_limit_bytes, s);
    s.seconds_total = detail::now_s() - t0;
    return s;
  }
  ReconSummary back(const ProjectionStack& y, Volume& x) const override {
    y.validate("projector back projections");
    prepare_volume(x, "projector back");
    ReconSummary s;
    s.device = Device::Cuda;
    const double t0 = detail::now_s();
    cuda::back(opt_.device_index, y, x, opt_.step_fraction, opt_.device_memory_limit_bytes, s);
    s.seconds_total = detail::now_s() - t0;
    return s;
  }
  Device device() const override { return Device::Cuda; }

 private:
  ProjectorOptions opt_;
};

}  // namespace

void release_gpu_cache() { cuda::release_cache(); }

std::unique_ptr<Projector> make_projector(const ProjectorOptions& opt) {
  opt.validate();
  if (resolve_device(opt.device) == Device::Cuda) return std::make_unique<CudaProjector>(opt);
  return std::make_unique<CpuProjector>(opt);
}

}  // namespace ct4d::recon
