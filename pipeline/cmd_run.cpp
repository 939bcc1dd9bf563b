// `ct4d run` and `ct4d rerun`: every stage of one acquisition through the subcommands'
// functions (commands.hpp), each stage's result kept in the work folder with a record of
// what made it, so that a run resumes, repeats nothing and redoes only what changed.
//
// Work folder:
//   run.json                    the run: acquisition, output, truth, every setting
//   ingested/ sorted/           ct4d ingest and ct4d sort (sorted/cine_phase_NN.mha: the
//                               cine 4D-CT's phases, restore.prior planning-4dct)
//   recon/prior.mha             the full-scan FDK
//   recon/prior_ct.mha, prior_4dct.mha   the planning CT or a 4D-CT phase aligned onto it
//   recon/phase_NN.mha          FDK of bin NN
//   recon/restored_NN.{mha,json} dvf_NN.mha   the restore of bin NN
//   export/phase_NN/            ct4d export of restored_NN.mha
//   records/STAGE.json          per stage: key (hash of its inputs' content hashes and of
//                               the settings it reads), outputs' hashes, seconds
//   identity.json               study and frame of reference (acquisitions without a
//                               planning CT, --phantom)
// Output folder: dicom/phase_NN/ (one CT series per phase), report.json.
#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <regex>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/core/parallel.hpp"
#include "ct4d/export.hpp"
#include "ct4d/image_io.hpp"
#include "ct4d/ingest.hpp"
#include "inputs.hpp"
#include "log.hpp"
#include "outputs.hpp"

#ifndef CT4D_REPORT_SCRIPT
#define CT4D_REPORT_SCRIPT ""
#endif

namespace fs = std::filesystem;
using ojson = nlohmann::ordered_json;

namespace ct4d::pipeline {

namespace {

// --- content hashes ---------------------------------------------------------------------

/// SHA-256 of files by path, with the size and modification time they had when hashed:
/// kept in WORK/hashes.json between runs, so that an unchanged file (the acquisition's
/// projections, the phantom's truth) is read once, not at every run.
std::map<std::string, std::pair<std::string, std::string>>& hash_cache() {
  static std::map<std::string, std::pair<std::string, std::string>> cache;
  return cache;
}

/// Guards hash_cache() and WORK/hashes.json: the phase workers hash and record at once.
std::mutex& hash_cache_mutex() {
  static std::mutex m;
  return m;
}

/// What computing content hashes cost this invocation (cache hits cost nothing): for the
/// report's account of the time outside the stages.
struct HashCost {
  double seconds = 0;
  std::uint64_t bytes = 0, files = 0;
};
HashCost& hash_cost() {
  static HashCost c;
  return c;
}

void load_hash_cache(const fs::path& file) {
  const std::lock_guard<std::mutex> lk(hash_cache_mutex());
  std::error_code ec;
  if (!fs::exists(file, ec)) return;
  try {
    std::ifstream f(file);
    const auto j = nlohmann::json::parse(f);
    for (const auto& [k, v] : j.items()) hash_cache()[k] = {v.at(0).get<std::string>(), v.at(1).get<std::string>()};
  } catch (const std::exception&) {
    log_warn("run: " + file.string() + " cannot be parsed: every file is hashed again");
    hash_cache().clear();
  }
}

void save_hash_cache(const fs::path& file) {
  const std::lock_guard<std::mutex> lk(hash_cache_mutex());
  nlohmann::json j = nlohmann::json::object();
  std::error_code ec;
  for (const auto& [k, v] : hash_cache())
    if (fs::exists(k, ec)) j[k] = {v.first, v.second};
  write_file_atomic(file.string(), j.dump() + "\n");
}

/// The same cache by device, inode and stamp, for this invocation: a hard link (a series
/// delivered from the work folder to the output) is the file already hashed.
std::map<std::string, std::string>& inode_cache() {
  static std::map<std::string, std::string> cache;
  return cache;
}

std::string hash_file(const fs::path& p) {
  std::error_code ec;
  const auto size = fs::file_size(p, ec);
  if (ec) throw InputError(p.string(), "file", p.string(), "cannot be read: " + ec.message());
  const auto mtime = fs::last_write_time(p, ec).time_since_epoch().count();
  const std::string stamp = std::to_string(size) + ":" + std::to_string(mtime);
  const std::string key = fs::absolute(p).lexically_normal().string();
  struct stat st {};
  const std::string inode =
      ::stat(p.c_str(), &st) == 0 ? std::to_string(st.st_dev) + ":" + std::to_string(st.st_ino) + ":" + stamp : std::string();
  {
    const std::lock_guard<std::mutex> lk(hash_cache_mutex());
    const auto it = hash_cache().find(key);
    if (it != hash_cache().end() && it->second.first == stamp) return it->second.second;
    if (!inode.empty()) {
      const auto in = inode_cache().find(inode);
      if (in != inode_cache().end()) {
        hash_cache()[key] = {stamp, in->second};
        return in->second;
      }
    }
  }
  const auto t0 = std::chrono::steady_clock::now();
  const std::string h = ingest::content_hash_file(p.string());
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const std::lock_guard<std::mutex> lk(hash_cache_mutex());
  hash_cache()[key] = {stamp, h};
  if (!inode.empty()) inode_cache()[inode] = h;
  hash_cost().seconds += secs;
  hash_cost().bytes += size;
  ++hash_cost().files;
  return h;
}

std::string hash_text(const std::string& s) {
  return ingest::sha256_hex(reinterpret_cast<const std::uint8_t*>(s.data()), s.size());
}

/// The files of a folder (recursively, hidden names left out: markers and temporaries),
/// by relative path, in order.
std::vector<std::string> tree_files(const fs::path& dir) {
  std::vector<std::string> out;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (!name.empty() && name[0] == '.') {
      if (it->is_directory()) it.disable_recursion_pending();
      continue;
    }
    if (it->is_regular_file()) out.push_back(fs::relative(it->path(), dir).generic_string());
  }
  if (ec) throw InputError(dir.string(), "folder", dir.string(), "cannot be listed: " + ec.message());
  std::sort(out.begin(), out.end());
  return out;
}

/// One hash over a folder's files: relative path and content hash of each.
std::string hash_tree(const fs::path& dir) {
  const std::vector<std::string> files = tree_files(dir);
  std::vector<std::string> h(files.size());
  parallel_for(static_cast<std::int64_t>(files.size()), [&](std::int64_t b, std::int64_t e) {
    for (std::int64_t i = b; i < e; ++i) h[static_cast<std::size_t>(i)] = hash_file(dir / files[static_cast<std::size_t>(i)]);
  }, 8);
  std::string all;
  for (std::size_t i = 0; i < files.size(); ++i) all += files[i] + " " + h[i] + "\n";
  return hash_text(all);
}

std::string hash_path(const fs::path& p) { return fs::is_directory(p) ? hash_tree(p) : hash_file(p); }

/// The settings a stage reads: every key under one of `prefixes` ("restore.") or equal
/// to one of them.
ojson settings_of(const Settings& s, const std::vector<std::string>& prefixes) {
  ojson j = ojson::object();
  for (const auto& spec : setting_specs())
    for (const auto& p : prefixes)
      if (spec.key == p || (p.back() == '.' && spec.key.rfind(p, 0) == 0)) {
        j[spec.key] = s.value(spec.key);
        break;
      }
  return j;
}

// --- stages and their records -------------------------------------------------------------

struct Stage {
  std::string name;                ///< "ingest", "restore_03"
  ojson inputs = ojson::object();  ///< name -> content hash
  ojson settings = ojson::object();
  std::vector<fs::path> outputs;   ///< files or folders
  std::string key() const {
    ojson k;
    k["stage"] = name;
    k["inputs"] = inputs;
    k["settings"] = settings;
    return hash_text(k.dump());
  }
};

/// What this invocation did with each stage (for the report).
struct StageOutcome {
  double seconds = 0;  ///< the time the stage took when it was computed
  bool redone = false;
};

class Work {
 public:
  Work(fs::path root, fs::path out) : root_(std::move(root)), out_(std::move(out)) {}
  const fs::path& root() const { return root_; }
  const fs::path& out() const { return out_; }
  fs::path record_path(const std::string& stage) const { return root_ / "records" / (stage + ".json"); }

  std::optional<ojson> record(const std::string& stage) const {
    const fs::path p = record_path(stage);
    std::error_code ec;
    if (!fs::exists(p, ec)) return std::nullopt;
    try {
      std::ifstream f(p);
      return ojson::parse(f);
    } catch (const std::exception&) {
      log_warn("run: " + p.string() + " cannot be parsed: the stage is redone");
      return std::nullopt;
    }
  }

  /// The record matches the stage's key and every output is there with its hash.
  bool up_to_date(const Stage& s, std::string* why) const {
    const auto r = record(s.name);
    if (!r) return *why = "no record", false;
    if (r->value("key", "") != s.key()) return *why = "inputs or settings changed", false;
    for (const auto& o : s.outputs) {
      std::error_code ec;
      const std::string rel = fs::relative(o, base_of(o)).generic_string();
      if (!fs::exists(o, ec)) return *why = o.string() + " missing", false;
      const auto& outs = (*r)["outputs"];
      if (!outs.contains(rel) || outs[rel].get<std::string>() != hash_path(o)) return *why = o.string() + " changed", false;
    }
    return true;
  }

  void write_record(const Stage& s, double seconds) const {
    ojson r;
    r["stage"] = s.name;
    r["key"] = s.key();
    r["inputs"] = s.inputs;
    r["settings"] = s.settings;
    ojson outs = ojson::object();
    for (const auto& o : s.outputs) outs[fs::relative(o, base_of(o)).generic_string()] = hash_path(o);
    r["outputs"] = outs;
    r["seconds"] = seconds;
    const std::time_t t = std::time(nullptr);
    char when[32];
    std::tm tm{};
    gmtime_r(&t, &tm);
    std::strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%SZ", &tm);
    r["finished"] = when;
    fs::create_directories(root_ / "records");
    write_file_atomic(record_path(s.name).string(), r.dump(1) + "\n");
    save_hash_cache(root_ / "hashes.json");
  }

  /// run() for a stage whose body computes and leaves the writing of its outputs in the
  /// step it is given (`defer_write` of FdkArgs and RestoreArgs). Returns the step that
  /// writes them and then the record, for the caller to run later (another thread);
  /// where the stage is up to date, a step with nothing to write.
  std::function<StageOutcome()> run_deferred(const Stage& s, const std::function<void(std::function<void()>*)>& body) const {
    std::string why;
    if (up_to_date(s, &why)) {
      log_info("run: " + s.name + ": up to date, reused");
      const StageOutcome kept{record(s.name)->value("seconds", 0.0), false};
      return [kept] { return kept; };
    }
    log_info("run: " + s.name + ": " + why + ", running");
    const auto t0 = std::chrono::steady_clock::now();
    auto write = std::make_shared<std::function<void()>>();
    body(write.get());
    const double compute = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return [self = *this, s, write, compute] {  // a copy of the folders: the caller's Work may be gone by then
      const auto t1 = std::chrono::steady_clock::now();
      if (*write) (*write)();
      const double secs = compute + std::chrono::duration<double>(std::chrono::steady_clock::now() - t1).count();
      self.write_record(s, secs);
      return StageOutcome{secs, true};
    };
  }

  /// Runs `body` unless the stage is up to date; records it when it finishes.
  StageOutcome run(const Stage& s, const std::function<void()>& body, bool force = false) const {
    std::string why;
    if (!force && up_to_date(s, &why)) {
      log_info("run: " + s.name + ": up to date, reused");
      return {record(s.name)->value("seconds", 0.0), false};
    }
    log_info("run: " + s.name + (force ? ": forced" : ": " + why) + ", running");
    const auto t0 = std::chrono::steady_clock::now();
    body();
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    write_record(s, secs);
    return {secs, true};
  }

 private:
  /// Outputs are named relative to the folder they belong to (work or output).
  fs::path base_of(const fs::path& p) const {
    const std::string ps = p.string(), ws = root_.string();
    return ps.compare(0, ws.size(), ws) == 0 ? root_ : out_;
  }
  fs::path root_, out_;
};

/// An advisory lock on WORK/.lock (exclusive for run, shared for rerun) and, for a rerun,
/// on WORK/.lock-phase_NN; refuses at once when another ct4d holds it. With `wait`, it
/// waits for the other instead (the reruns' turns at what they share: WORK/.lock-prior
/// around the prior stages, WORK/.lock-report around the report).
class Lock {
 public:
  Lock(const fs::path& file, bool exclusive, const std::string& what, bool wait = false) {
    fd_ = ::open(file.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (fd_ < 0) throw OutputError(file.string(), "cannot be opened for locking");
    const int mode = exclusive ? LOCK_EX : LOCK_SH;
    if (::flock(fd_, mode | LOCK_NB) == 0) return;
    if (wait) {
      log_info("waiting for another ct4d's " + what + " (" + file.string() + ")");
      int rc;
      while ((rc = ::flock(fd_, mode)) != 0 && errno == EINTR) {
      }
      if (rc == 0) return;
    }
    ::close(fd_);
    throw ConfigError("work folder", file.parent_path().string(), "another ct4d " + what + " is using it");
  }
  ~Lock() { ::close(fd_); }
  Lock(const Lock&) = delete;
  Lock& operator=(const Lock&) = delete;

 private:
  int fd_ = -1;
};

/// Temporary names an interrupted ct4d leaves (core/file_io.hpp temp_sibling:
/// ".NAME.TAG-PID-N"), removed from `dir` (recursively) when their name contains `only`.
void remove_leftovers(const fs::path& dir, const std::string& only = "") {
  static const std::regex temp(R"(^\..+\.(tmp|part|partial|old|probe)-[0-9]+-[0-9]+.*$)");
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return;
  std::vector<fs::path> doomed;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (std::regex_match(name, temp) && (only.empty() || name.find(only) != std::string::npos)) {
      doomed.push_back(it->path());
      if (it->is_directory()) it.disable_recursion_pending();
    }
  }
  for (const auto& p : doomed) {
    log_info("run: removing " + p.string() + " (left by an interrupted run)");
    fs::remove_all(p, ec);
  }
}

/// Copies (hard links where it can) a series folder to `dst` through a temporary sibling,
/// then swaps it into place: `dst` is the old series or the new one, whole, never a mix.
void deliver_folder(const fs::path& src, const fs::path& dst) {
  fs::create_directories(dst.parent_path());
  const fs::path tmp = temp_sibling(dst.string(), "partial");
  fs::create_directories(tmp);
  try {
    for (const auto& rel : tree_files(src)) {
      const fs::path to = tmp / rel;
      fs::create_directories(to.parent_path());
      std::error_code ec;
      fs::create_hard_link(src / rel, to, ec);
      if (ec) fs::copy_file(src / rel, to);
      sync_path(to.string());
    }
    sync_path(tmp.string());
    std::error_code ec;
    if (fs::exists(dst, ec)) {
      const fs::path old = temp_sibling(dst.string(), "old");
      fs::rename(dst, old);
      fs::rename(tmp, dst);
      fs::remove_all(old, ec);
    } else {
      fs::rename(tmp, dst);
    }
    sync_path(dst.parent_path().string());
  } catch (const fs::filesystem_error& e) {
    std::error_code ec;
    fs::remove_all(tmp, ec);
    throw OutputError(dst.string(), e.what());
  }
}

std::string two(int k) {
  char b[16];
  std::snprintf(b, sizeof b, "%02d", k);
  return b;
}

ojson read_ojson(const fs::path& p) {
  std::ifstream f(p);
  if (!f) throw InputError(p.string(), "file", p.string(), "cannot be opened");
  try {
    return ojson::parse(f);
  } catch (const std::exception& e) {
    throw InputError(p.string(), "JSON", "", e.what());
  }
}

/// What one run is: kept in WORK/run.json so that rerun finds it.
struct RunInfo {
  std::string acquisition, out, truth;
  bool phantom = false;
  ojson settings = ojson::object();
};

RunInfo read_run_info(const fs::path& work) {
  const fs::path p = work / "run.json";
  const ojson j = read_ojson(p);
  RunInfo r;
  try {
    r.acquisition = j.at("acquisition").get<std::string>();
    r.out = j.at("out").get<std::string>();
    r.truth = j.value("truth", "");
    r.phantom = j.value("phantom", false);
    r.settings = j.at("settings");
  } catch (const std::exception& e) {
    throw InputError(p.string(), "run", "", std::string("not a ct4d run record: ") + e.what());
  }
  return r;
}

/// The settings each stage reads.
const std::vector<std::string> kIngestKeys{"ingest.", "physics.mu_water_per_mm"};
const std::vector<std::string> kSortKeys{"sorting.", "ingest.trace_sync", "ingest.trace_offset_s"};
const std::vector<std::string> kFdkKeys{"fdk.", "ingest.orientation", "sorting.unusable_bin"};
const std::vector<std::string> kRestoreKeys{"restore.", "ingest.orientation", "sorting.unusable_bin"};
const std::vector<std::string> kAlignKeys{"align."};
/// A 4D-CT phase is taken from HU to 1/mm before its alignment.
const std::vector<std::string> kAlign4dctKeys{"align.", "physics.mu_water_per_mm"};
const std::vector<std::string> kExportKeys{"physics.mu_water_per_mm", "ingest.orientation", "sorting.unusable_bin",
                                           "export.hu_calibration", "export.tissue_hu", "export.uid_root"};

/// The stages of one phase after the prior: restore, export, delivery to OUT/dicom.
/// The non-empty items of a comma-separated list ("a,,b" gives a and b).
std::vector<std::string> comma_list(const std::string& list) {
  std::vector<std::string> items;
  std::stringstream ss(list);
  std::string it;
  while (std::getline(ss, it, ','))
    if (!it.empty()) items.push_back(it);
  return items;
}

struct PhaseOutcome {
  StageOutcome fdk, first, restore, exp, deliver;  ///< first: the restore from the full-scan FDK under restore.prior mc-fdk
  /// The FDK's and the restore's writing of their outputs and records, left by the
  /// worker's compute for its second thread (run_phases' tail).
  std::function<StageOutcome()> fdk_write, restore_write;
  int send_status = -1;  ///< C-STORE (run.send_to): -1 not asked, 0 every node took every instance, 1 queued in the outbox
  std::string worker;    ///< the worker that ran it ("w1 cuda:0"); empty: not run by this invocation
  std::string failed;    ///< why it failed; empty: it did not
};

/// One C-STORE at a time: the phase workers share OUT/outbox and its journal.
std::mutex& send_mutex() {
  static std::mutex m;
  return m;
}

struct Pipeline {
  const Context& ctx;
  Work work;
  RunInfo info;
  fs::path ing() const { return work.root() / "ingested"; }
  fs::path srt() const { return work.root() / "sorted"; }
  fs::path rec() const { return work.root() / "recon"; }
  fs::path prior() const { return rec() / "prior.mha"; }
  fs::path prior_ct() const { return rec() / "prior_ct.mha"; }
  bool ct_prior() const { return ctx.settings.get_string("restore.prior") == "planning-ct"; }
  /// restore.prior planning-4dct: one phase of the acquisition's cine 4D-CT, sorted into
  /// phase volumes (sorted/cine_phase_NN.mha) and aligned onto the full-scan FDK.
  bool planning_4dct_prior() const { return ctx.settings.get_string("restore.prior") == "planning-4dct"; }
  fs::path prior_4dct() const { return rec() / "prior_4dct.mha"; }
  fs::path cine_phase_of(int b) const { return srt() / ("cine_phase_" + two(b) + ".mha"); }
  /// restore.prior mc-fdk: every phase restored from the full-scan FDK first, then again
  /// from the motion-compensated FDK of all views through those fields.
  bool mc_prior() const { return ctx.settings.get_string("restore.prior") == "mc-fdk"; }
  fs::path prior_mc() const { return rec() / "prior_mc.mha"; }
  fs::path first_of(int k) const { return rec() / "first" / ("restored_" + two(k) + ".mha"); }
  fs::path first_summary_of(int k) const { return rec() / "first" / ("restored_" + two(k) + ".json"); }
  fs::path first_dvf_of(int k) const { return rec() / "first" / ("dvf_" + two(k) + ".mha"); }
  fs::path fdk_of(int k) const { return rec() / ("phase_" + two(k) + ".mha"); }
  fs::path restored_of(int k) const { return rec() / ("restored_" + two(k) + ".mha"); }
  fs::path summary_of(int k) const { return rec() / ("restored_" + two(k) + ".json"); }
  fs::path dvf_of(int k) const { return rec() / ("dvf_" + two(k) + ".mha"); }
  fs::path export_of(int k) const { return work.root() / "export" / ("phase_" + two(k)); }
  fs::path series_of(int k) const { return work.out() / "dicom" / ("phase_" + two(k)); }

  StageOutcome ingest_stage() {
    Stage s{"ingest", {{"acquisition", hash_tree(info.acquisition)}}, settings_of(ctx.settings, kIngestKeys), {ing()}};
    return work.run(s, [&] {
      IngestArgs a;
      a.acquisition = info.acquisition;
      a.out = ing().string();
      a.force = true;
      run_ingest(ctx, a);
    });
  }

  StageOutcome sort_stage() {
    Stage s{"sort", {{"ingested", hash_tree(ing())}}, settings_of(ctx.settings, kSortKeys),
            {srt() / "phases.csv", srt() / "sort.json", srt() / "sort.png"}};
    return work.run(s, [&] {
      SortArgs a;
      a.input = ing().string();
      a.out = srt().string();
      a.force = true;
      run_sort(ctx, a);
    });
  }

  StageOutcome prior_stage() {
    Stage s{"fdk_prior", {{"ingested", hash_tree(ing())}}, settings_of(ctx.settings, kFdkKeys), {prior()}};
    return work.run(s, [&] {
      fs::create_directories(rec());
      FdkArgs a;
      a.input = ing().string();
      a.out = prior().string();
      a.force = true;
      run_fdk(ctx, a);
    });
  }

  /// Stage `s`: ct4d align of `ct` onto the full-scan FDK into `out` and its JSON beside it.
  StageOutcome align_onto_prior(Stage s, const fs::path& ct, const fs::path& out) {
    s.inputs["ct"] = hash_file(ct);
    s.inputs["prior"] = hash_file(prior());
    s.outputs = {out, fs::path(out).replace_extension(".json")};
    return work.run(s, [&] {
      AlignArgs a;
      a.ct = ct.string();
      a.reference = prior().string();
      a.out = out.string();
      a.force = true;
      run_align(ctx, a);
    });
  }

  /// The planning CT aligned onto the full-scan FDK (restore.prior planning-ct).
  StageOutcome align_stage() {
    const fs::path ct = ing() / "planning_ct.mha";
    if (!fs::exists(ct))
      throw ConfigError("restore.prior", "planning-ct", "the acquisition has no planning CT (" + ct.string() + " is missing)");
    return align_onto_prior({"align_prior", ojson::object(), settings_of(ctx.settings, kAlignKeys), {}}, ct,
                            prior_ct());
  }

  /// The folder of the acquisition's cine 4D-CT: where the ingest manifest found its CT
  /// images (role cine-ct). Throws ConfigError naming restore.prior when there is none.
  fs::path cine_folder() const {
    const fs::path manifest = ing() / "manifest.json";
    const ojson m = read_ojson(manifest);
    if (!m.contains("files") || !m["files"].is_array())
      throw InputError(manifest.string(), "files", "", "missing: not an ingest manifest");
    std::string dir;
    bool several = false;
    for (const auto& f : m["files"]) {
      if (!f.is_object() || f.value("role", std::string()) != "cine-ct" || !f.contains("path") ||
          !f["path"].is_string())
        continue;
      const std::string d = fs::path(f["path"].get<std::string>()).parent_path().generic_string();
      if (dir.empty()) dir = d;
      several = several || d != dir;
    }
    if (several) log_warn("run: cine 4D-CT images in several folders; the 4D-CT is taken from '" + dir + "'");
    if (dir.empty())
      throw ConfigError("restore.prior", "planning-4dct",
                        "the acquisition has no cine 4D-CT (" + manifest.string() +
                            " lists no cine-ct images: DICOM CT "
                            "images in a folder whose path holds 'cine')");
    return fs::path(info.acquisition) / dir;
  }

  /// restore.prior planning-4dct: the 4D-CT phase bin that serves, restore.prior_4dct_phase
  /// (-1: end exhale, bin bins / 2) checked against the sorting's bins.
  int prior_4dct_phase(int bins) const {
    const std::int64_t k = ctx.settings.get_int("restore.prior_4dct_phase");
    if (k >= bins)
      throw ConfigError("restore.prior_4dct_phase", std::to_string(k),
                        "the planning 4D-CT is sorted into the sorting's " + std::to_string(bins) + " bins: 0.." +
                            std::to_string(bins - 1) + ", or -1 for end exhale");
    return k < 0 ? bins / 2 : static_cast<int>(k);
  }

  /// restore.prior planning-4dct: the cine 4D-CT sorted into phase volumes (ct4d sort
  /// --cine --cine-only into sorted/), phased as the CBCT's views so that its bins are
  /// numbered as theirs.
  StageOutcome cine_sort_stage() {
    const fs::path cine = cine_folder();
    const int n = bins();
    Stage s{"sort_cine",
            {{"cine", hash_tree(cine)}, {"sort", hash_file(srt() / "sort.json")}},
            settings_of(ctx.settings, kSortKeys),
            {srt() / "cine_phases.csv", srt() / "cine_sort.png"}};
    for (int b = 0; b < n; ++b) s.outputs.push_back(cine_phase_of(b));
    return work.run(s, [&] {
      SortArgs a;
      a.input = ing().string();
      a.out = srt().string();
      a.cine = cine.string();
      a.cine_only = true;
      a.force = true;
      run_sort(ctx, a);
    });
  }

  /// restore.prior planning-4dct: the chosen phase of the planning 4D-CT aligned onto the
  /// full-scan FDK (taken to 1/mm first, as the planning CT is at ingest).
  StageOutcome align_4dct_stage() {
    const int k = prior_4dct_phase(bins());
    return align_onto_prior({"align_prior_4dct", {{"phase", k}}, settings_of(ctx.settings, kAlign4dctKeys), {}},
                            cine_phase_of(k), prior_4dct());
  }

  /// The planning CT aligned onto the prior serves the restore (restore.prior) or the HU
  /// map (export.hu_calibration): align_stage() runs once before the phases.
  bool needs_aligned_ct() const {
    return ct_prior() || ctx.settings.get_string("export.hu_calibration") == "planning-ct";
  }

  /// The stages that make the aligned CTs before the phases (a run's, and a rerun's, which
  /// may ask for them first): the planning CT's (restore.prior planning-ct or the HU map),
  /// the cine 4D-CT's sorting and its phase's (restore.prior planning-4dct).
  void aligned_ct_stages(std::vector<std::pair<std::string, StageOutcome>>& stages) {
    if (needs_aligned_ct()) stages.emplace_back("align_prior", align_stage());
    if (planning_4dct_prior()) {
      stages.emplace_back("sort_cine", cine_sort_stage());
      stages.emplace_back("align_prior_4dct", align_4dct_stage());
    }
  }

  /// The restore's prior: the full-scan FDK, the planning CT or a 4D-CT phase aligned
  /// onto it, or the motion-compensated FDK.
  fs::path restore_prior() const {
    return ct_prior() ? prior_ct() : planning_4dct_prior() ? prior_4dct() : mc_prior() ? prior_mc() : prior();
  }

  /// restore.prior mc-fdk: phase k's first restore, from the full-scan FDK.
  StageOutcome first_restore_stage(int k) {
    Stage s{"restore_first_" + two(k), sorted_inputs(), settings_of(ctx.settings, kRestoreKeys),
            {first_of(k), first_summary_of(k), first_dvf_of(k)}};
    s.inputs["phase"] = k;
    s.inputs["prior"] = hash_file(prior());
    return work.run(s, [&] {
      fs::create_directories(first_of(k).parent_path());
      RestoreArgs a;
      a.input = ing().string();
      a.phases = (srt() / "phases.csv").string();
      a.phase = k;
      a.prior = prior().string();
      a.out = first_of(k).string();
      a.dvf = first_dvf_of(k).string();
      a.field_spacing_mm = 0;  // the motion-compensated FDK is made on its fields' grid
      a.force = true;
      run_restore(ctx, a);
    });
  }

  /// restore.prior mc-fdk: the motion-compensated FDK of every sorted view through the
  /// first restores' fields (in the full-scan FDK's frame, on its grid).
  StageOutcome mc_prior_stage(int bins) {
    Stage s{"fdk_mc", sorted_inputs(), settings_of(ctx.settings, kFdkKeys), {prior_mc()}};
    ojson fields = ojson::array();
    for (int k = 0; k < bins; ++k) fields.push_back(hash_file(first_dvf_of(k)));
    s.inputs["fields"] = fields;
    return work.run(s, [&] {
      FdkArgs a;
      a.input = ing().string();
      a.phases = (srt() / "phases.csv").string();
      for (int k = 0; k < bins; ++k) a.fields.push_back(std::to_string(k) + "=" + first_dvf_of(k).string());
      a.out = prior_mc().string();
      a.force = true;
      run_fdk(ctx, a);
    });
  }

  /// restore.prior mc-fdk, after phase k's second restore: the first stays where the
  /// second fits the views no better (the round did not help that phase); the summary
  /// records both data terms and which was kept.
  void keep_the_better_restore(int k) const {
    if (!fs::exists(first_summary_of(k))) return;  // a rerun of a phase whose first restore is gone
    const ojson first = read_ojson(first_summary_of(k));
    ojson second = read_ojson(summary_of(k));
    const double d1 = first.at("data").at("final").get<double>(), d2 = second.at("data").at("final").get<double>();
    const bool keep_second = d2 < d1;
    const ojson refinement = {{"first_final_data", d1}, {"second_final_data", d2}, {"gain", 1.0 - d2 / std::max(d1, 1e-300)},
                              {"kept", keep_second ? "second (from the motion-compensated prior)" : "first (from the full-scan FDK)"}};
    if (!keep_second) {
      log_info("restore: phase " + std::to_string(k) + ": the restore from the motion-compensated prior fits the views no "
               "better (data " + std::to_string(d2) + " against " + std::to_string(d1) + "): the first restore stays");
      for (const auto& [from, to] : {std::pair{first_of(k), restored_of(k)}, std::pair{first_dvf_of(k), dvf_of(k)}}) {
        const fs::path tmp = to.string() + ".tmp";
        fs::copy_file(from, tmp, fs::copy_options::overwrite_existing);
        fs::rename(tmp, to);
      }
      ojson kept = first;
      kept["refinement"] = refinement;
      write_file_atomic(summary_of(k).string(), kept.dump(1) + "\n");
      return;
    }
    second["refinement"] = refinement;
    write_file_atomic(summary_of(k).string(), second.dump(1) + "\n");
  }

  ojson sorted_inputs() const {
    return {{"ingested", hash_tree(ing())}, {"phases", hash_file(srt() / "phases.csv")}, {"sort", hash_file(srt() / "sort.json")}};
  }

  /// Phase k's FDK; with `deferred`, its volume is written by the step returned (the
  /// stage's record after it), else before this returns (the step then only reports).
  std::function<StageOutcome()> fdk_stage(int k, bool deferred) {
    Stage s{"fdk_" + two(k), sorted_inputs(), settings_of(ctx.settings, kFdkKeys), {fdk_of(k)}};
    s.inputs["phase"] = k;
    auto body = [&](std::function<void()>* write) {
      FdkArgs a;
      a.input = ing().string();
      a.phases = (srt() / "phases.csv").string();
      a.phase = k;
      a.phase_set = true;
      a.out = fdk_of(k).string();
      a.force = true;
      a.defer_write = write;
      run_fdk(ctx, a);
    };
    if (deferred) return work.run_deferred(s, body);
    const StageOutcome o = work.run(s, [&] { body(nullptr); });
    return [o] { return o; };
  }
  StageOutcome fdk_stage(int k) { return fdk_stage(k, false)(); }

  /// Phase k's restore; `deferred` as for fdk_stage (not under restore.prior mc-fdk,
  /// whose second restore compares itself with the first once written).
  std::function<StageOutcome()> restore_stage(int k, bool force, bool deferred) {
    Stage s{"restore_" + two(k), sorted_inputs(), settings_of(ctx.settings, kRestoreKeys),
            {restored_of(k), summary_of(k), dvf_of(k)}};
    s.inputs["phase"] = k;
    const fs::path prior_used = restore_prior();
    if (mc_prior() && !fs::exists(prior_used))
      throw ConfigError("restore.prior", "mc-fdk", prior_used.string() + " is missing: the motion-compensated prior needs "
                        "every phase's first restore (ct4d run, not a phase alone)");
    s.inputs["prior"] = hash_file(prior_used);
    auto body = [&](std::function<void()>* write) {
      RestoreArgs a;
      a.input = ing().string();
      a.phases = (srt() / "phases.csv").string();
      a.phase = k;
      a.prior = prior_used.string();
      a.out = restored_of(k).string();
      a.dvf = dvf_of(k).string();
      a.force = true;
      a.defer_write = write;
      run_restore(ctx, a);
    };
    if (deferred && !force && !mc_prior()) return work.run_deferred(s, body);
    const StageOutcome o = work.run(
        s,
        [&] {
          body(nullptr);
          if (mc_prior()) keep_the_better_restore(k);
        },
        force);
    return [o] { return o; };
  }
  StageOutcome restore_stage(int k, bool force) { return restore_stage(k, force, false)(); }

  StageOutcome export_stage(int k) {
    Stage s{"export_" + two(k), {{"restored", hash_file(restored_of(k))}, {"prior", hash_file(prior())}},
            settings_of(ctx.settings, kExportKeys), {export_of(k)}};
    const bool field = fs::exists(dvf_of(k));
    if (field) s.inputs["dvf"] = hash_file(dvf_of(k));
    const fs::path idf = work.root() / "identity.json";
    if (fs::exists(idf)) s.inputs["identity"] = hash_file(idf);
    const bool ct_hu = ctx.settings.get_string("export.hu_calibration") == "planning-ct";
    if (ct_hu) s.inputs["planning_ct_aligned"] = hash_file(prior_ct());
    return work.run(s, [&] {
      std::error_code ec;
      fs::remove_all(export_of(k), ec);  // a work result: export refuses to overwrite
      fs::create_directories(export_of(k).parent_path());
      ExportArgs a;
      a.phases = {restored_of(k).string()};
      a.out = export_of(k).string();
      a.hu_reference = prior().string();  // one HU map, the prior's, for every phase
      if (ct_hu) a.hu_planning_ct = prior_ct().string();
      if (field) a.dvfs = {std::to_string(k) + "=" + dvf_of(k).string()};
      if (fs::exists(idf)) {
        // No planning CT: the phantom's identity, one study and frame of reference for
        // every phase of the run.
        const ojson id = read_ojson(idf);
        const exporter::CtSeriesOptions d;
        a.patient_id = d.patient_id;
        a.patient_name = d.patient_name;
        a.study_uid = id.at("study_instance_uid").get<std::string>();
        a.frame_of_reference_uid = id.at("frame_of_reference_uid").get<std::string>();
      }
      run_export(ctx, a);
    });
  }

  StageOutcome deliver_stage(int k) {
    const fs::path src = export_of(k) / ("phase_" + two(k));
    if (!fs::is_directory(src))
      throw InputError(export_of(k).string(), "series", "phase_" + two(k), "the export holds no series of bin " + std::to_string(k));
    const fs::path reg = export_of(k) / "reg";
    const fs::path reg_to = work.out() / "registration" / ("phase_" + two(k));
    Stage s{"deliver_" + two(k), {{"series", hash_tree(src)}, {"to", series_of(k).string()}}, ojson::object(), {series_of(k)}};
    if (fs::is_directory(reg)) {
      s.inputs["registration"] = hash_tree(reg);
      s.outputs.push_back(reg_to);
    }
    return work.run(s, [&] {
      deliver_folder(src, series_of(k));
      if (fs::is_directory(reg)) deliver_folder(reg, reg_to);
    });
  }

  /// C-STORE of phase k's export to the nodes of run.send_to through OUT/outbox (what a
  /// node does not take stays queued there: `ct4d send --retry --outbox OUT/outbox`).
  int send_stage(int k) {
    const std::string names = ctx.settings.get_string("run.send_to");
    if (names.empty()) return -1;
    const std::lock_guard<std::mutex> lk(send_mutex());
    const int rc = send_export(ctx, export_of(k).string(), select_nodes(ctx, comma_list(names)), (work.out() / "outbox").string());
    if (rc != 0) log_warn("run: phase " + std::to_string(k) + ": not every node took every instance; queued in " + (work.out() / "outbox").string());
    return rc;
  }

  int bins() const {
    const ojson j = read_ojson(srt() / "sort.json");
    if (!j.contains("bins") || !j["bins"].is_number_integer())
      throw InputError((srt() / "sort.json").string(), "bins", "", "missing");
    return j["bins"].get<int>();
  }
};

// --- the report ----------------------------------------------------------------------------

ojson outcome_json(const StageOutcome& o) { return {{"seconds", o.seconds}, {"redone", o.redone}}; }

/// The report script: CT4D_REPORT_SCRIPT, else the one of the build.
std::string report_script() {
  const char* env = std::getenv("CT4D_REPORT_SCRIPT");
  return env && *env ? env : CT4D_REPORT_SCRIPT;
}

/// What the report is made from: every stage record of the work folder (each names its
/// inputs' and outputs' content hashes), the truth and the report script. A run that
/// redid nothing and finds report.json made from the same leaves the report as it is.
std::string report_inputs(const Pipeline& p) {
  std::string all;
  std::vector<fs::path> recs;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(p.work.root() / "records", ec))
    if (e.path().extension() == ".json") recs.push_back(e.path());
  std::sort(recs.begin(), recs.end());
  for (const auto& f : recs) all += f.filename().string() + "=" + ingest::content_hash_file(f.string()) + "\n";
  all += "truth=" + p.info.truth + "\n";
  if (!p.info.truth.empty() && fs::exists(fs::path(p.info.truth) / "truth.json", ec))
    all += "truth.json=" + ingest::content_hash_file((fs::path(p.info.truth) / "truth.json").string()) + "\n";
  const std::string script = report_script();
  if (!script.empty() && fs::exists(script, ec)) all += "script=" + ingest::content_hash_file(script) + "\n";
  return "sha256:" + ingest::sha256_hex(reinterpret_cast<const std::uint8_t*>(all.data()), all.size());
}

/// The report in OUT still stands for these inputs: report.json made from them, complete,
/// and (with a truth) the report script's part written after it, with its pages where it
/// compared with the truth.
bool report_stands(const fs::path& out, const std::string& inputs, bool truth) {
  std::error_code ec;
  const fs::path f = out / "report.json";
  if (!fs::exists(f, ec)) return false;
  try {
    const ojson r = read_ojson(f);
    const bool compared = r.contains("quality") && r["quality"].value("kind", std::string()) != "data residuals";
    return r.value("report_inputs", std::string()) == inputs && r.value("complete", false) &&
           (!truth || (r.contains("report_script_seconds") &&
                       (!compared || (fs::exists(out / "report.html", ec) && fs::exists(out / "REPORT.md", ec)))));
  } catch (const std::exception&) {
    return false;
  }
}

/// report.json from the records and this invocation's outcomes; the quality against the
/// truth is added by scripts/report.py where it can run. Returns whether every phase is
/// complete.
bool write_report(const Pipeline& p, const std::vector<std::pair<std::string, StageOutcome>>& stages,
                  const std::vector<PhaseOutcome>& phases, double wall_s, const std::string& command,
                  const std::vector<std::string>& workers = {}) {
  ojson r;
  r["command"] = command;
  r["acquisition"] = fs::absolute(p.info.acquisition).string();
  r["work"] = fs::absolute(p.work.root()).string();
  r["out"] = fs::absolute(p.work.out()).string();
  r["truth"] = p.info.truth.empty() ? ojson(nullptr) : ojson(fs::absolute(p.info.truth).string());
  r["device"] = to_string(p.ctx.device);
  if (!workers.empty()) r["workers"] = workers;
  r["wall_seconds"] = wall_s;
  r["report_inputs"] = report_inputs(p);
  const ojson sort = read_ojson(p.srt() / "sort.json");
  r["sorting"] = {{"signal", sort.value("signal", "")}, {"quality", sort.value("quality", 0.0)}, {"bins", sort.value("bins", 0)},
                  {"views", sort.value("views", 0)}, {"excluded_views", sort.value("excluded_views", 0)}};
  ojson st = ojson::object();
  for (const auto& [name, o] : stages) st[name] = outcome_json(o);
  r["stages"] = st;
  {
    // The prior every phase is restored from, as its label names it.
    const fs::path pf = p.restore_prior();
    ojson pr{{"setting", p.ctx.settings.get_string("restore.prior")}, {"file", pf.string()}};
    std::error_code ec;
    if (fs::exists(pf, ec)) {
      const PriorKind k = prior_kind_from_tags(read_image_tags(pf.string()), pf.string());
      pr["kind"] = k.kind;
      pr["description"] = prior_description(k.kind, k.phase);
      if (k.phase.bins > 0) pr["planning_4dct_phase"] = {{"bin", k.phase.bin}, {"bins", k.phase.bins}};
    }
    r["prior"] = pr;
  }
  ojson ph = ojson::array();
  ojson residuals = ojson::array();
  double total_fdk = 0, total_restore = 0, total_export = 0;
  bool all_complete = true;
  for (std::size_t k = 0; k < phases.size(); ++k) {
    const int b = static_cast<int>(k);
    const PhaseOutcome& o = phases[k];
    ojson e;
    e["bin"] = b;
    e["fdk"] = outcome_json(o.fdk);
    e["restore"] = outcome_json(o.restore);
    e["export"] = outcome_json(o.exp);
    e["deliver"] = outcome_json(o.deliver);
    if (o.send_status >= 0) e["sent"] = o.send_status == 0;
    if (!o.worker.empty()) e["worker"] = o.worker;
    if (!o.failed.empty()) e["failed"] = o.failed;
    total_fdk += o.fdk.seconds;
    total_restore += o.restore.seconds;
    total_export += o.exp.seconds + o.deliver.seconds;
    std::error_code ec;
    const bool complete = fs::is_directory(p.series_of(b), ec) && fs::exists(p.summary_of(b), ec);
    e["complete"] = complete;
    all_complete = all_complete && complete;
    if (!complete) {  // another task's phase, not finished yet (phases run as separate tasks)
      ph.push_back(e);
      continue;
    }
    e["series"] = fs::relative(p.series_of(b), p.work.out()).generic_string();
    e["images"] = tree_files(p.series_of(b)).size();
    const ojson js = read_ojson(p.summary_of(b));
    ojson sm;
    for (const char* key : {"views", "bin_usable", "prior_kind", "prior_description", "prior_4dct_bin", "device",
                            "termination", "iterations", "cost_evaluations", "levels", "intensity_map", "data",
                            "max_displacement_mm", "settings", "seconds", "notes"})
      if (js.contains(key)) sm[key] = js[key];
    e["restore_summary"] = sm;
    if (js.contains("data")) {
      const auto& d = js["data"];
      const double i = d.value("initial", NAN), f = d.value("final", NAN);
      residuals.push_back({{"bin", b}, {"initial", i}, {"final", f}, {"floor", d.value("floor", NAN)},
                           {"final_over_initial", i > 0 ? f / i : NAN}});
    }
    ph.push_back(e);
  }
  r["phases"] = ph;
  r["totals_seconds"] = {{"fdk_phases", total_fdk}, {"restore_phases", total_restore}, {"export_phases", total_export}};
  {
    // The time outside the stages' own timers that this invocation can name.
    HashCost hc;
    {
      const std::lock_guard<std::mutex> lk(hash_cache_mutex());
      hc = hash_cost();
    }
    r["outside_stages"] = {{"content_hashing_seconds", hc.seconds},
                           {"content_hashed_bytes", hc.bytes},
                           {"content_hashed_files", hc.files},
                           {"note", "hashes of stage inputs and outputs for the work records, summed over the threads "
                                    "that computed them (phases in parallel overlap); the report script's time is "
                                    "report_script_seconds"}};
  }
  r["quality"] = {{"kind", "data residuals"},
                  {"note", "the restore's data term ||W(P f - y)||^2 per phase, before and after, and its noise floor"},
                  {"phases", residuals}};
  r["complete"] = all_complete;
  write_file_atomic((p.work.out() / "report.json").string(), r.dump(1) + "\n");
  return all_complete;
}

/// scripts/report.py --run OUT: the quality against the truth into report.json, REPORT.md,
/// report.html and pictures. Skipped with a note where python3, numpy or the script is
/// missing (exit 77); its failure is logged, not hidden, and fails the run.
void run_report_script(const fs::path& out) {
  const std::string script = report_script();
  std::error_code ec;
  if (script.empty() || !fs::exists(script, ec)) {
    log_warn("run: the report script (scripts/report.py; CT4D_REPORT_SCRIPT) is not found: report.json has no quality "
             "against the truth");
    return;
  }
  const std::string outs = out.string();
  std::fflush(nullptr);
  const pid_t pid = ::fork();
  if (pid < 0) throw OutputError(outs, "cannot start the report script");
  if (pid == 0) {
    const char* argv[] = {"python3", script.c_str(), "--run", outs.c_str(), nullptr};
    ::execvp("python3", const_cast<char* const*>(argv));
    ::_exit(127);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  const int rc = WIFEXITED(status) ? WEXITSTATUS(status) : 128;
  if (rc == 0) return;
  if (rc == 77 || rc == 127) {
    log_warn("run: python3 with numpy is not there: report.json holds data residuals, no quality against the truth");
    return;
  }
  throw OutputError((out / "report.json").string(), "scripts/report.py exited " + std::to_string(rc));
}

/// report.json's report_script_seconds (the script has written its part by then).
void add_report_script_seconds(const fs::path& out, double seconds) {
  const fs::path f = out / "report.json";
  try {
    ojson r = read_ojson(f);
    r["report_script_seconds"] = seconds;
    write_file_atomic(f.string(), r.dump(1) + "\n");
  } catch (const std::exception& e) {
    log_warn("run: " + f.string() + ": the report script's time is not recorded (" + e.what() + ")");
  }
  char b[120];
  std::snprintf(b, sizeof b, "run: the report script took %.1f s", seconds);
  log_info(b);
}

/// One phase worker of `ct4d run`: a device and its share of the CPU threads.
struct Worker {
  std::string name;  ///< "w1 cpu", "w2 cuda:1": in its log lines and the report
  Device device = Device::Cpu;
  int device_index = 0;
  int threads = 0;  ///< CPU threads of its kernels (0: the process-wide count)
};

/// `--devices`: a comma-separated list of cpu, cuda (every visible CUDA device) and
/// cuda:N, one worker per item (an item may repeat: `cpu,cpu` is two CPU workers). Empty:
/// every visible CUDA device when `current` is CUDA, else one CPU worker. The CPU
/// threads (the threads setting) are shared equally among the workers.
std::vector<Worker> parse_devices(const std::string& list, Device current) {
  std::vector<std::pair<Device, int>> devs;
  const CudaInfo ci = cuda_info();
  auto every_cuda = [&](const std::string& item) {
    if (!ci.available) throw DeviceError("--devices " + list + ": '" + item + "': no CUDA device (" + ci.reason + ")");
    for (int i = 0; i < ci.device_count; ++i) devs.emplace_back(Device::Cuda, i);
  };
  if (list.empty()) {
    if (current == Device::Cuda)
      every_cuda("cuda");
    else
      devs.emplace_back(Device::Cpu, 0);
  } else {
    const std::vector<std::string> items = comma_list(list);
    if (items.empty()) throw ConfigError("--devices", list, "names no device");
    static const std::regex one(R"(^cuda:([0-9]{1,3})$)");
    for (const auto& d : items) {
      std::smatch m;
      if (d == "cpu") {
        devs.emplace_back(Device::Cpu, 0);
      } else if (d == "cuda") {
        every_cuda(d);
      } else if (std::regex_match(d, m, one)) {
        const int i = std::stoi(m[1].str());
        if (!ci.available) throw DeviceError("--devices " + list + ": '" + d + "': no CUDA device (" + ci.reason + ")");
        if (i >= ci.device_count)
          throw DeviceError("--devices " + list + ": '" + d + "': CUDA device " + std::to_string(i) + " does not exist (" +
                            std::to_string(ci.device_count) + " visible)");
        devs.emplace_back(Device::Cuda, i);
      } else {
        throw ConfigError("--devices", list, "'" + d + "': expected cpu, cuda or cuda:N");
      }
    }
  }
  const int n = static_cast<int>(devs.size());
  const int share = n > 1 ? std::max(1, cpu_threads() / n) : 0;
  std::vector<Worker> out;
  for (int w = 0; w < n; ++w) {
    const auto [dev, idx] = devs[static_cast<std::size_t>(w)];
    const std::string where = dev == Device::Cuda ? "cuda:" + std::to_string(idx) : "cpu";
    out.push_back({"w" + std::to_string(w + 1) + " " + where, dev, idx, share});
  }
  return out;
}

/// The message of an exception_ptr.
std::string what_of(const std::exception_ptr& e) {
  try {
    std::rethrow_exception(e);
  } catch (const std::exception& x) {
    return x.what();
  } catch (...) {
    return "unknown exception";
  }
}

/// A phase that failed: the first is what `ct4d run` exits with.
struct PhaseFailure {
  int phase = -1;
  std::string worker;
  std::exception_ptr error;
};

/// Runs `phase(k)` for k = 0 .. bins-1 on the workers, each phase taken by the next free
/// worker, each worker in a thread of its own with its device, its share of the CPU
/// threads and its name in its log lines. `tail(k)`, when given, is the host part of
/// phase k (export, delivery): it runs on a second thread of the worker while the worker
/// goes on with its next phase's device part, one tail in flight a worker (so the card
/// is not left waiting for the disk, and no more than two phases a worker are in
/// memory). A failing phase stops the handing out: the phases in flight finish, the
/// others are not started. Returns the failures by phase.
std::vector<PhaseFailure> run_phases(const std::vector<Worker>& workers, int bins, const Context& ctx,
                                     const std::function<void(const Context&, const Worker&, int)>& phase,
                                     const std::function<void(const Context&, const Worker&, int)>& tail = {}) {
  std::mutex m;
  int next = 0;
  bool stop = false;
  std::vector<PhaseFailure> failures;
  auto failed = [&](int k, const Worker& w, const std::exception_ptr& e) {
    log_error("run: phase " + std::to_string(k) + " failed: " + what_of(e));
    const std::lock_guard<std::mutex> lk(m);
    stop = true;
    failures.push_back({k, w.name, e});
  };
  auto loop = [&](const Worker& w) {
    const LogWorker tag(w.name);
    const ScopedCpuThreads share(w.threads);
    Context wctx = ctx;
    wctx.device = w.device;
    wctx.device_index = w.device_index;
    std::thread pending;  // this worker's tail in flight
    auto wait_tail = [&] {
      if (pending.joinable()) pending.join();
    };
    for (;;) {
      int k = -1;
      {
        const std::lock_guard<std::mutex> lk(m);
        if (stop || next >= bins) break;
        k = next++;
      }
      bool ok = false;
      try {
        phase(wctx, w, k);
        ok = true;
      } catch (...) {
        failed(k, w, std::current_exception());
      }
      wait_tail();
      if (!ok || !tail) continue;
      pending = std::thread([&, k] {
        const LogWorker ttag(w.name);
        const ScopedCpuThreads tshare(w.threads);
        try {
          tail(wctx, w, k);
        } catch (...) {
          failed(k, w, std::current_exception());
        }
      });
    }
    wait_tail();
  };
  if (workers.size() == 1) {
    loop(workers.front());
  } else {
    std::vector<std::thread> threads;
    for (const auto& w : workers) threads.emplace_back(loop, std::cref(w));
    for (auto& t : threads) t.join();
  }
  std::sort(failures.begin(), failures.end(), [](const PhaseFailure& a, const PhaseFailure& b) { return a.phase < b.phase; });
  return failures;
}

/// The ingested stack the phase stages share (inputs.hpp) lives as long as one run.
struct ReleaseStacks {
  ~ReleaseStacks() { release_ingested_stacks(); }
};

std::string now_command(const std::string& what, const std::string& arg) { return "ct4d " + what + " " + arg; }

}  // namespace

int run_run(const Context& ctx_in, const RunArgs& args) {
  const auto t0 = std::chrono::steady_clock::now();
  const ReleaseStacks release;
  Context ctx = ctx_in;
  const std::vector<Worker> workers = parse_devices(args.devices, ctx.device);
  // The shared stages (the prior) on the first GPU worker, else on the CPU.
  const auto gpu = std::find_if(workers.begin(), workers.end(), [](const Worker& w) { return w.device == Device::Cuda; });
  ctx.device = gpu != workers.end() ? Device::Cuda : Device::Cpu;
  ctx.device_index = gpu != workers.end() ? gpu->device_index : 0;
  require_input("acquisition", args.acquisition, true);
  if (args.out.empty()) throw ConfigError("--out", "", "an output folder is needed");
  const fs::path out = fs::absolute(args.out).lexically_normal();
  const fs::path work = args.work.empty() ? out / "work" : fs::absolute(args.work).lexically_normal();
  if (paths_overlap(args.acquisition, out.string()) || paths_overlap(args.acquisition, work.string()))
    throw ConfigError("--out/--work", out.string(), "overlaps the acquisition folder " + args.acquisition);
  std::error_code ec;
  fs::create_directories(work, ec);
  if (ec || !fs::is_directory(work)) throw ConfigError("--work", work.string(), "cannot be made a folder: " + ec.message());
  fs::create_directories(out / "dicom", ec);
  if (ec) throw ConfigError("--out", out.string(), "cannot be made a folder: " + ec.message());
  Lock lock(work / ".lock", true, "run or rerun");
  remove_leftovers(work);
  remove_leftovers(out);
  load_hash_cache(work / "hashes.json");

  // The truth of a ct4d phantom: reconstruct on its grid (unless the fdk grid was set),
  // so that the report compares voxel for voxel.
  std::string truth = args.truth;
  const fs::path auto_truth = fs::path(args.acquisition) / "truth";
  if (truth.empty() && fs::exists(auto_truth / "truth.json", ec)) truth = auto_truth.string();
  if (!truth.empty()) {
    require_input("--phantom-truth", truth, true);
    const fs::path grid = fs::path(truth) / "phase_00.mha";
    require_input("--phantom-truth (phase_00.mha)", grid.string(), false);
    const Volume t = read_volume(grid.string());
    auto set_default = [&](const char* key, const std::string& v) {
      if (ctx.settings.origin(key) == "default") ctx.settings.set(key, v, "the truth's grid (" + grid.string() + ")");
    };
    if (ctx.settings.origin("fdk.size_x") == "default" && ctx.settings.origin("fdk.size_y") == "default")
      set_default("fdk.size_xy", std::to_string(t.size[0]));
    set_default("fdk.size_z", std::to_string(t.size[2]));
    char b[32];
    std::snprintf(b, sizeof b, "%.9g", t.spacing_mm[0]);
    set_default("fdk.spacing_xy_mm", b);
    std::snprintf(b, sizeof b, "%.9g", t.spacing_mm[2]);
    set_default("fdk.spacing_z_mm", b);
    log_info("run: phantom truth " + truth + ": FDK on its grid, quality against it in the report");
  }

  Pipeline p{ctx, Work(work, out), {}};
  p.info.acquisition = fs::absolute(args.acquisition).lexically_normal().string();
  p.info.out = out.string();
  p.info.truth = truth.empty() ? "" : fs::absolute(truth).lexically_normal().string();
  p.info.phantom = args.phantom;
  for (const auto& spec : setting_specs()) p.info.settings[spec.key] = ctx.settings.value(spec.key);
  {
    ojson j;
    j["acquisition"] = p.info.acquisition;
    j["out"] = p.info.out;
    j["truth"] = p.info.truth;
    j["phantom"] = p.info.phantom;
    j["settings"] = p.info.settings;
    write_file_atomic((work / "run.json").string(), j.dump(1) + "\n");
  }

  std::vector<std::pair<std::string, StageOutcome>> stages;
  stages.emplace_back("ingest", p.ingest_stage());
  const VolumeLabel label = label_of_ingest(p.ing().string(), ctx.settings);
  const fs::path idf = work / "identity.json";
  if (!label.identity.complete()) {
    if (!args.phantom)
      throw InputError((p.ing() / "manifest.json").string(), "ingest.identity", "",
                       "the acquisition has no planning CT with Patient ID, Study Instance UID and Frame of Reference "
                       "UID: the DICOM series need them; give --phantom for a phantom (or export the phases with "
                       "ct4d export and the identity options)");
    if (!fs::exists(idf, ec))
      write_file_atomic(idf.string(), ojson({{"study_instance_uid", exporter::new_uid()},
                                             {"frame_of_reference_uid", exporter::new_uid()}})
                                              .dump(1) + "\n");
  } else if (fs::exists(idf, ec)) {
    fs::remove(idf, ec);  // the data carries its identity now
  }
  {
    // The full-scan FDK (the prior) needs the ingested views, not the sorting: it runs
    // beside the sort, its card and its reading overlapping the sort's CPU work.
    StageOutcome sorted, prior;
    std::exception_ptr prior_error;
    std::thread beside([&] {
      try {
        prior = p.prior_stage();
      } catch (...) {
        prior_error = std::current_exception();
      }
    });
    try {
      sorted = p.sort_stage();
    } catch (...) {
      beside.join();
      throw;
    }
    beside.join();
    if (prior_error) std::rethrow_exception(prior_error);
    stages.emplace_back("sort", sorted);
    stages.emplace_back("fdk_prior", prior);
  }
  p.aligned_ct_stages(stages);
  const int bins = p.bins();
  if (args.prepare_only && p.mc_prior())
    throw ConfigError("restore.prior", "mc-fdk", "the motion-compensated prior needs every phase restored once first: "
                      "not with --prepare-only (one task a phase)");
  if (args.prepare_only) {
    log_info("run: ingest, sorting and prior ready in " + work.string() + "; the " + std::to_string(bins) +
             " phases: `ct4d rerun " + work.string() + " --phase K` for K in 0.." + std::to_string(bins - 1) +
             " (one task each), then `ct4d run` again for the report");
    return 0;
  }
  std::vector<PhaseOutcome> phases(static_cast<std::size_t>(bins));
  std::vector<std::string> worker_names;
  for (const auto& w : workers) worker_names.push_back(w.name);
  if (workers.size() > 1)
    log_info("run: " + std::to_string(bins) + " phases on " + std::to_string(workers.size()) + " workers (" +
             std::to_string(std::max(1, workers.front().threads)) + " CPU threads each)");
  std::vector<PhaseFailure> failures;
  if (p.mc_prior()) {
    // First every phase from the full-scan FDK, then the motion-compensated prior from
    // their fields, then every phase again from it (below).
    failures = run_phases(workers, bins, ctx, [&](const Context& wctx, const Worker& w, int k) {
      log_info("run: phase " + std::to_string(k) + " of " + std::to_string(bins) + ", first restore");
      Pipeline wp{wctx, p.work, p.info};
      PhaseOutcome& o = phases[static_cast<std::size_t>(k)];
      o.worker = w.name;
      o.fdk = wp.fdk_stage(k);
      o.first = wp.first_restore_stage(k);
    });
    if (failures.empty()) stages.emplace_back("fdk_mc", p.mc_prior_stage(bins));
  }
  if (failures.empty()) failures = run_phases(workers, bins, ctx, [&](const Context& wctx, const Worker& w, int k) {
    log_info("run: phase " + std::to_string(k) + " of " + std::to_string(bins));
    Pipeline wp{wctx, p.work, p.info};
    PhaseOutcome& o = phases[static_cast<std::size_t>(k)];
    o.worker = w.name;
    // The card's part: the FDK and the restore computed; their outputs are written on
    // the worker's second thread (below) while the card goes on with the next phase.
    o.fdk_write = wp.fdk_stage(k, true);
    try {
      o.restore_write = wp.restore_stage(k, false, true);
    } catch (...) {
      try {
        o.fdk = o.fdk_write();  // the FDK is kept: a run again redoes the restore only
      } catch (const std::exception& e) {
        log_warn("run: phase " + std::to_string(k) + ": its FDK could not be written either: " + e.what());
      }
      o.fdk_write = nullptr;
      throw;  // the restore's error is the phase's
    }
  }, [&](const Context& wctx, const Worker&, int k) {
    Pipeline wp{wctx, p.work, p.info};
    PhaseOutcome& o = phases[static_cast<std::size_t>(k)];
    o.fdk = o.fdk_write();
    o.fdk_write = nullptr;
    o.restore = o.restore_write();
    o.restore_write = nullptr;
    o.exp = wp.export_stage(k);
    o.deliver = wp.deliver_stage(k);
    o.send_status = wp.send_stage(k);
  });
  for (const auto& f : failures) phases[static_cast<std::size_t>(f.phase)].failed = what_of(f.error);
  // Series of bins an earlier sorting had and this one has not.
  for (const auto& e : fs::directory_iterator(out / "dicom")) {
    const std::string n = e.path().filename().string();
    int b = -1;
    if (std::sscanf(n.c_str(), "phase_%d", &b) == 1 && b >= bins && n == "phase_" + two(b)) {
      log_info("run: removing " + e.path().string() + " (bin " + std::to_string(b) + " is no longer sorted)");
      fs::remove_all(e.path(), ec);
    }
  }
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  int redone = 0;
  for (const auto& [n, o] : stages) redone += o.redone;
  for (const auto& o : phases) redone += o.fdk.redone + o.first.redone + o.restore.redone + o.exp.redone + o.deliver.redone;
  // Nothing redone, nothing sent and the report made from these very records: it stands
  // (report.json keeps the times of the run that made it).
  bool sent = false;
  for (const auto& o : phases) sent = sent || o.send_status >= 0;
  const bool report_stands_as_is =
      failures.empty() && redone == 0 && !sent && report_stands(out, report_inputs(p), !p.info.truth.empty());
  if (report_stands_as_is)
    log_info("run: nothing redone; the report made from these stage records stands (" + (out / "report.json").string() + ")");
  else
    write_report(p, stages, phases, wall, now_command("run", p.info.acquisition), worker_names);
  if (!failures.empty()) {
    // The first failure is the run's: its error and exit code. The phases in flight
    // finished and kept their records; `ct4d run` again resumes with the rest.
    int done = 0;
    for (const auto& o : phases) done += !o.worker.empty() && o.failed.empty();
    std::string which;
    for (const auto& f : failures) which += (which.empty() ? "" : ", ") + std::to_string(f.phase) + " (" + f.worker + ")";
    log_error("run: phase" + std::string(failures.size() > 1 ? "s " : " ") + which + " failed; " + std::to_string(done) +
              " phases finished, " + std::to_string(bins - done - static_cast<int>(failures.size())) +
              " not started; report: " + (out / "report.json").string() + "; `ct4d run` again resumes");
    std::rethrow_exception(failures.front().error);
  }
  if (!p.info.truth.empty() && !report_stands_as_is) {
    const auto r0 = std::chrono::steady_clock::now();
    run_report_script(out);
    add_report_script_seconds(out, std::chrono::duration<double>(std::chrono::steady_clock::now() - r0).count());
  }
  {
    const std::lock_guard<std::mutex> lk(hash_cache_mutex());
    char hb[200];
    std::snprintf(hb, sizeof hb, "run: content hashes of %llu files (%.2f GB) took %.1f s", static_cast<unsigned long long>(hash_cost().files),
                  hash_cost().bytes / 1e9, hash_cost().seconds);
    log_info(hb);
  }
  char b[256];
  std::snprintf(b, sizeof b, "run: %d phases -> %s in %.1f s (%d stages run, the others reused); report: %s", bins,
                (out / "dicom").c_str(), wall, redone, (out / "report.json").c_str());
  log_info(b);
  return 0;
}

int run_rerun(const Context& ctx_in, const RerunArgs& args) {
  const auto t0 = std::chrono::steady_clock::now();
  const ReleaseStacks release;
  require_input("work", args.work, true);
  const fs::path work = fs::absolute(args.work).lexically_normal();
  RunInfo info = read_run_info(work);
  // The run's settings, then what this command line changes (--config/--set before the
  // subcommand, then the rerun's own --set). Only what the restore and export read may
  // change: the rest would leave the reused stages out of step.
  Context ctx = ctx_in;
  Settings s;
  for (const auto& [k, v] : info.settings.items()) {
    if (!find_setting(k)) continue;  // a setting of another ct4d version
    s.set(k, v.get<std::string>(), (work / "run.json").string());
  }
  auto changeable = [](const std::string& k) {
    return k.rfind("restore.", 0) == 0 || k.rfind("log.", 0) == 0 || k == "threads" || k == "device";
  };
  for (const auto& spec : setting_specs()) {
    const std::string origin = ctx_in.settings.origin(spec.key);
    if (origin == "default" || ctx_in.settings.value(spec.key) == s.value(spec.key)) continue;
    if (!changeable(spec.key))
      throw ConfigError(spec.key, ctx_in.settings.value(spec.key),
                        "rerun redoes one phase's restore and export: only restore.* settings (and log, threads, "
                        "device) may change; run `ct4d run` again to change " + spec.key);
    s.set(spec.key, ctx_in.settings.value(spec.key), origin);
  }
  for (const auto& a : args.sets) {
    const auto eq = a.find('=');
    const std::string key = a.substr(0, eq);
    if (eq != std::string::npos && find_setting(key) && !changeable(key))
      throw ConfigError(key, a.substr(eq + 1),
                        "rerun redoes one phase's restore and export: only restore.* settings (and log, threads, "
                        "device) may change; run `ct4d run` again to change " + key);
    s.set_assignment(a, "rerun --set");
  }
  ctx.settings = s;
  set_cpu_threads(static_cast<int>(s.get_int("threads")));
  ctx.device = resolve_device(parse_device(s.get_string("device")));

  Pipeline p{ctx, Work(work, info.out), info};
  for (const char* stage : {"ingest", "sort", "fdk_prior"})
    if (!p.work.record(stage))
      throw InputError(p.work.record_path(stage).string(), "record", stage,
                       "missing: run `ct4d run` on the acquisition first (rerun reuses its ingest, sorting and prior)");
  const int bins = p.bins();
  if (args.phase < 0 || args.phase >= bins)
    throw ConfigError("--phase", std::to_string(args.phase), "the sorting has bins 0.." + std::to_string(bins - 1));
  Lock shared(work / ".lock", false, "run");
  Lock mine(work / (".lock-phase_" + two(args.phase)), true, "rerun of phase " + std::to_string(args.phase));
  remove_leftovers(work / "recon", "_" + two(args.phase) + ".");
  remove_leftovers(work / "export", "phase_" + two(args.phase));
  remove_leftovers(fs::path(info.out) / "dicom", "phase_" + two(args.phase));
  load_hash_cache(work / "hashes.json");

  // The phase's FDK is reused as the run left it (rerun changes the restore only); the
  // others' outcomes are their records.
  auto recorded = [&](const std::string& stage) {
    const auto r = p.work.record(stage);
    return StageOutcome{r ? r->value("seconds", 0.0) : 0.0, false};
  };
  std::vector<std::pair<std::string, StageOutcome>> stages;
  for (const char* st : {"ingest", "sort", "fdk_prior"}) stages.emplace_back(st, recorded(st));
  {
    // A rerun may ask for the planning-CT prior first. Reruns of other phases at once
    // (one cluster task a phase) take turns: the first makes it, the others reuse it.
    Lock prior_turn(work / ".lock-prior", true, "prior stages", true);
    p.aligned_ct_stages(stages);
  }
  std::vector<PhaseOutcome> phases(static_cast<std::size_t>(bins));
  PhaseOutcome& o = phases[static_cast<std::size_t>(args.phase)];
  o.fdk = p.fdk_stage(args.phase);  // reused unless this phase never ran (a cluster task)
  // restore.prior mc-fdk: the first restore under this rerun's settings too, so that
  // the second is kept or not against a first made alike.
  if (p.mc_prior()) o.first = p.first_restore_stage(args.phase);
  o.restore = p.restore_stage(args.phase, args.force);
  o.exp = p.export_stage(args.phase);
  o.deliver = p.deliver_stage(args.phase);
  o.send_status = p.send_stage(args.phase);
  // The report, one rerun at a time, from the other phases' records as they stand now
  // (not as they stood when this rerun began): the last rerun to finish reports them all.
  Lock report_turn(work / ".lock-report", true, "report", true);
  for (int k = 0; k < bins; ++k) {
    if (k == args.phase) continue;
    PhaseOutcome& other = phases[static_cast<std::size_t>(k)];
    other.fdk = recorded("fdk_" + two(k));
    other.restore = recorded("restore_" + two(k));
    other.exp = recorded("export_" + two(k));
    other.deliver = recorded("deliver_" + two(k));
  }
  const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const bool all = write_report(p, stages, phases, wall, now_command("rerun", work.string() + " --phase " + std::to_string(args.phase)));
  if (!info.truth.empty() && all) run_report_script(info.out);
  char b[256];
  std::snprintf(b, sizeof b, "rerun: phase %d %s in %.1f s -> %s", args.phase,
                o.restore.redone ? "restored and exported" : "up to date (nothing redone; --force redoes it)", wall,
                p.series_of(args.phase).c_str());
  log_info(b);
  return 0;
}

}  // namespace ct4d::pipeline
