// The CPU reference engine: threads over voxels and rays, the recon CPU projector pair.
#include <algorithm>
#include <chrono>
#include <cmath>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/recon.hpp"
#include "engine.hpp"
#include "pointwise.hpp"

namespace ct4d::restore::detail {

namespace {

double now() { return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count(); }

/// Sum of f(q) over [0, n) in double, parallel, in a fixed order per chunk count.
template <typename F>
double reduce(std::int64_t n, F&& f) {
  const int chunks = std::max(1, std::min<int>(64, static_cast<int>(n / 4096) + 1));
  std::vector<double> part(static_cast<std::size_t>(chunks), 0.0);
  parallel_for(chunks, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t c = b; c < e; ++c) {
      double s = 0;
      for (std::int64_t q = n * c / chunks; q < n * (c + 1) / chunks; ++q) s += f(q);
      part[static_cast<std::size_t>(c)] = s;
    }
  });
  double s = 0;
  for (double v : part) s += v;
  return s;
}

/// model <- W (P f - y); returns sum model^2 (+inf where not finite). Adds the forward
/// projection's seconds to `forward_s`.
double weighted_residual(const recon::Projector& proj, const Volume& f, ProjectionStack& model, const ProjectionStack& y,
                         const std::vector<float>& w, double& forward_s) {
  const double t0 = now();
  proj.forward(f, model);
  forward_s += now() - t0;
  const std::int64_t n = static_cast<std::int64_t>(model.data.size());
  parallel_for(n, [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t i = b; i < e; ++i) model.data[i] = w[i] * (model.data[i] - y.data[i]);
  }, 1 << 16);
  const double d = reduce(n, [&](std::int64_t i) { return double(model.data[i]) * model.data[i]; });
  return std::isfinite(d) ? d : std::numeric_limits<double>::infinity();
}

}  // namespace

double tv_sum(const float* f, const Dims& d, float eta) {
  return reduce(std::int64_t(d.nx) * d.ny * d.nz, [&](std::int64_t q) {
    const int i = static_cast<int>(q % d.nx), j = static_cast<int>((q / d.nx) % d.ny), k = static_cast<int>(q / (std::int64_t(d.nx) * d.ny));
    return double(tv_term(f, d, i, j, k, eta));
  });
}

namespace {

class CpuEngine final : public HostSlotEngine {
 public:
  explicit CpuEngine(const LevelProblem& p)
      : HostSlotEngine(p.control.coefficients()), prior_(p.prior), views_(p.views), w_(p.weights), g_(p.control), eta_(static_cast<float>(p.tv_eta)),
        mass_(p.mass_preserving) {
    recon::ProjectorOptions o;
    o.device = Device::Cpu;
    o.step_fraction = p.step_fraction;
    proj_ = recon::make_projector(o);
    d_ = dims_of(prior_);
    const std::size_t nv = prior_.voxel_count();
    for (auto& c : D_) c.assign(nv, 0.f);
    warped_ = prior_;
    if (mass_) sampled_.assign(nv, 0.f), J_.assign(nv, 1.f);
    model_ = views_;
    bend_ = BendGrid{{g_.n[0], g_.n[1], g_.n[2]},
                     {static_cast<float>(1 / g_.h_mm[0]), static_cast<float>(1 / g_.h_mm[1]), static_cast<float>(1 / g_.h_mm[2])},
                     {static_cast<float>(1 / std::sqrt(g_.h_mm[0] * g_.h_mm[1])), static_cast<float>(1 / std::sqrt(g_.h_mm[0] * g_.h_mm[2])),
                      static_cast<float>(1 / std::sqrt(g_.h_mm[1] * g_.h_mm[2]))}};
  }

  Device device() const override { return Device::Cpu; }

  std::array<double, 2> fit_intensity(bool offset) override {
    ProjectionStack q1 = views_, q2 = views_;
    double t = now();
    proj_->forward(prior_, q1);
    Volume ones = prior_;
    fill_parallel(ones.data, ones.voxel_count(), 1.f);
    proj_->forward(ones, q2);
    times_.forward += now() - t;
    const std::int64_t n = static_cast<std::int64_t>(views_.data.size());
    const auto& y = views_.data;
    const double s11 = reduce(n, [&](std::int64_t i) { return w_[i] * double(q1.data[i]) * q1.data[i]; });
    const double s12 = reduce(n, [&](std::int64_t i) { return w_[i] * double(q1.data[i]) * q2.data[i]; });
    const double s22 = reduce(n, [&](std::int64_t i) { return w_[i] * double(q2.data[i]) * q2.data[i]; });
    const double s1y = reduce(n, [&](std::int64_t i) { return w_[i] * double(q1.data[i]) * y[i]; });
    const double s2y = reduce(n, [&](std::int64_t i) { return w_[i] * double(q2.data[i]) * y[i]; });
    return solve_map(s11, s12, s22, s1y, s2y, offset);
  }

  void map_intensity(double a, double b) override {
    const float fa = static_cast<float>(a), fb = static_cast<float>(b);
    parallel_for(static_cast<std::int64_t>(prior_.voxel_count()), [&](std::int64_t lo, std::int64_t hi) {
      for (std::int64_t q = lo; q < hi; ++q) prior_.data[q] = fa * prior_.data[q] + fb;
    }, 1 << 14);
  }

  void warp(int slot) override {
    double t0 = now();
    float* out[3] = {D_[0].data(), D_[1].data(), D_[2].data()};
    bspline_eval_cpu(g_, slots_[slot].data(), out);
    times_.bspline += now() - t0;
    t0 = now();
    const Dims d = d_;
    parallel_for(d.nz, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t k = b; k < e; ++k)
        for (int j = 0; j < d.ny; ++j)
          for (int i = 0; i < d.nx; ++i) {
            const long c = vindex(d, i, j, static_cast<int>(k));
            const float v = sample(prior_.data.data(), d, i + D_[0][c] / d.sx, j + D_[1][c] / d.sy, k + D_[2][c] / d.sz);
            if (!mass_) {
              warped_.data[c] = v;
              continue;
            }
            // Mass preserving: the sampled prior times the Jacobian determinant (the
            // whole field is evaluated above, so the neighbours' displacements are there).
            J_[c] = jacobian(D_[0].data(), D_[1].data(), D_[2].data(), d, i, j, static_cast<int>(k));
            sampled_[c] = v;
            warped_.data[c] = v * J_[c];
          }
    });
    times_.warp += now() - t0;
  }

  Terms cost(int slot, bool tv, bool bending) override {
    Terms t;
    warp(slot);
    t.data = weighted_residual(*proj_, warped_, model_, views_, w_, times_.forward);
    if (tv) {
      const double t0 = now();
      t.tv = tv_sum(warped_.data.data(), d_, eta_);
      times_.tv += now() - t0;
    }
    if (bending) {
      double e = 0;
      for (int c = 0; c < 3; ++c)
        for (int z = 0; z < g_.n[2]; ++z)
          for (int y = 0; y < g_.n[1]; ++y)
            for (int x = 0; x < g_.n[0]; ++x) e += bend_energy_at(bend_, slots_[slot].data() + c * g_.points(), x, y, z);
      t.bending = e / bend_count(bend_);
    }
    last_ = slot;
    last_phi_ = slots_[slot];
    return t;
  }

  void gradient(const Weights& w, int out) override {
    double t0 = now();
    Volume adj = warped_;
    proj_->back(model_, adj);  // P^T W r  (model_ holds the weighted residual)
    times_.adjoint += now() - t0;
    const Dims d = d_;
    const float wd2 = static_cast<float>(2 * w.data), wtv = static_cast<float>(w.tv);
    if (wtv != 0.f) {
      t0 = now();
      parallel_for(d.nz, [&](std::int64_t b, std::int64_t e) {
        for (std::int64_t k = b; k < e; ++k)
          for (int j = 0; j < d.ny; ++j)
            for (int i = 0; i < d.nx; ++i) {
              const long c = vindex(d, i, j, static_cast<int>(k));
              adj.data[c] = wd2 * adj.data[c] + wtv * tv_gradient(warped_.data.data(), d, i, j, static_cast<int>(k), eta_);
            }
      });
      times_.tv += now() - t0;
    } else {
      parallel_for(static_cast<std::int64_t>(adj.voxel_count()), [&](std::int64_t b, std::int64_t e) {
        for (std::int64_t q = b; q < e; ++q) adj.data[q] *= wd2;
      }, 1 << 16);
    }
    // dE/dD(x) = dE/df(x) * grad f0(x + D(x)) (times J(x), mass preserving).
    t0 = now();
    std::vector<float> G[3];
    for (auto& c : G) c.resize(adj.voxel_count());
    parallel_for(d.nz, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t k = b; k < e; ++k)
        for (int j = 0; j < d.ny; ++j)
          for (int i = 0; i < d.nx; ++i) {
            const long c = vindex(d, i, j, static_cast<int>(k));
            const float x = i + D_[0][c] / d.sx, y = j + D_[1][c] / d.sy, z = k + D_[2][c] / d.sz;
            float gr[3];
            warp_derivative(prior_.data.data(), d, x, y, z, gr);
            const float s = mass_ ? adj.data[c] * J_[c] : adj.data[c];
            G[0][c] = s * gr[0];
            G[1][c] = s * gr[1];
            G[2][c] = s * gr[2];
          }
    });
    if (mass_) {
      // And through J: the transposed differences of dE/df (f0 o phi) times J's cofactors.
      std::vector<float> s(adj.voxel_count());
      parallel_for(static_cast<std::int64_t>(s.size()), [&](std::int64_t b, std::int64_t e) {
        for (std::int64_t q = b; q < e; ++q) s[q] = adj.data[q] * sampled_[q];
      }, 1 << 16);
      parallel_for(d.nz, [&](std::int64_t b, std::int64_t e) {
        for (std::int64_t k = b; k < e; ++k)
          for (int j = 0; j < d.ny; ++j)
            for (int i = 0; i < d.nx; ++i) {
              const long c = vindex(d, i, j, static_cast<int>(k));
              float h[3];
              jacobian_gradient(s.data(), D_[0].data(), D_[1].data(), D_[2].data(), d, i, j, static_cast<int>(k), h);
              G[0][c] += h[0];
              G[1][c] += h[1];
              G[2][c] += h[2];
            }
      });
    }
    times_.warp += now() - t0;
    t0 = now();
    const float* gp[3] = {G[0].data(), G[1].data(), G[2].data()};
    bspline_adjoint_cpu(g_, gp, slots_[out].data());
    times_.bspline += now() - t0;
    if (w.bending != 0) {
      const double s = w.bending / bend_count(bend_);
      for (int c = 0; c < 3; ++c) {
        const float* phi = last_phi_.data() + c * g_.points();
        float* o = slots_[out].data() + c * g_.points();
        for (int z = 0; z < g_.n[2]; ++z)
          for (int y = 0; y < g_.n[1]; ++y)
            for (int x = 0; x < g_.n[0]; ++x)
              o[bend_index(bend_, x, y, z)] += static_cast<float>(s * bend_gradient_at(bend_, phi, x, y, z));
      }
    }
  }

  Volume warped() override { return warped_; }
  FloatBuffer field() override {
    const std::size_t n = prior_.voxel_count();
    FloatBuffer f(3 * n);
    for (int c = 0; c < 3; ++c) std::copy(D_[c].begin(), D_[c].begin() + static_cast<std::ptrdiff_t>(n), f.begin() + static_cast<std::ptrdiff_t>(c * n));
    return f;
  }
  const PartTimes& times() const override { return times_; }

 private:
  Volume prior_;
  ProjectionStack views_;
  std::vector<float> w_;
  ControlGrid g_;
  float eta_;
  Dims d_{};
  BendGrid bend_{};
  std::unique_ptr<recon::Projector> proj_;
  std::array<std::vector<float>, 3> D_;
  bool mass_ = false;
  std::vector<float> sampled_, J_;  ///< mass preserving: f0 o phi and det(D phi) per voxel
  Volume warped_;
  ProjectionStack model_;  ///< after cost(): the weighted residual W (P f - y)
  int last_ = -1;
  std::vector<float> last_phi_;
  PartTimes times_;
};

/// The image refinement's CPU engine: the slots are images; the recon CPU projector pair.
class CpuImageEngine final : public HostSlotEngine {
 public:
  explicit CpuImageEngine(const ImageProblem& p)
      : HostSlotEngine(p.start.voxel_count()), start_(p.start), views_(p.views), w_(p.weights), c_(p.check_weights),
        eta_(static_cast<float>(p.tv_eta)), alpha_(static_cast<float>(p.prior_tv)) {
    recon::ProjectorOptions o;
    o.device = Device::Cpu;
    o.step_fraction = p.step_fraction;
    proj_ = recon::make_projector(o);
    d_ = dims_of(start_);
    f_ = start_;
    if (alpha_ > 0.f) change_.assign(start_.voxel_count(), 0.f);
    model_ = views_;
    slots_[0].assign(start_.data.begin(), start_.data.end());
  }
  Device device() const override { return Device::Cpu; }
  std::array<double, 2> fit_intensity(bool) override { throw InvalidArgument("restore: the image engine maps no intensity"); }
  void map_intensity(double, double) override { throw InvalidArgument("restore: the image engine maps no intensity"); }

  void warp(int slot) override { f_.data.assign(slots_[slot].begin(), slots_[slot].end()); }

  Terms cost(int slot, bool tv, bool penalty) override {
    Terms t;
    warp(slot);
    t.data = weighted_residual(*proj_, f_, model_, views_, w_, times_.forward);
    const std::int64_t nv = static_cast<std::int64_t>(f_.voxel_count());
    if (alpha_ > 0.f) {  // f - f_start, for the TV term and its gradient
      const double t0 = now();
      parallel_for(nv, [&](std::int64_t b, std::int64_t e) {
        for (std::int64_t q = b; q < e; ++q) change_[q] = f_.data[q] - start_.data[q];
      }, 1 << 16);
      times_.tv += now() - t0;
    }
    if (tv) {
      const double t0 = now();
      t.tv = alpha_ < 1.f ? (1.0 - alpha_) * tv_sum(f_.data.data(), d_, eta_) : 0.0;
      if (alpha_ > 0.f) t.tv += alpha_ * tv_sum(change_.data(), d_, eta_);
      times_.tv += now() - t0;
    }
    if (penalty)
      t.bending = reduce(nv, [&](std::int64_t q) {
        const double r = double(f_.data[q]) - start_.data[q];
        return r * r;
      });
    return t;
  }

  void gradient(const Weights& w, int out) override {
    double t0 = now();
    Volume adj = f_;
    proj_->back(model_, adj);  // P^T W r
    times_.adjoint += now() - t0;
    t0 = now();
    const Dims d = d_;
    const float wd2 = static_cast<float>(2 * w.data), wtv = static_cast<float>(w.tv), wp2 = static_cast<float>(2 * w.bending);
    float* g = slots_[out].data();
    parallel_for(d.nz, [&](std::int64_t b, std::int64_t e) {
      for (std::int64_t k = b; k < e; ++k)
        for (int j = 0; j < d.ny; ++j)
          for (int i = 0; i < d.nx; ++i) {
            const long c = vindex(d, i, j, static_cast<int>(k));
            float v = wd2 * adj.data[c];
            if (wtv != 0.f) {
              if (alpha_ < 1.f) v += wtv * (1.f - alpha_) * tv_gradient(f_.data.data(), d, i, j, static_cast<int>(k), eta_);
              if (alpha_ > 0.f) v += wtv * alpha_ * tv_gradient(change_.data(), d, i, j, static_cast<int>(k), eta_);
            }
            if (wp2 != 0.f) v += wp2 * (f_.data[c] - start_.data[c]);
            g[c] = v;
          }
    });
    times_.tv += now() - t0;
  }

  Volume warped() override { return f_; }
  FloatBuffer field() override { return FloatBuffer(); }
  double check_data(int slot) override {
    if (c_.size() != views_.data.size()) throw InvalidArgument("restore: the image engine has no check views");
    warp(slot);
    return weighted_residual(*proj_, f_, model_, views_, c_, times_.forward);
  }
  const PartTimes& times() const override { return times_; }

 private:
  Volume start_;
  ProjectionStack views_;
  std::vector<float> w_, c_;
  float eta_, alpha_;
  std::vector<float> change_;  ///< after cost(), where alpha > 0: f - f_start
  Dims d_{};
  std::unique_ptr<recon::Projector> proj_;
  Volume f_;
  ProjectionStack model_;  ///< after cost(): the weighted residual W (P f - y)
  PartTimes times_;
};

}  // namespace

std::array<double, 2> solve_map(double s11, double s12, double s22, double s1y, double s2y, bool offset) {
  if (!offset || !(s22 > 0)) {
    if (s11 > 0 && std::isfinite(s1y / s11)) return {s1y / s11, 0.0};
    return {1.0, 0.0};
  }
  const double det = s11 * s22 - s12 * s12;
  if (!(det > 1e-12 * s11 * s22)) return s11 > 0 ? std::array<double, 2>{s1y / s11, 0.0} : std::array<double, 2>{1.0, 0.0};
  const double a = (s22 * s1y - s12 * s2y) / det, b = (s11 * s2y - s12 * s1y) / det;
  if (!std::isfinite(a) || !std::isfinite(b) || !(a > 0)) return {1.0, 0.0};
  return {a, b};
}

double Engine::check_data(int) { throw InvalidArgument("restore: this engine has no check views"); }

HostSlotEngine::HostSlotEngine(std::size_t coefficients) {
  for (auto& s : slots_) s.assign(coefficients, 0.f);
}
void HostSlotEngine::upload(int s, const std::vector<float>& h) {
  if (h.size() != size()) throw InvalidArgument("restore: coefficient vector of the wrong size");
  slots_[s] = h;
}
void HostSlotEngine::zero(int s) { std::fill(slots_[s].begin(), slots_[s].end(), 0.f); }
double HostSlotEngine::dot(int a, int b) {
  double s = 0;
  for (std::size_t i = 0; i < size(); ++i) s += double(slots_[a][i]) * slots_[b][i];
  return s;
}
double HostSlotEngine::max_abs(int a) {
  double m = 0;
  for (float v : slots_[a]) m = std::max(m, double(std::abs(v)));
  return m;
}
void HostSlotEngine::axpy(double s, int x, int y) {
  for (std::size_t i = 0; i < size(); ++i) slots_[y][i] = static_cast<float>(slots_[y][i] + s * slots_[x][i]);
}
void HostSlotEngine::add_scaled(int d, int a, double s, int x) {
  for (std::size_t i = 0; i < size(); ++i) slots_[d][i] = static_cast<float>(slots_[a][i] + s * slots_[x][i]);
}
void HostSlotEngine::direction_update(int d, int g, double beta) {
  for (std::size_t i = 0; i < size(); ++i) slots_[d][i] = static_cast<float>(-slots_[g][i] + beta * slots_[d][i]);
}
void HostSlotEngine::multiply(int a, int m) {
  for (std::size_t i = 0; i < size(); ++i) slots_[a][i] *= slots_[m][i];
}

std::unique_ptr<Engine> make_cpu_engine(const LevelProblem& p) { return std::make_unique<CpuEngine>(p); }
std::unique_ptr<Engine> make_cpu_image_engine(const ImageProblem& p) { return std::make_unique<CpuImageEngine>(p); }

}  // namespace ct4d::restore::detail
