// Cine 4D-CT: the body-area signal per image, its curve per couch position, and the
// sorting of the images into phase volumes.

#include <algorithm>
#include <cmath>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <tuple>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/sorting.hpp"
#include "util.hpp"

namespace ct4d::sorting {

std::int64_t cine_body_pixels(const CineImage& img, const CineOptions& opt) {
  if (img.nx <= 0 || img.ny <= 0 || static_cast<std::int64_t>(img.hu.size()) != img.nx * img.ny)
    throw InputError(img.file, "pixel data", std::to_string(img.hu.size()),
                     "expected " + std::to_string(img.nx) + " x " + std::to_string(img.ny) + " values");
  cv::Mat mask(static_cast<int>(img.ny), static_cast<int>(img.nx), CV_8U);
  for (std::int64_t j = 0; j < img.ny; ++j) {
    auto* m = mask.ptr<unsigned char>(static_cast<int>(j));
    for (std::int64_t i = 0; i < img.nx; ++i) {
      const float v = img.hu[j * img.nx + i];
      m[i] = (std::isfinite(v) && v > opt.threshold_hu) ? 255 : 0;
    }
  }
  const double px = std::max(1e-6, std::min(img.pixel_spacing_mm[0], img.pixel_spacing_mm[1]));
  const int r = static_cast<int>(std::lround(opt.open_radius_mm / px));
  if (r > 0)
    cv::morphologyEx(mask, mask, cv::MORPH_OPEN,
                     cv::getStructuringElement(cv::MORPH_ELLIPSE, cv::Size(2 * r + 1, 2 * r + 1)));
  // The body outline: the outer contours (the largest and any at least 5% of it), filled,
  // so the lungs inside count.
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(mask, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  if (contours.empty()) return 0;
  std::vector<double> areas;
  double amax = 0;
  for (const auto& c : contours) {
    areas.push_back(std::abs(cv::contourArea(c)));
    amax = std::max(amax, areas.back());
  }
  cv::Mat body = cv::Mat::zeros(mask.size(), CV_8U);
  for (std::size_t i = 0; i < contours.size(); ++i)
    if (areas[i] >= 0.05 * amax) cv::drawContours(body, contours, static_cast<int>(i), cv::Scalar(255), cv::FILLED);
  return cv::countNonZero(body);
}

BreathingSignal cine_body_area_signal(std::vector<CineImage>& images, const CineOptions& opt) {
  if (images.empty()) throw InvalidArgument("cine_body_area_signal: no images");
  // Couch positions from time gaps when not given.
  std::vector<std::size_t> order(images.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::sort(order.begin(), order.end(),
            [&](std::size_t a, std::size_t b) { return images[a].acquisition_time_s < images[b].acquisition_time_s; });
  bool need = false;
  for (const auto& im : images) need |= im.couch_position < 0;
  if (need) {
    int cp = 0;
    for (std::size_t k = 0; k < order.size(); ++k) {
      if (k > 0 && images[order[k]].acquisition_time_s - images[order[k - 1]].acquisition_time_s > opt.couch_gap_s)
        ++cp;
      images[order[k]].couch_position = cp;
    }
  }
  std::vector<double> area(images.size());
  parallel_for(static_cast<std::int64_t>(images.size()), [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t i = b; i < e; ++i) area[i] = static_cast<double>(cine_body_pixels(images[i], opt));
  });
  // One curve per slice location (within a couch position), mean set to zero.
  std::map<std::pair<int, long long>, std::vector<std::size_t>> curves;
  for (std::size_t i = 0; i < images.size(); ++i)
    curves[{images[i].couch_position, std::llround(images[i].slice_location_mm * 100)}].push_back(i);
  std::vector<double> zero_mean(images.size(), 0.0);
  for (auto& [key, idx] : curves) {
    double m = 0;
    for (std::size_t i : idx) m += area[i];
    m /= idx.size();
    for (std::size_t i : idx) zero_mean[i] = area[i] - m;
  }
  // Average over the slices acquired together: same couch position, same time (1 ms).
  std::map<std::pair<int, long long>, std::pair<double, int>> at_time;
  for (std::size_t i = 0; i < images.size(); ++i) {
    auto& a = at_time[{images[i].couch_position, std::llround(images[i].acquisition_time_s * 1000)}];
    a.first += zero_mean[i];
    a.second += 1;
  }
  std::vector<std::tuple<double, double, int>> tp;
  for (const auto& [key, a] : at_time) tp.emplace_back(key.second / 1000.0, a.first / a.second, key.first);
  std::sort(tp.begin(), tp.end());
  std::vector<std::pair<double, double>> pts;
  std::vector<int> pt_couch;
  for (const auto& [tt, vv, cp] : tp) {
    pts.push_back({tt, vv});
    pt_couch.push_back(cp);
  }
  BreathingSignal s;
  s.source = "cine-body-area";
  s.unit = "pixels";
  s.clock = "cine acquisition time";
  for (const auto& p : pts) {
    s.time_s.push_back(p.first);
    s.value.push_back(p.second);
  }
  s.flags.assign(s.size(), 0);
  // Each couch position is its own segment: its first sample carries kSignalGap.
  for (std::size_t i = 1; i < pts.size(); ++i)
    if (pt_couch[i] != pt_couch[i - 1]) s.flags[i] |= kSignalGap;
  return s;
}

std::vector<Volume> cine_phase_volumes(const std::vector<CineImage>& images, const BreathingModel& m, int bins,
                                       PhaseMethod method, std::vector<std::vector<std::int64_t>>* chosen) {
  if (images.empty()) throw InvalidArgument("cine_phase_volumes: no images");
  if (bins < 1) throw ConfigError("sorting.bins", std::to_string(bins), ">= 1 expected");
  std::vector<long long> locs;
  for (const auto& im : images) locs.push_back(std::llround(im.slice_location_mm * 100));
  std::sort(locs.begin(), locs.end());
  locs.erase(std::unique(locs.begin(), locs.end()), locs.end());
  const auto& ref = images.front();
  for (const auto& im : images)
    if (im.nx != ref.nx || im.ny != ref.ny)
      throw InputError(im.file, "size", std::to_string(im.nx) + "x" + std::to_string(im.ny),
                       "cine images differ in size from " + ref.file);
  std::vector<double> phase(images.size());
  for (std::size_t i = 0; i < images.size(); ++i) phase[i] = phase_at(m, images[i].acquisition_time_s, method);
  std::vector<Volume> out;
  if (chosen) chosen->assign(bins, std::vector<std::int64_t>(locs.size(), -1));
  const double dz = locs.size() > 1 ? (locs[1] - locs[0]) / 100.0 : 1.0;
  for (int b = 0; b < bins; ++b) {
    const double centre = (b + 0.5) / bins;
    Volume v(ref.nx, ref.ny, static_cast<std::int64_t>(locs.size()),
             {ref.pixel_spacing_mm[0], ref.pixel_spacing_mm[1], dz},
             {ref.origin_mm[0], ref.origin_mm[1], locs.front() / 100.0}, 0.f);
    for (std::size_t k = 0; k < locs.size(); ++k) {
      std::int64_t best = -1;
      double bd = 1e9;
      for (std::size_t i = 0; i < images.size(); ++i) {
        if (std::llround(images[i].slice_location_mm * 100) != locs[k] || !std::isfinite(phase[i])) continue;
        double d = std::abs(phase[i] - centre);
        d = std::min(d, 1.0 - d);
        if (d < bd) {
          bd = d;
          best = static_cast<std::int64_t>(i);
        }
      }
      if (best < 0)
        throw InputError(images.front().file, "slice location", std::to_string(locs[k] / 100.0),
                         "no image with a known phase at this location");
      if (chosen) (*chosen)[b][k] = best;
      std::copy(images[best].hu.begin(), images[best].hu.end(), v.data.begin() + k * ref.nx * ref.ny);
    }
    out.push_back(std::move(v));
  }
  return out;
}

}  // namespace ct4d::sorting
