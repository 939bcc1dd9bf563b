#pragma once
/// @file commands.hpp
/// The ct4d subcommands as plain functions: the CLI (cli.cpp, the only user of CLI11)
/// parses options into these structs and calls them. Each returns the process exit code.

#include <functional>
#include <string>
#include <vector>

#include "ct4d/core/backend.hpp"
#include "settings.hpp"

namespace ct4d::exporter {
struct DicomNode;  // ct4d/export.hpp
}

namespace ct4d::pipeline {

/// What every subcommand gets: the effective settings and the resolved device.
struct Context {
  Settings settings;
  Device device = Device::Cpu;  ///< resolved (never Auto)
  int device_index = 0;         ///< the CUDA device (one worker per device: `ct4d run --devices`)
};

// --- foundation ----------------------------------------------------------------------
/// `ct4d config`: prints the effective settings with their origin.
int run_config_show(const Context& ctx);
/// `ct4d devices`: prints what the CUDA runtime reports, as JSON.
int run_devices(const Context& ctx);

// --- ingest (ingest/) ------------------------------------------------------------------
/// `ct4d ingest ACQ --out DIR`.
struct IngestArgs {
  std::string acquisition;  ///< acquisition folder
  std::string out;          ///< output folder (written to DIR.partial, then renamed)
  bool force = false;       ///< replace an existing DIR
};
int run_ingest(const Context& ctx, const IngestArgs& args);
/// `ct4d info FILE`: the header of any supported file as JSON.
struct InfoArgs {
  std::string file;
};
int run_info(const Context& ctx, const InfoArgs& args);

// --- phantom (tests/phantom/) ---------------------------------------------------------
/// `ct4d phantom --preset NAME --out DIR [--seed N] [--set key=value ...]`.
struct PhantomArgs {
  std::string preset = "tiny";
  std::string out;                ///< acquisition folder (written to DIR.partial, then renamed)
  long long seed = -1;            ///< -1: the preset's seed
  std::vector<std::string> sets;  ///< phantom settings key=value (see --list)
  bool force = false;             ///< replace an existing DIR
  bool list = false;              ///< print presets and setting keys, then exit
};
int run_phantom(const Context& ctx, const PhantomArgs& args);

// --- sort (sorting/) ------------------------------------------------------------------
/// `ct4d sort DIR [--out DIR] [--signal auto|rpm|row-pca|body-area|shroud] [--force]`:
/// phase, amplitude and bin per projection of an ingested folder (sorting::sort_acquisition);
/// writes phases.csv, sort.png, sort.json; refuses to replace a sorting without --force.
struct SortArgs {
  std::string input;   ///< ingested folder (views.csv, projections.mha, geometry.xml, trace.csv)
  std::string out;     ///< output folder; empty: the input folder
  std::string signal;  ///< overrides sorting.signal when not empty
  std::string cine;    ///< cine 4D-CT folder (DICOM CT images): also write its phase volumes
  /// With cine: only the cine 4D-CT's phase volumes (cine_phase_NN.mha, cine_phases.csv,
  /// cine_sort.png), in the bins and by the phase method of the sorting already in the
  /// output folder (sort.json), so that its bins are numbered as that sorting's.
  bool cine_only = false;
  bool force = false;  ///< replace phases.csv, sort.json and sort.png already in the output folder
};
int run_sort(const Context& ctx, const SortArgs& args);

// --- fdk (recon/) -----------------------------------------------------------------------
/// `ct4d fdk DIR --out FILE [--phases CSV --phase K]`: FDK of an ingested folder
/// (projections.mha + geometry.xml), the full scan or the views of one phase bin. The
/// grid and filter come from the fdk.* settings.
struct FdkArgs {
  std::string input;   ///< ingested folder
  std::string out;     ///< output volume (.mha, .nrrd), written to a temporary name and renamed
  std::string phases;  ///< per-projection phase table (CSV with index and bin columns)
  int phase = -1;      ///< bin to reconstruct (>= 0) when phase_set; else every view (full scan)
  bool phase_set = false;  ///< --phase was given (a negative value is then refused)
  bool force = false;      ///< replace an existing output file
  /// "K=DVF": motion-compensated FDK of the views of the bins given (needs --phases, not
  /// --phase), on the fields' grid: the views of bin K backprojected through the inverse
  /// of DVF (a restore's field, phase K onto the prior).
  std::vector<std::string> fields;
  /// Where given, the FDK of a phase bin or the full scan leaves the writing of its
  /// volume here (a step the caller runs later, e.g. on another thread) instead of
  /// writing it before it returns. Not for the motion-compensated FDK (it writes).
  std::function<void()>* defer_write = nullptr;
};
int run_fdk(const Context& ctx, const FdkArgs& args);

// --- restore (restore/) ----------------------------------------------------------------
/// `ct4d restore DIR --phases CSV --phase K --prior PRIOR --out FILE [--dvf FILE]`: the
/// prior deformed onto the views of one phase bin (restore.* settings); the summary as
/// JSON beside the volume (FILE with .json for its extension).
struct RestoreArgs {
  std::string input;   ///< ingested folder
  std::string phases;  ///< phase table CSV
  int phase = -1;      ///< bin to restore
  std::string prior;   ///< prior volume (1/mm): the full-scan FDK or a planning CT on its grid
  std::string out;     ///< restored volume (.mha, .nrrd)
  std::string dvf;     ///< optional displacement field (3-component .mha, mm, LPS)
  /// The stored field's spacing (restore::stored_field); < 0: restore.field_spacing_mm.
  /// The pipeline's first restores under restore.prior mc-fdk keep every voxel (0): the
  /// motion-compensated FDK is made on their fields' grid.
  double field_spacing_mm = -1;
  bool force = false;  ///< replace existing outputs
  /// Where given, the restore leaves the writing of its outputs (volume, field, summary)
  /// here, a step the caller runs later (e.g. on another thread while the card restores
  /// the next phase), instead of writing them before it returns.
  std::function<void()>* defer_write = nullptr;
};
int run_restore(const Context& ctx, const RestoreArgs& args);

// --- align (ingest/) ---------------------------------------------------------------------
/// `ct4d align --ct CT.mha --reference PRIOR.mha --out FILE`: the planning CT (1/mm, as
/// ct4d ingest writes it) rigidly aligned onto the full-scan FDK and resampled on its grid
/// (align.* settings); the transform and the correlation before and after as JSON beside it.
/// A phase volume of a planning 4D-CT (HU, labelled cine-phase by ct4d sort --cine) is
/// taken to 1/mm first (physics.mu_water_per_mm, as ingest takes the planning CT) and the
/// result labelled planning-4dct with its bin.
struct AlignArgs {
  std::string ct;         ///< planning CT volume (ingested/planning_ct.mha) or a 4D-CT phase (sorted/cine_phase_NN.mha)
  std::string reference;  ///< the full-scan FDK (recon/prior.mha)
  std::string out;        ///< aligned CT on the reference's grid (.mha, .nrrd)
  bool force = false;
};
int run_align(const Context& ctx, const AlignArgs& args);
/// Beside an aligned CT (`ct4d align --out`) where part of it was filled from the
/// reference: the CT's weight per voxel (1: the CT alone; ingest::AlignResult::ct_weight),
/// STEM_ct_weight.EXT. What calibrates against the CT (export.hu_calibration planning-ct)
/// takes only the voxels of weight 1.
std::string aligned_ct_weight_path(const std::string& aligned);

// --- export (export/) -------------------------------------------------------------------
/// `ct4d export --out DIR PHASE.mha ...`: one DICOM CT series per phase volume (1/mm,
/// converted to HU at physics.mu_water_per_mm), all in one study and one frame of
/// reference. Each series is named from the volume's own label (its bin, "CT 30% FDK"
/// for a per-phase FDK, "CT 30%" for a restored phase: see volume_label.hpp), never
/// from the order of the files. Patient, study and frame of reference come from the
/// labels (the ingested planning CT); without them export refuses unless all four
/// identity options or --phantom are given. The whole export is staged and renamed into
/// place, so a planning system never sees half of it.
struct ExportArgs {
  std::vector<std::string> phases;  ///< phase volumes, any order
  std::string prior;                ///< optional full-scan prior, exported as its own series
  std::string out;                  ///< output folder (must not exist)
  std::string patient_id;           ///< must agree with the data; needed when the data has none
  std::string patient_name;
  std::string study_uid;
  std::string frame_of_reference_uid;
  bool phantom = false;             ///< no identity in the data: write the phantom's (CT4D-PHANTOM)
  std::vector<std::string> dvfs;    ///< BIN=FILE: the phase's displacement field (ct4d restore --dvf)
  std::vector<std::string> send;    ///< node names (send.nodes): send the series once written
  std::string outbox;               ///< outbox folder; empty: send.outbox, else OUT's sibling "outbox"
  /// The full-scan prior whose air and tissue peaks set the HU map when the prior is not
  /// exported (--hu-reference; ct4d run exports one phase at a time under one map).
  std::string hu_reference;
  /// The planning CT aligned onto that prior (ct4d align): export.hu_calibration
  /// planning-ct fits the map to its HU inside the body.
  std::string hu_planning_ct;
};
int run_export(const Context& ctx, const ExportArgs& args);

// --- send (export/, DcmSCU) -------------------------------------------------------------
/// The configured nodes (send.nodes) of the given names, in that order; ConfigError
/// naming a name that is not configured or a malformed send.nodes. Empty names: none.
std::vector<exporter::DicomNode> select_nodes(const Context& ctx, const std::vector<std::string>& names);
/// Queues every series of an export folder (export.json: CT series and registration
/// objects) in the outbox for each node and delivers them (send.* settings). Returns 0
/// when every series reached every node, else 1 with the series left in the outbox
/// named in the log.
int send_export(const Context& ctx, const std::string& export_dir, const std::vector<exporter::DicomNode>& nodes,
                const std::string& outbox);

/// `ct4d send EXPORT --to NODE ...` (queue and deliver a finished export) or
/// `ct4d send --retry [--outbox DIR]` (deliver what the outbox holds).
struct SendArgs {
  std::string export_dir;
  std::vector<std::string> to;
  bool retry = false;
  std::string outbox;
};
int run_send(const Context& ctx, const SendArgs& args);
/// `ct4d send-status OUTBOX [--json]`: what waits in the outbox, what was delivered.
struct SendStatusArgs {
  std::string outbox;
  bool json = false;
};
int run_send_status(const Context& ctx, const SendStatusArgs& args);

// --- run and rerun (every stage; cmd_run.cpp) ---------------------------------------
/// `ct4d run ACQ --out OUT [--work WORK] [--phantom-truth DIR] [--devices LIST]`: ingest,
/// sort, the full-scan FDK (the prior), then per phase its FDK, its restore, its DICOM
/// export and its delivery to OUT/dicom/phase_NN, through the subcommands' functions
/// above. WORK keeps each stage's result with a record (WORK/records/STAGE.json: the
/// content hashes of its inputs, the settings it reads, its outputs' hashes and its time):
/// a stage whose record matches is reused, so an interrupted run resumes, a repeated run
/// redoes nothing and a changed setting redoes the stages that read it (and those whose
/// inputs then change). Writes OUT/report.json (and, given a truth and python3 with numpy,
/// the quality against it by scripts/report.py). The per-phase stages run on a pool of
/// workers, one per device of `devices`, each phase taken by the next free worker. A
/// phase that fails stops the handing out of phases: those in flight finish (records
/// written), the report marks the failed one, and the run throws its error; running
/// again resumes.
struct RunArgs {
  std::string acquisition;  ///< acquisition folder
  std::string out;          ///< output folder: dicom/phase_NN, report.json
  std::string work;         ///< work folder; empty: OUT/work
  std::string truth;        ///< phantom truth folder; empty: ACQ/truth when it holds truth.json
  std::string devices;      ///< phase workers: "cpu", "cuda" (every GPU), "cuda:N", comma-separated, one worker each
  bool phantom = false;     ///< no planning CT: export with the phantom's identity
  bool prepare_only = false;  ///< ingest, sort and the prior only: the phases as separate tasks (rerun)
};
int run_run(const Context& ctx, const RunArgs& args);

/// `ct4d rerun WORK --phase K [--set key=value ...]`: the restore, export and delivery
/// of one phase again, with the run's settings (WORK/run.json) changed by `sets`
/// (restore.*, and the log, thread and device settings); ingest, sorting and the prior
/// are reused, the other phases untouched. Refreshes OUT/report.json. Also the task of one
/// phase on a cluster after `ct4d run --prepare-only` (docs/cluster.md): it then runs the
/// phase's FDK too, and reruns of different phases may run at once on one work folder.
struct RerunArgs {
  std::string work;               ///< work folder of an earlier `ct4d run`
  int phase = -1;                 ///< the bin to redo
  std::vector<std::string> sets;  ///< key=value
  bool force = false;             ///< redo the restore even when its record matches
};
int run_rerun(const Context& ctx, const RerunArgs& args);

/// `ct4d bench --case NAME [--out DIR] [--results FILE]`: the named case's sweep of
/// settings that trade time for accuracy (FDK: detector binning, voxel size, views; the
/// restore: levels, iterations, mu) on the phantom, each run timed and compared with the
/// phantom's truth, the peers (plastimatch fdk, RTK's FDK) on the same raw files, as
/// bench.csv, bench.md and bench.png (time against error, Pareto front marked) in DIR.
/// Run by bench/ct4d_bench.py (python3 with numpy); fails when it cannot run.
struct BenchArgs {
  std::string case_name;  ///< quick, cpu, ... (--list)
  std::string out;        ///< output folder; empty: bench-CASE
  std::string results;    ///< a RESULTS.md whose generated block for the case is replaced
  bool force = false;     ///< replace an existing output folder
  bool list = false;      ///< print the cases and exit
};
int run_bench(const Context& ctx, const BenchArgs& args);

/// `ct4d watch INBOX --out DIR`: the watch-folder service (cmd_watch.cpp). A complete
/// acquisition folder (its marker file, or the expected projection count and quiet for
/// quiet_s) is claimed by an atomic rename, run by `ct4d run` in a child process,
/// journaled (DIR/journal.jsonl), and moved to INBOX/.ct4d/done or, failed, to
/// INBOX/.ct4d/quarantine with ACQ.reason.txt beside it. SIGTERM stops within seconds;
/// a restart resumes what this service (--name) had claimed. One service per name (a
/// file lock); inotify, where the file system has it, sees an arrival at once, and the
/// inbox is looked at every poll_s besides.
struct WatchArgs {
  std::string inbox;
  std::string out;                ///< DIR/ACQ per acquisition, DIR/logs, DIR/journal.jsonl
  std::string name = "ct4d";      ///< the service's name: its claim folder
  std::string marker = "READY";   ///< file that marks an acquisition complete ("" : none)
  long expect_views = 0;          ///< > 0: also complete with this many projection files, quiet
  double quiet_s = 30;            ///< seconds without a change, with expect_views
  double poll_s = 2;              ///< seconds between looks at the inbox
  bool once = false;              ///< process what is complete, then exit (the scheduled run)
  bool phantom = false;           ///< passed to ct4d run
};
int run_watch(const Context& ctx, const WatchArgs& args);

}  // namespace ct4d::pipeline
