// `ct4d export`: phase volumes as DICOM CT series, staged then renamed into place.
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <fstream>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/core/file_io.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace ct4d::pipeline {

namespace fs = std::filesystem;

namespace {

/// A volume with NaN or infinite voxels is not a CT: refused before anything is written,
/// naming how many and the first (voxel index and patient position).
void refuse_non_finite(const Volume& v, const std::string& file) {
  const exporter::NonFinite nf = exporter::find_non_finite(v);
  if (nf.count == 0) return;
  const auto& f = nf.first;
  const Vec3 p = v.world(static_cast<double>(f[0]), static_cast<double>(f[1]), static_cast<double>(f[2]));
  char where[160];
  std::snprintf(where, sizeof where, "the first at voxel (%lld, %lld, %lld), (%.1f, %.1f, %.1f) mm",
                static_cast<long long>(f[0]), static_cast<long long>(f[1]), static_cast<long long>(f[2]), p[0], p[1],
                p[2]);
  throw InputError(file, "voxels", std::to_string(nf.count) + " of " + std::to_string(v.voxel_count()) + " NaN or infinite",
                   std::string(where) + "; nothing exported");
}

}  // namespace

int run_export(const Context& ctx, const ExportArgs& a) {
  if (fs::exists(a.out)) throw ConfigError("--out", a.out, "exists already; export never overwrites a series");
  std::vector<std::string> inputs = a.phases;
  inputs.push_back(a.prior);
  for (const auto& p : inputs)
    if (!p.empty()) require_input(p == a.prior ? "--prior" : "phases", p, false);
  // The output folder is created (staged) before the volumes are read and converted.
  OutputFolder staged("--out", a.out, false, inputs, "export");
  const double mu_water = ctx.settings.get_double("physics.mu_water_per_mm");
  // Read and check every input before anything is written.
  std::vector<Volume> vols;
  for (const auto& p : a.phases) {
    vols.push_back(read_volume(p));
    refuse_non_finite(vols.back(), p);
  }
  for (std::size_t k = 1; k < vols.size(); ++k)
    if (!vols[k].same_grid(vols[0]))
      throw InputError(a.phases[k], "grid", "size/spacing/origin", "differs from " + a.phases[0] + "'s: phases must share one grid");
  Volume prior;
  if (!a.prior.empty()) {
    prior = read_volume(a.prior);
    refuse_non_finite(prior, a.prior);
  }

  exporter::CtSeriesOptions base;
  base.study_instance_uid = a.study_uid.empty() ? exporter::new_uid() : a.study_uid;
  base.frame_of_reference_uid = a.frame_of_reference_uid.empty() ? exporter::new_uid() : a.frame_of_reference_uid;
  base.patient_id = a.patient_id;
  base.patient_name = a.patient_name;
  {
    const std::time_t t = std::time(nullptr);
    std::tm tm{};
    gmtime_r(&t, &tm);
    char d[16], h[16];
    std::strftime(d, sizeof d, "%Y%m%d", &tm);
    std::strftime(h, sizeof h, "%H%M%S", &tm);
    base.study_date = d;
    base.study_time = h;
  }

  const fs::path staging(staged.staging());
  nlohmann::json summary;
  summary["study_instance_uid"] = base.study_instance_uid;
  summary["frame_of_reference_uid"] = base.frame_of_reference_uid;
  {
    std::int64_t clamped = 0;
    auto record = [&](const exporter::CtSeriesResult& r, const std::string& what) {
      clamped += r.clamped_voxels;
      summary["series"].push_back({{"folder", fs::path(r.dir).filename().string()},
                                   {"volume", what},
                                   {"series_instance_uid", r.series_instance_uid},
                                   {"images", r.files.size()},
                                   {"clamped_voxels", r.clamped_voxels}});
    };
    std::vector<Volume> hu;
    for (const auto& v : vols) hu.push_back(exporter::hu_from_mu(v, mu_water));
    const auto phases = exporter::write_phase_series(hu, staging.string(), base);
    for (std::size_t k = 0; k < phases.size(); ++k)
      record(phases[k], a.phases[k]);
    if (!a.prior.empty()) {
      exporter::CtSeriesOptions o = base;
      o.series_description = "CT prior (full scan)";
      o.series_number = 100;
      record(exporter::write_ct_series(exporter::hu_from_mu(prior, mu_water), (staging / "prior").string(), o), a.prior);
    }
    if (clamped > 0)
      log_info("export: " + std::to_string(clamped) +
               " voxels outside the stored HU range [-1024, 64511] were clamped (air reconstructs slightly below -1024)");
    write_file_atomic((staging / "export.json").string(), summary.dump(2) + "\n");
    staged.commit();
  }
  log_info("export: " + std::to_string(vols.size()) + " phase series" + (a.prior.empty() ? "" : " and the prior") +
           " -> " + a.out + " (study " + base.study_instance_uid + ")");
  return 0;
}

}  // namespace ct4d::pipeline
