// The ct4d command line: the only translation unit that includes CLI11. Each
// subcommand block declares its options into a plain struct and registers a runner;
// the work lives in cmd_*.cpp (declared in commands.hpp).
#include "cli.hpp"

#include <CLI/CLI.hpp>

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "log.hpp"

namespace ct4d::pipeline {

namespace {

struct GlobalOptions {
  std::string config;
  std::vector<std::string> sets;
  std::string device;
  int threads = -1;
  bool log_json = false;
};

using Runner = std::function<int(const Context&)>;

Context make_context(const GlobalOptions& g) {
  Context ctx;
  init_logging(g.log_json, "info");  // so that settings errors already log in the asked format
  if (!g.config.empty()) ctx.settings.load_yaml_file(g.config);
  for (const auto& a : g.sets) ctx.settings.set_assignment(a, "--set");
  if (!g.device.empty()) ctx.settings.set("device", g.device, "--device");
  if (g.threads >= 0) ctx.settings.set("threads", std::to_string(g.threads), "--threads");
  if (g.log_json) ctx.settings.set("log.json", "true", "--log-json");
  init_logging(ctx.settings.get_bool("log.json"), ctx.settings.get_string("log.level"));
  set_cpu_threads(static_cast<int>(ctx.settings.get_int("threads")));
  ctx.device = resolve_device(parse_device(ctx.settings.get_string("device")));
  return ctx;
}

}  // namespace

int run_cli(int argc, char** argv) {
  CLI::App app{"ct4d: 4D cone-beam CT for image-guided radiotherapy.\n"
               "Ingests an on-board-imager acquisition, sorts it by breathing phase and reconstructs\n"
               "one CT volume per phase."};
  app.set_version_flag("--version", std::string("ct4d ") + CT4D_VERSION);
  app.require_subcommand(1);
  app.fallthrough();
  GlobalOptions g;
  app.add_option("--config", g.config, "YAML settings file (config/default.yaml documents every setting)");
  app.add_option("--set", g.sets, "override one setting: key=value (repeatable)");
  app.add_option("--device", g.device, "compute backend: auto|cpu|cuda (auto uses CUDA when a device answers)");
  app.add_option("--threads", g.threads, "CPU threads (0 = all)")->check(CLI::NonNegativeNumber);
  app.add_flag("--log-json", g.log_json, "log JSON lines instead of text (for the service)");

  std::map<CLI::App*, Runner> runners;

  // --- config --------------------------------------------------------------------
  {
    auto* c = app.add_subcommand("config", "print the effective settings (defaults, --config, --set) and their origin");
    runners[c] = [](const Context& ctx) { return run_config_show(ctx); };
  }
  // --- devices -------------------------------------------------------------------
  {
    auto* c = app.add_subcommand("devices", "print the CUDA devices the runtime reports, as JSON");
    runners[c] = [](const Context& ctx) { return run_devices(ctx); };
  }

  // --- ingest --------------------------------------------------------------------
  auto ingest_args = std::make_shared<IngestArgs>();
  {
    auto* c = app.add_subcommand("ingest", "read an acquisition folder (HND/HNC/XIM/DICOM projections, acquisition XML, "
                                           "RPM trace, planning CT) into projections.mha, geometry.xml, trace.csv, "
                                           "views.csv and manifest.json");
    c->add_option("acquisition", ingest_args->acquisition, "acquisition folder")->required();
    c->add_option("--out", ingest_args->out, "output folder")->required();
    c->add_flag("--force", ingest_args->force, "replace the output folder if it exists");
    runners[c] = [ingest_args](const Context& ctx) { return run_ingest(ctx, *ingest_args); };
  }
  // --- info ----------------------------------------------------------------------
  auto info_args = std::make_shared<InfoArgs>();
  {
    auto* c = app.add_subcommand("info", "print the header of an HND, HNC, XIM, VXP, DAT, DICOM or acquisition XML file as JSON");
    c->add_option("file", info_args->file, "the file")->required();
    runners[c] = [info_args](const Context& ctx) { return run_info(ctx, *info_args); };
  }

  // --- phantom -------------------------------------------------------------------
  auto phantom_args = std::make_shared<PhantomArgs>();
  {
    auto* c = app.add_subcommand("phantom", "write the synthetic 4D breathing thorax as an OBI acquisition folder (HND, "
                                            "acquisition XML, RPM VXP, planning CT, optional cine 4D-CT) with ground truth");
    c->add_option("--preset", phantom_args->preset, "tiny|small|clinical|few-views|short-arc|large-motion|low-dose|"
                                                    "truncation|bad-pixels|irregular|half-fan")
        ->capture_default_str();
    c->add_option("--out", phantom_args->out, "output folder (must not exist)");
    c->add_option("--seed", phantom_args->seed, "random seed (same seed, same acquisition)");
    c->add_option("--set", phantom_args->sets, "phantom setting key=value (repeatable; --list shows the keys); "
                                               "global --set goes before the subcommand");
    c->add_flag("--force", phantom_args->force, "replace the output folder if it exists");
    c->add_flag("--list", phantom_args->list, "list presets and setting keys");
    runners[c] = [phantom_args](const Context& ctx) { return run_phantom(ctx, *phantom_args); };
  }

  // --- sort ----------------------------------------------------------------------
  auto sort_args = std::make_shared<SortArgs>();
  {
    auto* c = app.add_subcommand("sort", "breathing phase, amplitude and bin per projection of an ingested folder "
                                         "(phases.csv, sort.png, sort.json; sorting.* settings)");
    c->add_option("input", sort_args->input, "ingested folder (views.csv, projections.mha, geometry.xml, trace.csv)")
        ->required();
    c->add_option("--out", sort_args->out, "output folder (default: the input folder)");
    c->add_option("--signal", sort_args->signal, "auto|rpm|row-pca|body-area|shroud (overrides sorting.signal)")
        ->check(CLI::IsMember({"auto", "rpm", "row-pca", "body-area", "shroud"}));
    c->add_flag("--force", sort_args->force, "replace a sorting already in the output folder");
    c->add_option("--cine", sort_args->cine, "cine 4D-CT folder (DICOM CT images): also sort it into phase volumes");
    c->add_flag(
        "--cine-only", sort_args->cine_only,
        "with --cine: only the cine 4D-CT's phase volumes, in the bins and phases of the sorting already in the "
        "output folder (its sort.json)");
    runners[c] = [sort_args](const Context& ctx) { return run_sort(ctx, *sort_args); };
  }

  // --- fdk -----------------------------------------------------------------------
  auto fdk_args = std::make_shared<FdkArgs>();
  {
    auto* c = app.add_subcommand("fdk", "FDK reconstruction of an ingested folder: the full scan, or one phase bin "
                                        "(grid and filter: fdk.* settings)");
    c->add_option("input", fdk_args->input, "ingested folder (projections.mha, geometry.xml)")->required();
    c->add_option("--out", fdk_args->out, "output volume (.mha or .nrrd)")->required();
    c->add_option("--phases", fdk_args->phases, "phase table CSV (index and bin columns), for --phase");
    auto* phase = c->add_option("--phase", fdk_args->phase, "phase bin to reconstruct (needs --phases); default: every view");
    c->add_option("--field", fdk_args->fields,
                  "K=DVF (repeatable, with --phases and no --phase): motion-compensated FDK of the views of the bins "
                  "given, each backprojected through the inverse of its bin's restore field, on the fields' grid");
    c->add_flag("--force", fdk_args->force, "replace the output file if it exists");
    runners[c] = [fdk_args, phase](const Context& ctx) {
      fdk_args->phase_set = phase->count() > 0;
      return run_fdk(ctx, *fdk_args);
    };
  }

  // --- align ---------------------------------------------------------------------
  auto align_args = std::make_shared<AlignArgs>();
  {
    auto* c =
        app.add_subcommand("align",
                           "rigidly align the planning CT, or one phase of a planning 4D-CT, onto the full-scan "
                           "FDK and resample it on its grid (the prior of restore.prior planning-ct or "
                           "planning-4dct; align.* settings); writes the volume and its transform JSON beside it");
    c->add_option("--ct", align_args->ct,
                  "planning CT volume (.mha/.nrrd, 1/mm: ingested/planning_ct.mha), or a phase "
                  "volume of a planning 4D-CT (HU: cine_phase_NN.mha of ct4d sort --cine)")
        ->required();
    c->add_option("--reference", align_args->reference, "the full-scan FDK (.mha/.nrrd, 1/mm)")->required();
    c->add_option("--out", align_args->out, "aligned CT on the reference's grid (.mha or .nrrd)")->required();
    c->add_flag("--force", align_args->force, "replace existing outputs");
    runners[c] = [align_args](const Context& ctx) { return run_align(ctx, *align_args); };
  }
  // --- restore -------------------------------------------------------------------
  auto restore_args = std::make_shared<RestoreArgs>();
  {
    auto* c = app.add_subcommand("restore", "deform the prior onto one phase bin's views (cubic B-spline field by nonlinear "
                                            "conjugate gradient; restore.* settings); writes the volume, its summary JSON "
                                            "and optionally the field");
    c->add_option("input", restore_args->input, "ingested folder (projections.mha, geometry.xml)")->required();
    c->add_option("--phases", restore_args->phases, "phase table CSV (index and bin columns)")->required();
    c->add_option("--phase", restore_args->phase, "phase bin to restore")->required();
    c->add_option("--prior", restore_args->prior, "prior volume (.mha/.nrrd, 1/mm), e.g. the full-scan FDK")->required();
    c->add_option("--out", restore_args->out, "restored volume (.mha or .nrrd)")->required();
    c->add_option("--dvf", restore_args->dvf, "displacement field of the phase (3-component .mha, mm, LPS)");
    c->add_flag("--force", restore_args->force, "replace existing outputs");
    runners[c] = [restore_args](const Context& ctx) { return run_restore(ctx, *restore_args); };
  }

  // --- export --------------------------------------------------------------------
  auto export_args = std::make_shared<ExportArgs>();
  {
    auto* c = app.add_subcommand("export", "write phase volumes (and the prior) as DICOM CT series: one study, one frame "
                                           "of reference, one series per phase");
    c->add_option("phases", export_args->phases,
                  "phase volumes written by ct4d fdk --phase or ct4d restore (.mha/.nrrd, 1/mm), any order: each "
                  "carries its bin")->required();
    c->add_option("--prior", export_args->prior, "full-scan prior volume, exported as series \"CT prior\"");
    c->add_option("--out", export_args->out, "output folder (must not exist)")->required();
    c->add_option("--patient-id", export_args->patient_id,
                  "Patient ID: needed when the acquisition had no planning CT, else must agree with it");
    c->add_option("--patient-name", export_args->patient_name, "Patient's Name (DICOM PN, e.g. LAST^FIRST), as --patient-id");
    c->add_option("--study-uid", export_args->study_uid, "Study Instance UID, as --patient-id");
    c->add_option("--frame-of-reference-uid", export_args->frame_of_reference_uid,
                  "Frame of Reference UID shared by every series, as --patient-id");
    c->add_flag("--phantom", export_args->phantom,
                "no planning CT: write the phantom's identity (CT4D-PHANTOM) with a new study and frame of reference");
    c->add_option("--dvf", export_args->dvfs,
                  "BIN=FILE: the displacement field of phase BIN (ct4d restore --dvf), written as a DICOM Deformable "
                  "Spatial Registration object and MHA in reg/ (repeatable)")
        ->allow_extra_args(false);
    c->add_option("--send", export_args->send, "send every series to this node of send.nodes once written (repeatable)")
        ->allow_extra_args(false);
    c->add_option("--outbox", export_args->outbox, "outbox folder for --send (default: send.outbox, else OUT's sibling outbox/)");
    c->add_option("--hu-reference", export_args->hu_reference,
                  "full-scan prior whose air and tissue peaks set the HU map (export.hu_calibration data) when --prior "
                  "is not given");
    c->add_option("--hu-planning-ct", export_args->hu_planning_ct,
                  "the planning CT aligned onto the prior (ct4d align): export.hu_calibration planning-ct fits the HU map "
                  "to its HU inside the body");
    runners[c] = [export_args](const Context& ctx) { return run_export(ctx, *export_args); };
  }
  // --- send ----------------------------------------------------------------------
  auto send_args = std::make_shared<SendArgs>();
  {
    auto* c = app.add_subcommand("send", "C-STORE the series of an export folder to configured nodes (send.*), through "
                                         "the outbox; or --retry what the outbox holds");
    c->add_option("export", send_args->export_dir, "export folder (written by ct4d export)");
    c->add_option("--to", send_args->to, "node name of send.nodes (repeatable)")->allow_extra_args(false);
    c->add_flag("--retry", send_args->retry, "deliver every series waiting in the outbox");
    c->add_option("--outbox", send_args->outbox, "outbox folder (default: send.outbox, else the export's sibling outbox/)");
    runners[c] = [send_args](const Context& ctx) { return run_send(ctx, *send_args); };
  }
  auto send_status_args = std::make_shared<SendStatusArgs>();
  {
    auto* c = app.add_subcommand("send-status", "print what waits in an outbox and what was delivered");
    c->add_option("outbox", send_status_args->outbox, "outbox folder")->required();
    c->add_flag("--json", send_status_args->json, "print JSON");
    runners[c] = [send_status_args](const Context& ctx) { return run_send_status(ctx, *send_status_args); };
  }

  // --- run ----------------------------------------------------------------------
  auto run_args = std::make_shared<RunArgs>();
  {
    auto* c = app.add_subcommand("run", "every stage of one acquisition: ingest, sort, full-scan FDK (the prior), per "
                                        "phase FDK, restore and DICOM export to OUT/dicom/phase_NN, and OUT/report.json; "
                                        "the work folder keeps each stage's result with a record, so a run resumes and "
                                        "redoes only what changed");
    c->add_option("acquisition", run_args->acquisition, "acquisition folder")->required();
    c->add_option("--out", run_args->out, "output folder (dicom/phase_NN, report.json)")->required();
    c->add_option("--work", run_args->work, "work folder (default: OUT/work)");
    c->add_option("--phantom-truth", run_args->truth,
                  "a ct4d phantom's truth folder: FDK on its grid, quality against it in the report (default: ACQ/truth "
                  "when it holds truth.json)");
    c->add_option("--devices", run_args->devices,
                  "phase workers, one per item: cpu, cuda (every visible GPU), cuda:N; e.g. cuda:0,cuda:1, cpu,cpu or "
                  "cuda:0,cuda:0,cuda:0 (three sharing one card: I/O overlaps compute) "
                  "(default: every GPU with --device cuda, else one CPU worker)");
    c->add_flag("--phantom", run_args->phantom,
                "no planning CT: export with the phantom's identity (CT4D-PHANTOM), one new study for the run");
    c->add_flag("--prepare-only", run_args->prepare_only,
                "ingest, sort and the prior only; the phases then as separate tasks (`ct4d rerun WORK --phase K`, e.g. "
                "a Slurm job array: docs/cluster.md)");
    runners[c] = [run_args](const Context& ctx) { return run_run(ctx, *run_args); };
  }
  // --- rerun ----------------------------------------------------------------------
  auto rerun_args = std::make_shared<RerunArgs>();
  {
    auto* c = app.add_subcommand("rerun", "redo one phase's restore and export of an earlier `ct4d run` with changed "
                                          "restore.* settings, reusing its ingest, sorting and prior");
    c->add_option("work", rerun_args->work, "work folder of the run")->required();
    c->add_option("--phase", rerun_args->phase, "phase bin to redo")->required();
    c->add_option("--set", rerun_args->sets, "restore setting key=value (repeatable)");
    c->add_flag("--force", rerun_args->force, "redo the restore even when its settings did not change");
    runners[c] = [rerun_args](const Context& ctx) { return run_rerun(ctx, *rerun_args); };
  }

  // --- watch --------------------------------------------------------------------
  auto watch_args = std::make_shared<WatchArgs>();
  {
    auto* c = app.add_subcommand("watch", "the watch-folder service: each complete acquisition of INBOX claimed, run "
                                          "(ct4d run) into OUT/ACQ, journaled, moved to INBOX/.ct4d/done or quarantine");
    c->add_option("inbox", watch_args->inbox, "inbox folder: one acquisition folder each")->required();
    c->add_option("--out", watch_args->out, "output folder: OUT/ACQ per acquisition, OUT/journal.jsonl, OUT/logs")->required();
    c->add_option("--name", watch_args->name, "this service's name (its claim folder; a restart resumes its claims)")
        ->capture_default_str();
    c->add_option("--marker", watch_args->marker, "file that marks an acquisition complete (empty: none)")->capture_default_str();
    c->add_option("--expect-views", watch_args->expect_views,
                  "also complete with this many projection files (HND/HNC/XIM) and no change for --quiet-s");
    c->add_option("--quiet-s", watch_args->quiet_s, "seconds without a change (with --expect-views)")->capture_default_str();
    c->add_option("--poll-s", watch_args->poll_s, "seconds between looks at the inbox")->capture_default_str();
    c->add_flag("--once", watch_args->once, "process what is complete, then exit (for a timer)");
    c->add_flag("--phantom", watch_args->phantom, "passed to ct4d run: no planning CT, the phantom's identity");
    runners[c] = [watch_args](const Context& ctx) { return run_watch(ctx, *watch_args); };
  }

  // --- bench --------------------------------------------------------------------
  auto bench_args = std::make_shared<BenchArgs>();
  {
    auto* c = app.add_subcommand("bench", "speed against error on the phantom: a named case's sweep (FDK binning, voxel "
                                          "size, views; restore levels, iterations, mu) timed and compared with the truth, "
                                          "beside plastimatch and RTK; bench.csv, bench.md, bench.png");
    c->add_option("--case", bench_args->case_name, "case name (--list shows them)");
    c->add_option("--out", bench_args->out, "output folder (default: bench-CASE)");
    c->add_option("--results", bench_args->results, "RESULTS.md to update: the case's generated block, the old one "
                                                     "moved to its history");
    c->add_flag("--force", bench_args->force, "replace the output folder if it exists");
    c->add_flag("--list", bench_args->list, "list the cases");
    runners[c] = [bench_args](const Context& ctx) { return run_bench(ctx, *bench_args); };
  }

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // Help and version exit 0; every usage error is a configuration error (2), never
    // CLI11's own codes (100 and up).
    return app.exit(e) == 0 ? 0 : 2;
  }
  for (auto& [sub, run] : runners)
    if (sub->parsed()) return run(make_context(g));
  return 2;
}

}  // namespace ct4d::pipeline
