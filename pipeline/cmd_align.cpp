// `ct4d align`: the planning CT rigidly aligned onto the full-scan cone-beam image and
// resampled on its grid, the prior of a planning-CT restore (restore.prior planning-ct).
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

namespace fs = std::filesystem;

namespace ct4d::pipeline {

ingest::AlignOptions align_options(const Settings& s) {
  ingest::AlignOptions o;
  o.sampling = s.get_double("align.sampling");
  o.max_shift_mm = s.get_double("align.max_shift_mm");
  o.max_rotation_deg = s.get_double("align.max_rotation_deg");
  o.min_correlation = s.get_double("align.min_correlation");
  o.validate();
  return o;
}

int run_align(const Context& ctx, const AlignArgs& args) {
  require_input("--ct", args.ct, false);
  require_input("--reference", args.reference, false);
  const std::vector<std::string> inputs{args.ct, args.reference};
  const fs::path out = check_output_file("--out", args.out, args.force, {".mha", ".nrrd"}, inputs);
  const fs::path json_path = fs::path(out).replace_extension(".json");
  check_output_file("--out (its summary)", json_path.string(), args.force, {".json"}, inputs);
  const ingest::AlignOptions o = align_options(ctx.settings);
  const Volume ct = read_volume(args.ct), ref = read_volume(args.reference);
  ingest::AlignResult r;
  try {
    r = ingest::align_rigid(ct, ref, o);
  } catch (const InvalidArgument& e) {
    throw InputError(args.ct, "alignment onto", args.reference, e.what());
  }
  write_volume(out.string(), r.aligned, {{"ct4d_kind", "planning-ct"}, {"ct4d_aligned_onto", fs::path(args.reference).filename().string()}});
  nlohmann::ordered_json j;
  j["kind"] = "planning CT aligned";
  j["ct"] = args.ct;
  j["reference"] = args.reference;
  j["start"] = r.start;
  j["rotation_deg"] = {r.rotation_rad[0] * 180 / kPi, r.rotation_rad[1] * 180 / kPi, r.rotation_rad[2] * 180 / kPi};
  j["translation_mm"] = {r.translation_mm[0], r.translation_mm[1], r.translation_mm[2]};
  j["centre_mm"] = {r.centre_mm[0], r.centre_mm[1], r.centre_mm[2]};
  j["map"] = "reference point x -> R (x - centre) + centre + translation in the CT; R rotates about x, then y, then z";
  j["ncc_before"] = r.ncc_before;
  j["ncc_after"] = r.ncc_after;
  j["iterations"] = r.iterations;
  j["stop"] = r.stop;
  write_file_atomic(json_path.string(), j.dump(1) + "\n");
  char buf[320];
  std::snprintf(buf, sizeof buf,
                "align: planning CT onto %s: shift (%.2f, %.2f, %.2f) mm, rotation (%.2f, %.2f, %.2f) deg, correlation %.3f -> %.3f; "
                "wrote %s",
                args.reference.c_str(), r.translation_mm[0], r.translation_mm[1], r.translation_mm[2], r.rotation_rad[0] * 180 / kPi,
                r.rotation_rad[1] * 180 / kPi, r.rotation_rad[2] * 180 / kPi, r.ncc_before, r.ncc_after, out.string().c_str());
  log_info(buf);
  return 0;
}

}  // namespace ct4d::pipeline
