// `ct4d align`: the planning CT, or one phase of a planning 4D-CT, rigidly aligned onto the
// full-scan cone-beam image and resampled on its grid, the prior of a planning-CT restore
// (restore.prior planning-ct, planning-4dct).
#include <cmath>
#include <cstdio>
#include <filesystem>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/ingest.hpp"
#include "log.hpp"
#include "outputs.hpp"
#include "volume_label.hpp"

namespace fs = std::filesystem;

namespace ct4d::pipeline {

ingest::AlignOptions align_options(const Settings& s) {
  ingest::AlignOptions o;
  o.sampling = s.get_double("align.sampling");
  o.max_shift_mm = s.get_double("align.max_shift_mm");
  o.max_rotation_deg = s.get_double("align.max_rotation_deg");
  o.min_correlation = s.get_double("align.min_correlation");
  o.min_overlap = s.get_double("align.min_overlap");
  if (s.get_string("align.region") == "bone")
    o.region_min_per_mm = s.get_double("physics.mu_water_per_mm") * (1 + s.get_double("align.bone_hu") / 1000);
  o.region_margin_mm = s.get_double("align.region_margin_mm");
  o.interpolation = s.get_string("align.interpolation");
  o.validate();
  return o;
}

std::string aligned_ct_weight_path(const std::string& aligned) {
  const fs::path p(aligned);
  return (p.parent_path() / (p.stem().string() + "_ct_weight" + p.extension().string())).string();
}

int run_align(const Context& ctx, const AlignArgs& args) {
  require_input("--ct", args.ct, false);
  require_input("--reference", args.reference, false);
  const std::vector<std::string> inputs{args.ct, args.reference};
  const fs::path out = check_output_file("--out", args.out, args.force, {".mha", ".nrrd"}, inputs);
  const fs::path json_path = fs::path(out).replace_extension(".json");
  check_output_file("--out (its summary)", json_path.string(), args.force, {".json"}, inputs);
  const std::string weight_path = aligned_ct_weight_path(out.string());
  check_output_file("--out (the CT's weight)", weight_path, args.force, {".mha", ".nrrd"}, inputs);
  const ingest::AlignOptions o = align_options(ctx.settings);
  Volume ct = read_volume(args.ct);
  const Volume ref = read_volume(args.reference);
  // A phase of a planning 4D-CT (ct4d sort --cine) is in HU: to 1/mm as ingest takes the
  // planning CT, and its bin carried onto the aligned volume.
  const ImageTags ct_tags = read_image_tags(args.ct);
  const auto kind = ct_tags.find("ct4d_kind");
  const bool four_d = kind != ct_tags.end() && kind->second == "cine-phase";
  CtPhase phase;
  ImageTags out_tags{{"ct4d_kind", "planning-ct"}, {"ct4d_aligned_onto", fs::path(args.reference).filename().string()}};
  if (four_d) {
    phase = ct_phase_from_tags(ct_tags, args.ct);
    const auto unit = ct_tags.find("ct4d_unit");
    const std::string u = unit == ct_tags.end() ? "" : unit->second;
    if (u != "HU") throw InputError(args.ct, "ct4d_unit", u, "a 4D-CT phase volume is expected in HU");
    ingest::mu_from_hu(ct, ctx.settings.get_double("physics.mu_water_per_mm"));
    out_tags["ct4d_kind"] = "planning-4dct";
    out_tags["ct4d_bin"] = std::to_string(phase.bin);
    out_tags["ct4d_bins"] = std::to_string(phase.bins);
  }
  const std::string what =
      four_d ? "phase bin " + std::to_string(phase.bin) + " of " + std::to_string(phase.bins) + " of the planning 4D-CT"
             : "planning CT";
  ingest::AlignResult r;
  try {
    r = ingest::align_rigid(ct, ref, o, four_d ? what : "the " + what);
  } catch (const InvalidArgument& e) {
    throw InputError(args.ct, "alignment onto", args.reference, e.what());
  }
  // The CT's weight where voxels were filled from the reference; none otherwise (a stale
  // one from an earlier alignment goes first, so that no weight of another CT is read).
  std::error_code ec;
  fs::remove(weight_path, ec);
  if (!r.ct_weight.data.empty())
    write_volume(weight_path, r.ct_weight, {{"ct4d_kind", "ct-weight"}, {"ct4d_weight_of", out.filename().string()}});
  write_volume(out.string(), r.aligned, out_tags);
  nlohmann::ordered_json j;
  j["kind"] = four_d ? "planning 4D-CT phase aligned" : "planning CT aligned";
  j["ct"] = args.ct;
  if (four_d) {
    j["phase_bin"] = phase.bin;
    j["phase_bins"] = phase.bins;
  }
  j["reference"] = args.reference;
  j["start"] = r.start;
  j["rotation_deg"] = {r.rotation_rad[0] * 180 / kPi, r.rotation_rad[1] * 180 / kPi, r.rotation_rad[2] * 180 / kPi};
  j["translation_mm"] = {r.translation_mm[0], r.translation_mm[1], r.translation_mm[2]};
  j["centre_mm"] = {r.centre_mm[0], r.centre_mm[1], r.centre_mm[2]};
  j["map"] = "reference point x -> R (x - centre) + centre + translation in the CT; R rotates about x, then y, then z";
  j["ncc_before"] = r.ncc_before;
  j["ncc_after"] = r.ncc_after;
  j["correlation_over"] = "the reference's voxels inside the CT's extent where either is above 0.3 x the reference's maximum";
  j["overlap_before"] = r.overlap_before;
  j["overlap_after"] = r.overlap_after;
  j["overlap_of"] = "the reference's body voxels (above 0.3 x its maximum) inside the CT's extent";
  const double voxels = static_cast<double>(ref.voxel_count());
  j["filled_from_reference"] = {{"voxels", r.filled_voxels},
                                {"fraction", r.filled_voxels / voxels},
                                {"seam_voxels", r.seam_voxels},
                                {"scale", r.fill_scale},
                                {"offset_per_mm", r.fill_offset_per_mm},
                                {"how", "outside the CT's extent: scale x reference + offset (the reference's values mapped "
                                        "onto the CT's by least squares over the overlap), blended linearly into the CT over "
                                        "the seam voxels inside the extent's edge"}};
  if (!r.ct_weight.data.empty()) j["filled_from_reference"]["ct_weight"] = fs::path(weight_path).filename().string();
  j["interpolation"] = o.interpolation;
  j["region"] = r.region;
  j["region_ncc_before"] = r.region_ncc_before;
  j["region_ncc_after"] = r.region_ncc_after;
  j["iterations"] = r.iterations;
  j["stop"] = r.stop;
  write_file_atomic(json_path.string(), j.dump(1) + "\n");
  char buf[800];
  std::snprintf(
      buf, sizeof buf,
      "align: %s onto %s: shift (%.2f, %.2f, %.2f) mm, rotation (%.2f, %.2f, %.2f) deg, correlation %.3f -> %.3f "
      "over the overlap (%.1f%% of the reference's body); %lld voxels (%.1f%%) outside the CT's extent filled from "
      "the reference; wrote %s",
      what.c_str(), args.reference.c_str(), r.translation_mm[0], r.translation_mm[1], r.translation_mm[2],
      r.rotation_rad[0] * 180 / kPi, r.rotation_rad[1] * 180 / kPi, r.rotation_rad[2] * 180 / kPi, r.ncc_before,
      r.ncc_after, 100 * r.overlap_after, static_cast<long long>(r.filled_voxels), 100 * r.filled_voxels / voxels,
      out.string().c_str());
  log_info(buf);
  return 0;
}

}  // namespace ct4d::pipeline
