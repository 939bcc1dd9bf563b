#pragma once
/// @file hu_calibration.hpp
/// The map from attenuation (1/mm) to HU written into every exported series. A cone-beam
/// image's attenuation scale drifts with the beam, the filter and scatter, so a fixed
/// water constant leaves soft tissue tens of HU off. From the data: the image's own air
/// and soft-tissue peaks (the histogram of the full-scan image, the prior) are pinned to
/// -1000 HU and to the soft tissue's HU (a setting: 20 by default, the mixture of muscle,
/// fat and blood that dominates a thorax, and the phantom's body); one map serves every
/// phase of the acquisition, so they stay comparable. The fixed constant stays as an option and is the fallback where the
/// peaks cannot be found (said so in `note`).

#include <string>

#include "ct4d/core/volume.hpp"

namespace ct4d::exporter {

struct HuMap {
  double slope = 0, intercept = 0;  ///< HU = slope * mu + intercept
  std::string method;               ///< "fixed" or "data"
  double air_mu = 0, tissue_mu = 0; ///< the attenuations pinned to -1000 HU and tissue_hu (1/mm)
  double tissue_hu = 0;             ///< the HU the tissue peak is pinned to
  double air_fraction = 0, tissue_fraction = 0;  ///< data: the voxel fraction under each peak
  double fixed_tissue_hu = 0;       ///< data: the tissue peak under the fixed map (its error)
  std::string note;                 ///< why the data map was not used, where it was not
  double hu(double mu) const { return slope * mu + intercept; }
};

/// HU = 1000 (mu - mu_water) / mu_water. Throws InvalidArgument unless mu_water > 0.
HuMap hu_map_fixed(double mu_water_per_mm);

/// The map from the image's air and tissue peaks: a histogram of the finite voxels in 5 HU
/// bins (of the nominal water value), smoothed; the air peak is the highest between -1200
/// and -880 HU nominal, the tissue peak the highest between -300 and +300 HU nominal, each
/// refined to a fraction of a bin. Each must hold at least `min_fraction` of the voxels
/// within 3 bins, else the fixed map is returned with the reason in `note`.
HuMap hu_map_from_data(const Volume& mu, double mu_water_nominal_per_mm, double tissue_hu = 20.0, double min_fraction = 0.005);

/// The volume in HU under the map.
Volume apply_hu_map(const Volume& mu, const HuMap& map);

/// One line for logs and reports: method, slope, intercept, the pinned values.
std::string describe(const HuMap& map);

}  // namespace ct4d::exporter
