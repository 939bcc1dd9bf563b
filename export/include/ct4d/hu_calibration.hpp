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
  std::string method;               ///< "fixed", "data" or "planning-ct"
  double air_mu = 0, tissue_mu = 0; ///< the attenuations pinned to -1000 HU and tissue_hu (1/mm)
  double tissue_hu = 0;             ///< the HU the tissue peak is pinned to
  double air_fraction = 0, tissue_fraction = 0;  ///< data: the voxel fraction under each peak
  double fixed_tissue_hu = 0;       ///< data: the tissue peak under the fixed map (its error)
  std::int64_t fit_voxels = 0;      ///< planning-ct: voxels of the fit (inside the body, outliers trimmed)
  double fit_rms_hu = 0;            ///< planning-ct: RMS of the fit's residual over them (HU)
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

/// The map from the planning CT: HU_ct = slope mu + intercept by least squares over the
/// voxels inside the body (both images above -500 HU, the cone-beam one under the nominal
/// water value; both finite; inside the CT's extent), refit
/// once without the residuals past 3 robust sigmas (edges, breathing). `ct_aligned` is the
/// planning CT in 1/mm on `mu`'s grid (ct4d align), converted back to its HU with the same
/// `mu_water_per_mm` ingest used. Throws InvalidArgument on other grids or when fewer
/// than 1000 voxels or no positive slope remain.
/// `ct_weight` (optional, on the same grid): the aligned CT's own weight per voxel
/// (ct4d align where it filled part of the grid from the cone-beam image); only voxels of
/// weight 1 are fitted, so that the fill, itself a map of the cone-beam image, does not
/// calibrate it.
HuMap hu_map_from_planning_ct(const Volume& mu, const Volume& ct_aligned, double mu_water_per_mm,
                              const Volume* ct_weight = nullptr);

/// The volume in HU under the map.
Volume apply_hu_map(const Volume& mu, const HuMap& map);

/// One line for logs and reports: method, slope, intercept, the pinned values.
std::string describe(const HuMap& map);

}  // namespace ct4d::exporter
