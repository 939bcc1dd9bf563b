// FDK on the GPU, the orchestration: the memory plan (fdk_plan.cpp) carried out, the
// views uploaded, filtered and backprojected through the launch wrappers of
// fdk_kernels_cuda.cuh (kernels in fdk_filter_cuda.cu and fdk_backproject_cuda.cu) on
// overlapping streams, the volume downloaded slab by slab, the summary filled in.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <sstream>
#include <vector>

#include "cuda_backend.hpp"
#include "cuda_common.cuh"
#include "fdk_gpu_cuda.cuh"
#include "fdk_kernels_cuda.cuh"
#include "fdk_plan.hpp"

namespace ct4d::recon::cuda {

namespace {

constexpr int kFilterBatch = 64;  // views per filtering pass
constexpr int kSlabPlanes = 32;   // planes per slab of the overlapped download

/// The slab [k0, k0 + nk) of `vol` as its own grid.
Volume slab_grid(const Volume& vol, std::int64_t k0, std::int64_t nk) {
  Volume s = vol.grid();
  s.size[2] = nk;
  s.origin_mm = vol.world(0, 0, static_cast<double>(k0));
  return s;
}

}  // namespace

void host_copy(float* dst, const float* src, size_t n) {
  parallel_for(static_cast<std::int64_t>(n), [&](std::int64_t a, std::int64_t b) {
    std::memcpy(dst + a, src + a, static_cast<size_t>(b - a) * sizeof(float));
  }, std::int64_t{1} << 20);
}

template <typename T>
DeviceBuffer<T> FdkGpu::upload(const std::vector<T>& v, const char* what) {
  DeviceBuffer<T> b(v.size(), what);
  check(cudaMemcpyAsync(b.get(), v.data(), v.size() * sizeof(T), cudaMemcpyHostToDevice, st_), what);
  return b;
}

FdkGpu::FdkGpu(const ProjectionStack& p, const detail::FdkPrep* prep, int batch_views, cudaStream_t st)
    : p_(p), prep_(prep), st_(st), nu_(p.nu()), nuo_(prep ? prep->nu_out : p.nu()), nv_(p.nv()), batch_(batch_views),
      arr_(batch_views > 0 ? std::make_unique<TextureArray>(static_cast<size_t>(nuo_), static_cast<size_t>(nv_),
                                                           static_cast<size_t>(batch_views), true, "fdk filtered views")
                           : nullptr) {
  geo_ = p.geometry;
  if (prep_) geo_.detector = prep_->out_grid;
  if (prep_) {
    const int fb = std::min<int>(batch_ > 0 ? batch_ : static_cast<int>(p.count()), kFilterBatch);
    n_ = static_cast<int>(prep_->n_fft);
    pairs_ = static_cast<int>((nv_ + 1) / 2);
    raw_ = DeviceBuffer<float>(static_cast<size_t>(fb) * nuo_ * nv_, "fdk raw views");
    raw2_ = DeviceBuffer<float>(static_cast<size_t>(fb) * nu_ * nv_, "fdk raw views (second buffer)");
    lin_ = DeviceBuffer<float>(static_cast<size_t>(fb) * nuo_ * nv_, "fdk filtered chunk");
    z_ = DeviceBuffer<float2>(static_cast<size_t>(fb) * pairs_ * n_, "fdk fft buffer");
    ramp_ = upload(prep_->ramp, "fdk ramp");
    colw_ = upload(prep_->col_weight, "fdk weights");
    u0_ = upload(prep_->cos_u0, "fdk u0");
    v0_ = upload(prep_->cos_v0, "fdk v0");
    sdd_ = upload(prep_->cos_sdd, "fdk sdd");
    bad_ = DeviceBuffer<unsigned long long>(1, "fdk counter");
    check(cudaMemsetAsync(bad_.get(), 0, sizeof(unsigned long long), st_), "memset");
    plan_ = std::make_unique<FftPlan>(n_, fb * pairs_, st_);
    fb_ = fb;
  }
}

std::uint64_t FdkGpu::batch_bytes(const ProjectionStack& p, const detail::FdkPrep* prep, int b) {
  const std::uint64_t view = static_cast<std::uint64_t>(prep ? prep->nu_out : p.nu()) * p.nv() * 4;
  std::uint64_t bytes = view * b;
  if (prep) {
    const int fb = std::min(b, kFilterBatch);
    const std::uint64_t pairs = (p.nv() + 1) / 2;
    bytes += 3 * view * fb + pairs * prep->n_fft * 8 * fb + FftPlan::estimate_bytes(static_cast<int>(prep->n_fft), static_cast<int>(fb * pairs));
    bytes += static_cast<std::uint64_t>(p.count()) * (p.nu() + 3) * 4 + prep->n_fft * 4;
  }
  return bytes + (64u << 20);  // context, constant banks, allocation rounding
}

void FdkGpu::load(std::int64_t first, int count, const float* dev_raw) {
  const size_t view = static_cast<size_t>(nu_) * nv_;
  if (!prep_) {
    arr_->copy_in(p_.view(first), 0, count, cudaMemcpyHostToDevice, st_);
    return;
  }
  for (int b0 = 0; b0 < count; b0 += fb_) {
    const int nb = std::min(fb_, count - b0);
    const std::int64_t v0 = first + b0;
    const float* src = raw2_.get();
    if (dev_raw) src = dev_raw + v0 * view;
    else check(cudaMemcpyAsync(raw2_.get(), p_.view(v0), nb * view * 4, cudaMemcpyHostToDevice, st_), "upload views");
    filter_chunk(src, v0, nb, b0);
  }
}

void FdkGpu::stream_views(std::int64_t first, int count, float* dvol, const Volume& slab, bool accumulate) {
  const size_t view = static_cast<size_t>(nu_) * nv_;
  float* bufs[2] = {raw2_.get(), raw_.get()};
  for (int b0 = 0, c = 0; b0 < count; b0 += fb_, ++c) {
    const int nb = std::min(fb_, count - b0);
    const std::int64_t v0 = first + b0;
    float* buf = bufs[c & 1];
    check(cudaStreamWaitEvent(copy_.get(), done_[c & 1].get(), 0), "wait");
    check(cudaMemcpyAsync(buf, p_.view(v0), nb * view * 4, cudaMemcpyHostToDevice, copy_.get()), "upload views");
    up_[c & 1].record(copy_.get());
    check(cudaStreamWaitEvent(st_, up_[c & 1].get(), 0), "wait");
    filter_chunk(buf, v0, nb, b0, /*lin=*/lin_.get());
    done_[c & 1].record(st_);
    backproject_into(dvol, slab, v0, nb, accumulate || b0 > 0, b0);
  }
}

void FdkGpu::filter_chunk(const float* src, std::int64_t v0, int nb, int layer, float* lin, cudaStream_t fst) {
  const cudaStream_t fs = fst ? fst : st_;
  check_fft(cufftSetStream(plan_->get(), fs), "set stream");
  launch_weight_pack(src, z_.get(), static_cast<int>(nu_), static_cast<int>(nv_), n_, pairs_, static_cast<int>(prep_->pad_lo),
                     colw_.get() + v0 * nu_, u0_.get() + v0, v0_.get() + v0, sdd_.get() + v0, prep_->su, prep_->sv, bad_.get(), nb,
                     fs);
  if (nb < fb_)  // the plan transforms a full batch: clear the unused tail
    check(cudaMemsetAsync(z_.get() + static_cast<size_t>(nb) * pairs_ * n_, 0,
                          static_cast<size_t>(fb_ - nb) * pairs_ * n_ * sizeof(float2), fs), "memset");
  check_fft(cufftExecC2C(plan_->get(), reinterpret_cast<cufftComplex*>(z_.get()), reinterpret_cast<cufftComplex*>(z_.get()), CUFFT_FORWARD), "forward");
  const size_t total = static_cast<size_t>(fb_) * pairs_ * n_;
  launch_mul_ramp(z_.get(), ramp_.get(), n_, total, fs);
  check_fft(cufftExecC2C(plan_->get(), reinterpret_cast<cufftComplex*>(z_.get()), reinterpret_cast<cufftComplex*>(z_.get()), CUFFT_INVERSE), "inverse");
  if (!lin) lin = raw_.get();
  launch_unpack(z_.get(), lin, static_cast<int>(nuo_), static_cast<int>(nv_), n_, pairs_, nb, fs);
  if (arr_) arr_->copy_in(lin, layer, nb, cudaMemcpyDeviceToDevice, fs);
}

void FdkGpu::backproject_into(float* dvol, const Volume& slab, std::int64_t first, int count, bool accumulate, int layer_base) {
  const auto mats = detail::index_matrices(geo_, slab);
  const int nx = static_cast<int>(slab.size[0]), ny = static_cast<int>(slab.size[1]), nz = static_cast<int>(slab.size[2]);
  for (int c0 = 0; c0 < count; c0 += kChunk) {
    const int nc = std::min(kChunk, count - c0);
    ViewMats m{};
    bool axial = true;
    for (int q = 0; q < nc; ++q) {
      const auto& d = mats[first + c0 + q];
      const double wc = d[8] * 0.5 * nx + d[9] * 0.5 * ny + d[10] * 0.5 * nz + d[11];
      if (std::abs(d[2]) * nz > 1e-4 * std::abs(wc) || std::abs(d[10]) * nz > 1e-7 * std::abs(wc)) axial = false;
      for (int e = 0; e < 12; ++e) m.m[q * 12 + e] = static_cast<float>(d[e]);
    }
    const int acc = (accumulate || c0 > 0) ? 1 : 0;
    launch_backproject(arr_->tex(), dvol, nx, ny, nz, layer_base + c0, nc, acc, axial, m, st_);
  }
}

void FdkGpu::prepare_packed(const float* dev_raw) {
  const std::int64_t P = p_.count();
  const size_t view = static_cast<size_t>(nu_) * nv_, vo = static_cast<size_t>(nuo_) * nv_;
  ensure_packed();
  for (std::int64_t b0 = 0; b0 < P; b0 += fb_) {
    const int nb = static_cast<int>(std::min<std::int64_t>(fb_, P - b0));
    const float* src = raw2_.get();
    if (dev_raw) src = dev_raw + b0 * view;
    else check(cudaMemcpyAsync(raw2_.get(), p_.view(b0), nb * view * 4, cudaMemcpyHostToDevice, st_), "upload views");
    filter_chunk(src, b0, nb, 0, all_.get() + b0 * vo);
  }
  pair_views();
}

void FdkGpu::ensure_packed() {
  const std::int64_t P = p_.count(), P2 = P / 2, P4 = P / 4;
  const size_t vo = static_cast<size_t>(nuo_) * nv_;
  if (!all_.get()) all_ = DeviceBuffer<float>(static_cast<size_t>(P) * vo, "fdk filtered views (linear)");
  if (quads()) {
    if (!quads4_.get()) quads4_ = DeviceBuffer<ushort4>(static_cast<size_t>(P4) * vo, "fdk quad views");
    if (!qmax_.get()) qmax_ = DeviceBuffer<unsigned int>(1, "fdk quad scale");
    if (!qscale_.get()) qscale_ = DeviceBuffer<float>(1, "fdk quad scale");
    if (!arr2_) arr2_ = std::make_unique<TextureArray>(static_cast<size_t>(nuo_), static_cast<size_t>(nv_), static_cast<size_t>(P4),
                                                       true, "fdk quad views texture", 4);
    return;
  }
  if (!pairs2_.get()) pairs2_ = DeviceBuffer<float2>(static_cast<size_t>(P2) * vo, "fdk paired views");
  if (!arr2_) arr2_ = std::make_unique<TextureArray>(static_cast<size_t>(nuo_), static_cast<size_t>(nv_), static_cast<size_t>(P2), true,
                                                     "fdk paired views texture", 2);
}

void FdkGpu::pair_views() {
  if (quads()) {
    const size_t quarter = static_cast<size_t>(p_.count() / 4) * nuo_ * nv_;
    check(cudaMemsetAsync(qmax_.get(), 0, sizeof(unsigned int), st_), "memset");
    launch_abs_max(all_.get(), 4 * quarter, qmax_.get(), st_);
    launch_interleave_quad(all_.get(), quads4_.get(), quarter, qmax_.get(), qscale_.get(), st_);
    arr2_->copy_in(quads4_.get(), 0, static_cast<size_t>(p_.count() / 4), cudaMemcpyDeviceToDevice, st_);
    return;
  }
  const std::int64_t P2 = p_.count() / 2;
  const size_t half = static_cast<size_t>(P2) * nuo_ * nv_;
  launch_interleave(all_.get(), pairs2_.get(), half, st_);
  arr2_->copy_in(pairs2_.get(), 0, static_cast<size_t>(P2), cudaMemcpyDeviceToDevice, st_);
}

void FdkGpu::run_host_to_host(Volume& vol, float* dvol, bool packed, ReconSummary& s) {
  const double t0 = detail::now_s();
  const std::int64_t P = p_.count(), nz = vol.size[2];
  const size_t view = static_cast<size_t>(nu_) * nv_, vo = static_cast<size_t>(nuo_) * nv_;
  const size_t plane = static_cast<size_t>(vol.size[0]) * vol.size[1];
  const std::int64_t nk = std::min<std::int64_t>(nz, kSlabPlanes);
  const size_t stage = std::max(static_cast<size_t>(fb_) * view, static_cast<size_t>(nk) * plane);
  PinnedBuffer<float> pin0(stage, "fdk staging"), pin1(stage, "fdk staging");
  float* pins[2] = {pin0.get(), pin1.get()};
  float* bufs[2] = {raw2_.get(), raw_.get()};
  Event dma[2], filtered, ready;
  if (packed) ensure_packed();
  // Filtering runs on its own stream so that it keeps pace with the uploads instead of
  // queueing behind the backprojections; it starts after what the constructor queued.
  Stream fs;
  ready.record(st_);
  check(cudaStreamWaitEvent(fs.get(), ready.get(), 0), "wait");
  const std::int64_t split = packed ? 0 : (P / 2) / fb_ * fb_;
  int c = 0;
  for (std::int64_t v0 = 0; v0 < P; v0 += fb_, ++c) {
    const int nb = static_cast<int>(std::min<std::int64_t>(fb_, P - v0));
    const int b = c & 1;
    if (c >= 2) dma[b].sync("fdk upload");  // pins[b] is free again
    host_copy(pins[b], p_.view(v0), nb * view);
    check(cudaStreamWaitEvent(copy_.get(), done_[b].get(), 0), "wait");  // bufs[b] no longer read
    check(cudaMemcpyAsync(bufs[b], pins[b], nb * view * 4, cudaMemcpyHostToDevice, copy_.get()), "upload views");
    dma[b].record(copy_.get());
    check(cudaStreamWaitEvent(fs.get(), dma[b].get(), 0), "wait");
    filter_chunk(bufs[b], v0, nb, static_cast<int>(v0), packed ? all_.get() + v0 * vo : lin_.get(), fs.get());
    done_[b].record(fs.get());
    filtered.record(fs.get());
    if (!packed && v0 + nb <= split) {
      check(cudaStreamWaitEvent(st_, filtered.get(), 0), "wait");
      backproject_into(dvol, vol, v0, nb, v0 > 0, static_cast<int>(v0));
    }
  }
  check(cudaStreamWaitEvent(st_, filtered.get(), 0), "wait");  // every view filtered
  if (packed) pair_views();
  s.seconds_weight_filter = detail::now_s() - t0;  // host time to upload (the GPU filters meanwhile)
  const int S = static_cast<int>((nz + nk - 1) / nk);
  auto planes_of = [&](int q) { return std::min<std::int64_t>(nk, nz - q * nk); };  // slab q starts at plane q * nk
  std::vector<Event> slab_done(static_cast<size_t>(S));
  for (int q = 0; q < S; ++q) {
    const std::int64_t k0 = q * nk;
    const Volume sg = slab_grid(vol, k0, planes_of(q));
    if (packed) backproject_packed(dvol + k0 * plane, sg);
    else backproject_into(dvol + k0 * plane, sg, split, static_cast<int>(P - split), split > 0, static_cast<int>(split));
    slab_done[q].record(st_);
  }
  Event out[2];
  auto issue = [&](int q) {
    check(cudaStreamWaitEvent(copy_.get(), slab_done[q].get(), 0), "wait");
    check(cudaMemcpyAsync(pins[q & 1], dvol + q * nk * plane, static_cast<size_t>(planes_of(q)) * plane * 4, cudaMemcpyDeviceToHost,
                          copy_.get()),
          "download volume");
    out[q & 1].record(copy_.get());
  };
  issue(0);
  for (int q = 0; q < S; ++q) {
    if (q + 1 < S) issue(q + 1);  // its buffer was emptied by the host in step q - 1
    out[q & 1].sync("fdk download");
    host_copy(vol.data.data() + q * nk * plane, pins[q & 1], static_cast<size_t>(planes_of(q)) * plane);
  }
  const char* label = !packed ? ""
                      : quads() ? "quad views (views k, k + P/4, k + P/2, k + 3P/4 in one half4 texel); "
                                : "packed views (view k and k + P/2 in one float2 texel); ";
  s.notes += std::string(label) + "views resident, volume downloaded in " +
             std::to_string(S) + " slab(s) overlapping the backprojection; ";
}

void FdkGpu::backproject_packed(float* dvol, const Volume& vol) {
  const auto mats = detail::index_matrices(geo_, vol);
  const int P2 = static_cast<int>(p_.count() / (quads() ? 4 : 2));
  const int nx = static_cast<int>(vol.size[0]), ny = static_cast<int>(vol.size[1]), nz = static_cast<int>(vol.size[2]);
  for (int c0 = 0; c0 < P2; c0 += kChunk) {
    const int nc = std::min(kChunk, P2 - c0);
    ViewMats m{};
    for (int q = 0; q < nc; ++q)
      for (int e = 0; e < 12; ++e) m.m[q * 12 + e] = static_cast<float>(mats[c0 + q][e]);
    const int acc = c0 > 0 ? 1 : 0;
    if (quads()) launch_backproject_quad(arr2_->tex(), dvol, nx, nz, c0, nc, acc, quad_dir_, qscale_.get(), m, st_);
    else launch_backproject_pair(arr2_->tex(), dvol, nx, ny, nz, c0, nc, acc, m, st_);
  }
}

std::uint64_t FdkGpu::packed_bytes(const ProjectionStack& p, const detail::FdkPrep& prep) {
  const std::uint64_t vo = static_cast<std::uint64_t>(prep.nu_out) * p.nv() * 4;
  return 3 * vo * static_cast<std::uint64_t>(p.count()) + batch_bytes(p, &prep, std::min<int>(kFilterBatch, static_cast<int>(p.count())));
}

std::uint64_t FdkGpu::bad_pixels() {
  if (!prep_) return 0;
  unsigned long long h = 0;
  check(cudaMemcpyAsync(&h, bad_.get(), sizeof h, cudaMemcpyDeviceToHost, st_), "counter");
  check(cudaStreamSynchronize(st_), "sync");
  return h;
}

namespace {

/// Slabs and view batches streamed through the GPU (what does not fit at once).
void split_run(FdkGpu& gpu, const Stream& st, float* dvol, Volume& vol, std::int64_t planes, int batch, int nslabs, int nbatches,
               const FdkOptions& opt, ReconSummary& s) {
  const std::int64_t P = gpu.views(), nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  double tf = 0;
  for (int sl = 0; sl < nslabs; ++sl) {
    const std::int64_t k0 = sl * planes, nk = std::min<std::int64_t>(planes, nz - k0);
    const Volume slab = slab_grid(vol, k0, nk);
    for (int b = 0; b < nbatches; ++b) {
      const std::int64_t first = static_cast<std::int64_t>(b) * batch;
      const int count = static_cast<int>(std::min<std::int64_t>(batch, P - first));
      if (gpu.filters() && nslabs == 1) {
        gpu.stream_views(first, count, dvol, slab, b > 0);  // upload, filter, backproject, overlapped
      } else {
        if (nbatches > 1 || sl == 0) {
          const double a = detail::now_s();
          gpu.load(first, count);
          tf += detail::now_s() - a;
        }
        gpu.backproject_into(dvol, slab, first, count, b > 0);
      }
      if (opt.progress) opt.progress(0.05 + 0.95 * (sl * nbatches + b + 1) / double(nslabs * nbatches), "fdk: backprojection");
    }
    check(cudaMemcpyAsync(vol.data.data() + static_cast<size_t>(k0) * nx * ny, dvol, static_cast<size_t>(nk) * nx * ny * 4,
                          cudaMemcpyDeviceToHost, st.get()), "download volume");
  }
  st.sync("fdk");
  s.seconds_weight_filter = tf;
}

}  // namespace

void release_cache() { DeviceCache::get().release(); }

void fdk(const ProjectionStack& p, const detail::FdkPrep* prep, Volume& vol, const FdkOptions& opt, ReconSummary& s) {
  const double t0 = detail::now_s();
  check(cudaSetDevice(opt.device_index), "set device");
  const std::int64_t P = p.count(), nx = vol.size[0], ny = vol.size[1], nz = vol.size[2];
  std::uint64_t limit = static_cast<std::uint64_t>(0.9 * static_cast<double>(free_device_bytes()));
  if (opt.device_memory_limit_bytes) limit = std::min(limit, opt.device_memory_limit_bytes);
  const std::uint64_t plane = static_cast<std::uint64_t>(nx) * ny * 4;

  // Packed views when the geometry and the memory allow: one slab, two views per fetch,
  // or four where the quarter turn maps the grid and the views onto themselves. Else one
  // slab if any batch size allows it; else all views resident and slabs; else the
  // largest batch leaving room for 16 planes (fdk_plan.cpp).
  bool packable_geometry = false;
  int quad_dir = 0;
  if (prep && opt.pack_views && opt.views_per_batch == 0) {
    ScanGeometry geo = p.geometry;
    geo.detector = prep->out_grid;
    const auto mats = detail::index_matrices(geo, vol);
    packable_geometry = detail::packable(mats, vol);
    if (packable_geometry && opt.pack_quads) quad_dir = detail::quad_direction(mats, vol);
  }
  const detail::FdkMemoryPlan mp = detail::plan_fdk_memory(
      P, nz, plane, limit, packable_geometry, packable_geometry ? FdkGpu::packed_bytes(p, *prep) : 0,
      [&](int b) { return FdkGpu::batch_bytes(p, prep, b); }, opt.views_per_batch, kZ, 2048 /* layered texture depth */);
  const bool packed = mp.packed;
  if (!packed) quad_dir = 0;
  const int batch = mp.batch;
  const std::int64_t planes = mp.planes;
  const int nslabs = mp.slabs, nbatches = mp.batches;
  s.slabs = nslabs;
  s.view_batches = nbatches;
  s.device = Device::Cuda;
  s.kernel = quad_dir ? BackprojectKernel::Quads : packed ? BackprojectKernel::Pairs : BackprojectKernel::Plain;
  if (nslabs > 1 || nbatches > 1) {
    std::ostringstream os;
    os << "GPU memory (" << (limit >> 20) << " MiB usable): volume in " << nslabs << " slab(s) of up to " << planes
       << " planes, views in " << nbatches << " batch(es) of up to " << batch << "; ";
    s.notes += os.str();
  }

  Stream st;
  FdkGpu gpu(p, prep, batch, st.get());
  if (quad_dir) gpu.use_quads(quad_dir);
  DeviceBuffer<float> dvol(static_cast<size_t>(planes) * nx * ny, "fdk volume slab");
  if (packed || (prep && nslabs == 1 && nbatches == 1)) {  // everything fits: the overlapped host-to-host path
    gpu.run_host_to_host(vol, dvol.get(), packed, s);
    if (opt.progress) opt.progress(1.0, "fdk: backprojection");
  } else {
    split_run(gpu, st, dvol.get(), vol, planes, batch, nslabs, nbatches, opt, s);
  }
  const std::uint64_t bad = gpu.bad_pixels();
  if (bad) s.notes += std::to_string(bad) + " non-finite pixels set to 0; ";
  s.seconds_backproject = detail::now_s() - t0 - s.seconds_weight_filter;
}

}  // namespace ct4d::recon::cuda
