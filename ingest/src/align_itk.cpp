// Rigid alignment of the planning CT onto the cone-beam CT (ITK's v4 registration
// framework): the one translation unit of ingest that includes ITK.
#include <itkBSplineInterpolateImageFunction.h>
#include <itkCenteredTransformInitializer.h>
#include <itkCorrelationImageToImageMetricv4.h>
#include <itkEuler3DTransform.h>
#include <itkImage.h>
#include <itkImageMaskSpatialObject.h>
#include <itkImageRegistrationMethodv4.h>
#include <itkLinearInterpolateImageFunction.h>
#include <itkRegistrationParameterScalesFromPhysicalShift.h>
#include <itkRegularStepGradientDescentOptimizerv4.h>
#include <itkResampleImageFilter.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "ct4d/ingest.hpp"

namespace ct4d::ingest {

namespace {

using Image = itk::Image<float, 3>;

/// A volume's grid in ITK's terms.
struct Grid {
  Image::SizeType size;
  Image::SpacingType spacing;
  Image::PointType origin;
  Image::DirectionType direction;
};
Grid grid_of(const Volume& v) {
  Grid g;
  for (int a = 0; a < 3; ++a) {
    g.size[a] = static_cast<itk::SizeValueType>(v.size[a]);
    g.spacing[a] = v.spacing_mm[a];
    g.origin[a] = v.origin_mm[a];
    for (int b = 0; b < 3; ++b) g.direction[a][b] = v.direction[3 * a + b];
  }
  return g;
}

Image::Pointer to_itk(const Volume& v) {
  auto im = Image::New();
  const Grid g = grid_of(v);
  Image::RegionType region;
  region.SetSize(g.size);
  im->SetRegions(region);
  im->SetSpacing(g.spacing);
  im->SetOrigin(g.origin);
  im->SetDirection(g.direction);
  im->Allocate();
  std::copy(v.data.begin(), v.data.end(), im->GetBufferPointer());
  return im;
}

/// The value the CT takes, resampled, outside its extent.
constexpr float kOutside = std::numeric_limits<float>::quiet_NaN();

/// How the resampled CT `ct` (kOutside outside its extent) meets the reference `ref`.
struct Overlap {
  double ncc = 0;       ///< Pearson correlation over the overlap's voxels where either is above the floor
  double fraction = 0;  ///< of the reference's voxels above the floor, those inside the CT's extent
};
/// region (not empty): the correlation counts only its voxels (the metric's region).
Overlap overlap(const FloatBuffer& ref, const FloatBuffer& ct, float floor, const std::vector<std::uint8_t>& region = {}) {
  double sa = 0, sb = 0, saa = 0, sbb = 0, sab = 0;
  std::size_t n = 0, body = 0, covered = 0;
  for (std::size_t i = 0; i < ref.size(); ++i) {
    const bool inside = !std::isnan(ct[i]);
    if (ref[i] > floor) ++body, covered += inside;
    if (!region.empty() && !region[i]) continue;
    if (!inside || !(ref[i] > floor || ct[i] > floor)) continue;
    sa += ref[i], sb += ct[i], saa += double(ref[i]) * ref[i], sbb += double(ct[i]) * ct[i], sab += double(ref[i]) * ct[i];
    ++n;
  }
  Overlap o;
  o.fraction = body > 0 ? double(covered) / body : 0;
  if (n < 2) return o;
  const double ca = saa - sa * sa / n, cb = sbb - sb * sb / n, cab = sab - sa * sb / n;
  o.ncc = ca > 0 && cb > 0 ? cab / std::sqrt(ca * cb) : 0;
  return o;
}

/// Fills `res.aligned` (the resampled CT, kOutside outside its extent) there from the
/// reference under the least-squares linear map of its values onto the CT's over the
/// overlap, and blends the CT into that over `seam` voxels inside the extent's edge (a
/// hard seam is an edge the restore would try to match).
void fill_outside(AlignResult& res, const Volume& fixed, int seam) {
  FloatBuffer& ct = res.aligned.data;
  double n = 0, sr = 0, sc = 0, srr = 0, src = 0;
  for (std::size_t i = 0; i < ct.size(); ++i) {
    if (std::isnan(ct[i])) continue;
    const double r = fixed.data[i], c = ct[i];
    n += 1, sr += r, sc += c, srr += r * r, src += r * c;
  }
  const double var = n > 1 ? srr - sr * sr / n : 0, cov = n > 1 ? src - sr * sc / n : 0;
  res.fill_scale = var > 0 ? cov / var : 0;
  if (!(res.fill_scale > 0 && std::isfinite(res.fill_scale))) res.fill_scale = 1, res.fill_offset_per_mm = 0;
  else res.fill_offset_per_mm = (sc - res.fill_scale * sr) / n;
  // dist: 0 outside the extent, k at k face steps from it (up to `seam`), kFar beyond.
  const std::uint8_t kFar = 255;
  std::vector<std::uint8_t> dist(ct.size(), kFar);
  for (std::size_t i = 0; i < ct.size(); ++i)
    if (std::isnan(ct[i])) dist[i] = 0, ++res.filled_voxels;
  if (res.filled_voxels == 0) return;
  const std::int64_t nx = fixed.size[0], ny = fixed.size[1], nz = fixed.size[2];
  for (int k = 1; k <= seam; ++k)
    for (std::int64_t z = 0; z < nz; ++z)
      for (std::int64_t y = 0; y < ny; ++y)
        for (std::int64_t x = 0; x < nx; ++x) {
          const std::size_t i = static_cast<std::size_t>((z * ny + y) * nx + x);
          if (dist[i] != kFar) continue;
          auto near = [&](std::int64_t dx, std::int64_t dy, std::int64_t dz) {
            const std::int64_t a = x + dx, b = y + dy, c = z + dz;
            return a >= 0 && a < nx && b >= 0 && b < ny && c >= 0 && c < nz &&
                   dist[static_cast<std::size_t>((c * ny + b) * nx + a)] == k - 1;
          };
          if (near(-1, 0, 0) || near(1, 0, 0) || near(0, -1, 0) || near(0, 1, 0) || near(0, 0, -1) || near(0, 0, 1))
            dist[i] = static_cast<std::uint8_t>(k);
        }
  res.ct_weight = fixed;
  std::fill(res.ct_weight.data.begin(), res.ct_weight.data.end(), 1.f);
  for (std::size_t i = 0; i < ct.size(); ++i) {
    if (dist[i] == kFar) continue;
    const double mapped = res.fill_scale * fixed.data[i] + res.fill_offset_per_mm, w = dist[i] / (seam + 1.0);
    ct[i] = static_cast<float>(dist[i] == 0 ? mapped : w * ct[i] + (1 - w) * mapped);
    res.ct_weight.data[i] = static_cast<float>(w);
    res.seam_voxels += dist[i] > 0;
  }
}

/// Whether the point p lies inside v's extent (between its first and last voxel centres).
bool contains(const Volume& v, const Vec3& p) {
  const Vec3 ci = v.continuous_index(p);
  bool inside = true;
  for (int a = 0; a < 3; ++a) inside = inside && ci[a] >= 0 && ci[a] <= v.size[a] - 1;
  return inside;
}

/// cubic: ITK's cubic B-spline interpolation (its coefficients in float), the result
/// clamped at 0 (its overshoot at an edge into air is no attenuation); else linear.
FloatBuffer resample(const Image* moving, const itk::Transform<double, 3, 3>* t, const Volume& fixed, float outside, bool cubic) {
  using Resampler = itk::ResampleImageFilter<Image, Image, double>;
  auto r = Resampler::New();
  r->SetInput(moving);
  r->SetTransform(t);
  if (cubic) {
    auto b = itk::BSplineInterpolateImageFunction<Image, double, float>::New();
    b->SetSplineOrder(3);
    r->SetInterpolator(b);
  } else {
    r->SetInterpolator(itk::LinearInterpolateImageFunction<Image, double>::New());
  }
  const Grid g = grid_of(fixed);
  r->SetSize(g.size);
  r->SetOutputSpacing(g.spacing);
  r->SetOutputOrigin(g.origin);
  r->SetOutputDirection(g.direction);
  r->SetDefaultPixelValue(outside);
  r->Update();
  const float* p = r->GetOutput()->GetBufferPointer();
  FloatBuffer out(p, p + fixed.voxel_count());
  if (cubic)
    for (float& v : out)
      if (v < 0.f) v = 0.f;  // NaN (outside) stays
  return out;
}

/// Block average of v by f along every axis (the registration needs no finer grid than
/// the planning CT's own).
Volume block_average(const Volume& v, int f) {
  if (f <= 1) return v;
  Volume o;
  for (int a = 0; a < 3; ++a) {
    o.size[a] = std::max<std::int64_t>(1, v.size[a] / f);
    o.spacing_mm[a] = v.spacing_mm[a] * f;
  }
  o.direction = v.direction;
  o.origin_mm = v.world(0.5 * (f - 1), 0.5 * (f - 1), 0.5 * (f - 1));
  o.data.assign(o.voxel_count(), 0.f);
  const double inv = 1.0 / (double(f) * f * f);
  for (std::int64_t k = 0; k < o.size[2]; ++k)
    for (std::int64_t j = 0; j < o.size[1]; ++j)
      for (std::int64_t i = 0; i < o.size[0]; ++i) {
        double s = 0;
        for (int c = 0; c < f; ++c)
          for (int b = 0; b < f; ++b)
            for (int a = 0; a < f; ++a) s += v.at(i * f + a, j * f + b, k * f + c);
        o.at(i, j, k) = static_cast<float>(s * inv);
      }
  return o;
}

/// The voxels of v at or above `lo`, dilated by `margin_mm` (a box of that half-width per
/// axis, in whole voxels): 1 inside, 0 outside.
std::vector<std::uint8_t> region_of(const Volume& v, double lo, double margin_mm) {
  const std::int64_t n[3] = {v.size[0], v.size[1], v.size[2]};
  std::vector<std::uint8_t> m(v.data.size());
  for (std::size_t i = 0; i < m.size(); ++i) m[i] = v.data[i] >= lo ? 1 : 0;
  for (int a = 0; a < 3; ++a) {  // separable: the box maximum along each axis, by prefix counts
    const std::int64_t r = static_cast<std::int64_t>(std::floor(margin_mm / v.spacing_mm[a] + 1e-9));
    if (r <= 0 || n[a] < 2) continue;
    const std::int64_t st = a == 0 ? 1 : a == 1 ? n[0] : n[0] * n[1];
    std::vector<std::uint8_t> out(m.size(), 0);
    std::vector<std::int64_t> pre(static_cast<std::size_t>(n[a]) + 1);  // set voxels before t along the line
    for (std::int64_t z = 0; z < (a == 2 ? 1 : n[2]); ++z)
      for (std::int64_t y = 0; y < (a == 1 ? 1 : n[1]); ++y)
        for (std::int64_t x = 0; x < (a == 0 ? 1 : n[0]); ++x) {
          const std::int64_t base = x + n[0] * (y + n[1] * z);
          for (std::int64_t t = 0; t < n[a]; ++t)
            pre[static_cast<std::size_t>(t + 1)] = pre[static_cast<std::size_t>(t)] + m[static_cast<std::size_t>(base + t * st)];
          for (std::int64_t c = 0; c < n[a]; ++c) {
            const std::int64_t lo = std::max<std::int64_t>(0, c - r), hi = std::min(n[a], c + r + 1);
            if (pre[static_cast<std::size_t>(hi)] > pre[static_cast<std::size_t>(lo)]) out[static_cast<std::size_t>(base + c * st)] = 1;
          }
        }
    m.swap(out);
  }
  return m;
}

/// region on `v`'s grid averaged down by f (block_average's blocks): a block is in the
/// region where any of its voxels is.
std::vector<std::uint8_t> reduce_region(const std::vector<std::uint8_t>& m, const Volume& v, const Volume& reduced, int f) {
  std::vector<std::uint8_t> out(reduced.data.size(), 0);
  for (std::int64_t z = 0; z < v.size[2]; ++z)
    for (std::int64_t y = 0; y < v.size[1]; ++y)
      for (std::int64_t x = 0; x < v.size[0]; ++x) {
        if (!m[static_cast<std::size_t>(x + v.size[0] * (y + v.size[1] * z))]) continue;
        const std::int64_t a = std::min(x / f, reduced.size[0] - 1), b = std::min(y / f, reduced.size[1] - 1),
                           c = std::min(z / f, reduced.size[2] - 1);
        out[static_cast<std::size_t>(a + reduced.size[0] * (b + reduced.size[1] * c))] = 1;
      }
  return out;
}

}  // namespace

void AlignOptions::validate() const {
  auto bad = [](const char* key, double v, const char* what) {
    std::ostringstream s;
    s << v;
    throw ConfigError(std::string("align.") + key, s.str(), what);
  };
  if (levels < 1 || levels > 4) bad("levels", levels, "must be 1..4");
  if (max_iterations < 1) bad("max_iterations", max_iterations, "must be >= 1");
  if (!(sampling > 0 && sampling <= 1)) bad("sampling", sampling, "must be in (0, 1]");
  if (!(max_step_mm > 0 && std::isfinite(max_step_mm))) bad("max_step_mm", max_step_mm, "must be positive");
  if (!(max_shift_mm > 0 && std::isfinite(max_shift_mm))) bad("max_shift_mm", max_shift_mm, "must be positive");
  if (!(max_rotation_deg > 0 && std::isfinite(max_rotation_deg))) bad("max_rotation_deg", max_rotation_deg, "must be positive");
  if (!(min_correlation >= -1 && min_correlation < 1)) bad("min_correlation", min_correlation, "must be in [-1, 1)");
  if (!(min_overlap > 0 && min_overlap <= 1)) bad("min_overlap", min_overlap, "must be in (0, 1]");
  if (seam_voxels < 0 || seam_voxels > 16) bad("seam_voxels", seam_voxels, "must be 0..16");
  if (interpolation != "linear" && interpolation != "cubic")
    throw ConfigError("align.interpolation", interpolation, "must be linear or cubic");
  if (!(region_min_per_mm >= 0 && std::isfinite(region_min_per_mm))) bad("region_min_per_mm", region_min_per_mm, "must be >= 0 (1/mm)");
  if (!(region_margin_mm >= 0 && region_margin_mm <= 50)) bad("region_margin_mm", region_margin_mm, "must be in [0, 50] mm");
}

AlignResult align_rigid(const Volume& moving, const Volume& fixed, const AlignOptions& opt, const std::string& what) {
  opt.validate();
  moving.validate("align: planning CT");
  fixed.validate("align: reference");
  for (const Volume* v : {&moving, &fixed})
    for (int a = 0; a < 3; ++a)
      if (v->size[a] < 8) throw InvalidArgument("align: every axis needs at least 8 voxels");
  // The metric runs on the reference averaged down towards the CT's voxel size (and to at
  // most about 2 million voxels); the result is resampled on the reference's own grid.
  int f = 1;
  const double coarse = std::min({moving.spacing_mm[0], moving.spacing_mm[1], moving.spacing_mm[2]}),
               fine = std::max({fixed.spacing_mm[0], fixed.spacing_mm[1], fixed.spacing_mm[2]});
  while ((f + 1) * fine <= coarse + 1e-9 ||
         static_cast<double>(fixed.voxel_count()) / (double(f) * f * f) > 2e6) {
    bool fits = true;
    for (int a = 0; a < 3; ++a) fits = fits && fixed.size[a] / (f + 1) >= 16;
    if (!fits) break;
    ++f;
  }
  const Volume reduced = block_average(fixed, f);
  const Image::Pointer fi = to_itk(reduced), mi = to_itk(moving);
  // The metric's region: the reference's bone (opt.region_min_per_mm), dilated, where asked
  // and found; else its every voxel.
  AlignResult res;
  std::vector<std::uint8_t> region;
  res.region = "body";
  if (opt.region_min_per_mm > 0) {
    const std::size_t core = static_cast<std::size_t>(
        std::count_if(fixed.data.begin(), fixed.data.end(), [&](float v) { return v >= opt.region_min_per_mm; }));
    const double voxel_mm3 = fixed.spacing_mm[0] * fixed.spacing_mm[1] * fixed.spacing_mm[2];
    if (static_cast<double>(core) * voxel_mm3 < AlignOptions::kMinRegionMm3) {
      std::ostringstream s;
      s << "body (" << core << " of the reference's voxels at or above " << opt.region_min_per_mm << " /mm, less than "
        << AlignOptions::kMinRegionMm3 / 1000 << " cm^3)";
      res.region = s.str();
    } else {  // only now the dilation: a region too small to use is never built
      region = region_of(fixed, opt.region_min_per_mm, opt.region_margin_mm);
      std::ostringstream s;
      s << "voxels at or above " << opt.region_min_per_mm << " /mm and " << opt.region_margin_mm << " mm about them ("
        << core << " and " << std::count(region.begin(), region.end(), std::uint8_t{1}) << " voxels)";
      res.region = s.str();
    }
  }
  using Transform = itk::Euler3DTransform<double>;
  auto t = Transform::New();
  // The fixed image's centre is the centre of rotation. The start: the two frames as they
  // are when the reference's centre lies inside the planning CT or the CT's centre inside
  // the reference (a CT shorter than the scan), else the centres of mass.
  const Vec3 c = fixed.world(0.5 * (fixed.size[0] - 1), 0.5 * (fixed.size[1] - 1), 0.5 * (fixed.size[2] - 1));
  const Vec3 cm = moving.world(0.5 * (moving.size[0] - 1), 0.5 * (moving.size[1] - 1), 0.5 * (moving.size[2] - 1));
  if (contains(moving, c) || contains(fixed, cm)) {
    Transform::InputPointType centre;
    for (int a = 0; a < 3; ++a) centre[a] = c[a];
    t->SetCenter(centre);
    res.start = "identity";
  } else {
    using Init = itk::CenteredTransformInitializer<Transform, Image, Image>;
    auto init = Init::New();
    init->SetTransform(t);
    init->SetFixedImage(fi);
    init->SetMovingImage(mi);
    init->MomentsOn();
    init->InitializeTransform();
    res.start = "centres of mass";
  }
  const float floor = 0.3f * static_cast<float>(*std::max_element(fixed.data.begin(), fixed.data.end()));
  auto too_little = [&](double fraction, const char* when) {
    std::ostringstream s;
    s << "align: " << what << " covers a fraction " << fraction << " of the reference's body voxels " << when
      << ", below align.min_overlap " << opt.min_overlap << ": too little overlap to align reliably";
    throw InvalidArgument(s.str());
  };
  const bool cubic = opt.interpolation == "cubic";
  FloatBuffer start = resample(mi, t, fixed, kOutside, cubic);
  const Overlap before = overlap(fixed.data, start, floor);
  const double region_before = region.empty() ? before.ncc : overlap(fixed.data, start, floor, region).ncc;
  res.ncc_before = before.ncc;
  res.overlap_before = before.fraction;
  if (!(before.fraction >= opt.min_overlap)) too_little(before.fraction, "at the start");
  const auto start_parameters = t->GetParameters();

  using Metric = itk::CorrelationImageToImageMetricv4<Image, Image>;
  using Optimizer = itk::RegularStepGradientDescentOptimizerv4<double>;
  using Registration = itk::ImageRegistrationMethodv4<Image, Image, Transform>;
  auto metric = Metric::New();
  auto optimizer = Optimizer::New();
  auto reg = Registration::New();
  auto scales = itk::RegistrationParameterScalesFromPhysicalShift<Metric>::New();
  scales->SetMetric(metric);
  optimizer->SetScalesEstimator(scales);
  optimizer->SetLearningRate(opt.max_step_mm);
  optimizer->SetMinimumStepLength(1e-4);
  optimizer->SetGradientMagnitudeTolerance(1e-8);
  optimizer->SetRelaxationFactor(0.5);
  optimizer->SetNumberOfIterations(static_cast<itk::SizeValueType>(opt.max_iterations));
  optimizer->SetReturnBestParametersAndValue(true);
  using MaskImage = itk::Image<unsigned char, 3>;
  using Mask = itk::ImageMaskSpatialObject<3>;
  Mask::Pointer mask;
  if (!region.empty()) {
    const std::vector<std::uint8_t> r = reduce_region(region, fixed, reduced, f);
    auto mimg = MaskImage::New();
    mimg->SetRegions(fi->GetLargestPossibleRegion());
    mimg->SetSpacing(fi->GetSpacing());
    mimg->SetOrigin(fi->GetOrigin());
    mimg->SetDirection(fi->GetDirection());
    mimg->Allocate();
    std::copy(r.begin(), r.end(), mimg->GetBufferPointer());
    mask = Mask::New();
    mask->SetImage(mimg);
    mask->Update();
    metric->SetFixedImageMask(mask);
  }
  reg->SetMetric(metric);
  reg->SetOptimizer(optimizer);
  reg->SetFixedImage(fi);
  reg->SetMovingImage(mi);
  reg->SetInitialTransform(t);
  reg->InPlaceOn();
  Registration::ShrinkFactorsArrayType shrink;
  Registration::SmoothingSigmasArrayType sigma;
  shrink.SetSize(static_cast<unsigned>(opt.levels));
  sigma.SetSize(static_cast<unsigned>(opt.levels));
  for (int l = 0; l < opt.levels; ++l) {
    shrink[static_cast<unsigned>(l)] = 1u << (opt.levels - 1 - l);
    sigma[static_cast<unsigned>(l)] = opt.levels - 1 - l;
  }
  reg->SetNumberOfLevels(static_cast<itk::SizeValueType>(opt.levels));
  reg->SetShrinkFactorsPerLevel(shrink);
  reg->SetSmoothingSigmasPerLevel(sigma);
  reg->SetSmoothingSigmasAreSpecifiedInPhysicalUnits(false);
  reg->SetMetricSamplingStrategy(opt.sampling < 1 ? Registration::MetricSamplingStrategyEnum::RANDOM
                                                  : Registration::MetricSamplingStrategyEnum::NONE);
  reg->SetMetricSamplingPercentage(opt.sampling);
  reg->MetricSamplingReinitializeSeed(static_cast<int>(opt.seed));
  try {
    reg->Update();
  } catch (const itk::ExceptionObject& e) {
    throw InvalidArgument(std::string("align: the registration failed: ") + e.GetDescription());
  }
  res.iterations = static_cast<int>(optimizer->GetCurrentIteration());
  res.stop = optimizer->GetStopConditionDescription();
  res.aligned = fixed;
  res.aligned.data = resample(mi, t, fixed, kOutside, cubic);
  const Overlap after = overlap(fixed.data, res.aligned.data, floor);
  res.ncc_after = after.ncc;
  res.overlap_after = after.fraction;
  const double region_after = region.empty() ? after.ncc : overlap(fixed.data, res.aligned.data, floor, region).ncc;
  res.region_ncc_before = region_before;
  res.region_ncc_after = region_after;
  if (!(region_after >= region_before)) {
    // Already aligned to within the metric's sampling noise: the start is kept (judged
    // over the metric's own region).
    res.stop += "; the start correlated better (" + std::to_string(region_before) + " against " + std::to_string(region_after) +
                ") and was kept";
    res.region_ncc_after = region_before;
    t->SetParameters(start_parameters);
    res.aligned.data = std::move(start);
    res.ncc_after = res.ncc_before;
    res.overlap_after = res.overlap_before;
  }
  const auto p = t->GetParameters();  // angle x, y, z (rad), translation x, y, z (mm)
  for (int a = 0; a < 3; ++a) {
    res.rotation_rad[a] = p[a];
    res.translation_mm[a] = p[3 + a];
    res.centre_mm[a] = t->GetCenter()[a];
  }
  double shift = 0, rot = 0;
  for (int a = 0; a < 3; ++a) shift += res.translation_mm[a] * res.translation_mm[a], rot = std::max(rot, std::abs(res.rotation_rad[a]));
  shift = std::sqrt(shift);
  rot *= 180 / kPi;
  if (!(res.overlap_after >= opt.min_overlap)) too_little(res.overlap_after, "after alignment");
  std::ostringstream why;
  if (!std::isfinite(res.ncc_after) || res.ncc_after < opt.min_correlation)
    why << "correlation with the reference " << res.ncc_after << " after alignment is below align.min_correlation "
        << opt.min_correlation;
  else if (shift > opt.max_shift_mm)
    why << "shift " << shift << " mm exceeds align.max_shift_mm " << opt.max_shift_mm;
  else if (rot > opt.max_rotation_deg)
    why << "rotation " << rot << " degrees exceeds align.max_rotation_deg " << opt.max_rotation_deg;
  if (!why.str().empty()) throw InvalidArgument("align: " + why.str() + ": " + what + " does not match this scan");
  fill_outside(res, fixed, opt.seam_voxels);
  return res;
}

}  // namespace ct4d::ingest
