// C-STORE delivery through DCMTK's DcmSCU, with an outbox on disk and a journal.
#include <dcmtk/config/osconfig.h>
#include <dcmtk/dcmdata/dcdeftag.h>
#include <dcmtk/dcmdata/dcfilefo.h>
#include <dcmtk/dcmdata/dcuid.h>
#include <dcmtk/dcmnet/diutil.h>
#include <dcmtk/dcmnet/scu.h>
#include <dcmtk/dcmtls/tlsscu.h>
#include <dcmtk/oflog/oflog.h>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <exception>
#include <mutex>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <memory>
#include <set>
#include <sstream>
#include <system_error>
#include <thread>

#include <nlohmann/json.hpp>

#include "ct4d/core/errors.hpp"
#include "ct4d/core/file_io.hpp"
#include "ct4d/export.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace ct4d::exporter {

namespace {

std::string now_iso() {
  const auto t = std::chrono::system_clock::now();
  const std::time_t s = std::chrono::system_clock::to_time_t(t);
  const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(t.time_since_epoch()).count() % 1000;
  std::tm tm{};
  gmtime_r(&s, &tm);
  char b[40];
  std::strftime(b, sizeof b, "%Y-%m-%dT%H:%M:%S", &tm);
  char out[48];
  std::snprintf(out, sizeof out, "%s.%03dZ", b, static_cast<int>(ms));
  return out;
}

bool valid_ae(const std::string& a) {
  if (a.empty() || a.size() > 16 || a.find('\\') != std::string::npos) return false;
  for (char c : a)
    if (c < 0x20 || c > 0x7e) return false;
  return a.find_first_not_of(' ') != std::string::npos;
}

json node_json(const DicomNode& n) {
  return {{"name", n.name}, {"ae_title", n.ae_title}, {"host", n.host}, {"port", n.port}, {"tls", n.tls}};
}

/// One instance of a job as job.json keeps it.
struct Instance {
  std::string file, sop_class_uid, sop_instance_uid;
  bool accepted = false;
};

struct JobFile {
  OutboxJob job;
  std::vector<Instance> instances;
};

json to_json(const JobFile& j) {
  json o;
  o["id"] = j.job.id;
  o["node"] = node_json(j.job.node);
  o["series_instance_uid"] = j.job.series_instance_uid;
  o["description"] = j.job.description;
  o["source"] = j.job.source;
  o["queued_at"] = j.job.queued_at;
  o["last_attempt_at"] = j.job.last_attempt_at;
  o["delivered_at"] = j.job.delivered_at;
  o["attempts"] = j.job.attempts;
  o["last_error"] = j.job.last_error;
  o["delivered"] = j.job.delivered;
  json in = json::array();
  for (const auto& i : j.instances)
    in.push_back({{"file", i.file}, {"sop_class_uid", i.sop_class_uid}, {"sop_instance_uid", i.sop_instance_uid},
                  {"accepted", i.accepted}});
  o["instances"] = in;
  return o;
}

JobFile read_job(const fs::path& dir) {
  const fs::path p = dir / "job.json";
  json o;
  try {
    std::ifstream in(p);
    if (!in) throw InputError(p.string(), "file", "", "cannot read the job");
    in >> o;
    JobFile j;
    j.job.id = o.at("id").get<std::string>();
    const json& n = o.at("node");
    j.job.node = {n.at("name").get<std::string>(), n.at("ae_title").get<std::string>(), n.at("host").get<std::string>(),
                  n.at("port").get<int>(), n.value("tls", false)};
    j.job.series_instance_uid = o.at("series_instance_uid").get<std::string>();
    j.job.description = o.value("description", "");
    j.job.source = o.value("source", "");
    j.job.queued_at = o.value("queued_at", "");
    j.job.last_attempt_at = o.value("last_attempt_at", "");
    j.job.delivered_at = o.value("delivered_at", "");
    j.job.attempts = o.value("attempts", 0);
    j.job.last_error = o.value("last_error", "");
    j.job.delivered = o.value("delivered", false);
    for (const auto& i : o.at("instances"))
      j.instances.push_back({i.at("file").get<std::string>(), i.at("sop_class_uid").get<std::string>(),
                             i.at("sop_instance_uid").get<std::string>(), i.at("accepted").get<bool>()});
    j.job.instances = static_cast<int>(j.instances.size());
    j.job.accepted = 0;
    for (const auto& i : j.instances) j.job.accepted += i.accepted ? 1 : 0;
    return j;
  } catch (const json::exception& e) {
    throw InputError(p.string(), "job", "", std::string("not a ct4d outbox job: ") + e.what());
  }
}

void save_job(const fs::path& dir, const JobFile& j) { write_file_atomic((dir / "job.json").string(), to_json(j).dump(1) + "\n"); }

/// Appends one line to the journal, fsynced.
void journal(const std::string& outbox, json line) {
  line["time"] = now_iso();
  const std::string path = (fs::path(outbox) / "journal.jsonl").string();
  const std::string text = line.dump() + "\n";
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND, 0644);
  if (fd < 0) throw OutputError(path, "cannot open the delivery journal");
  const ssize_t w = ::write(fd, text.data(), text.size());
  const int s = ::fsync(fd);
  ::close(fd);
  if (w != static_cast<ssize_t>(text.size()) || s != 0) throw OutputError(path, "cannot append to the delivery journal");
}

json job_line(const JobFile& j, const std::string& event) {
  return {{"event", event},
          {"job", j.job.id},
          {"node", node_json(j.job.node)},
          {"series_instance_uid", j.job.series_instance_uid},
          {"description", j.job.description},
          {"instances", j.instances.size()},
          {"accepted", j.job.accepted},
          {"attempts", j.job.attempts}};
}

std::string status_text(Uint16 s) {
  char b[16];
  std::snprintf(b, sizeof b, "0x%04X", s);
  return b;
}

/// C-STORE status classes (PS3.4 B.2.3, PS3.7 C): success, warnings (coercion, elements
/// discarded, data set does not match the SOP class) count as accepted.
bool accepted_status(Uint16 s) { return s == 0x0000 || s == 0xB000 || s == 0xB006 || s == 0xB007; }

/// One association: sends every instance not yet accepted. Returns the error of the
/// attempt (empty: every instance accepted). Persists the job as instances are accepted.
std::string attempt(const fs::path& jobdir, JobFile& j, const SendOptions& opt,
                    const std::function<void(const std::string&)>& progress, int& sent) {
  sent = 0;
  std::set<std::string> classes;
  for (const auto& i : j.instances)
    if (!i.accepted) classes.insert(i.sop_class_uid);
  if (classes.empty()) return "";
  // DCMTK's network log: warnings and errors only (what failed is in the journal and the report).
  static const bool quiet = [] {
    OFLog::configure(OFLogger::WARN_LOG_LEVEL);
    return true;
  }();
  (void)quiet;
  std::unique_ptr<DcmSCU> scu_ptr;
  if (j.job.node.tls) {
    if (opt.tls_ca_file.empty()) return "node " + j.job.node.name + " uses TLS but no trusted certificate is set (send.tls_ca_file)";
    if (opt.tls_cert_file.empty() != opt.tls_key_file.empty())
      return "send.tls_cert_file and send.tls_key_file go together";
    for (const auto* f : {&opt.tls_ca_file, &opt.tls_cert_file, &opt.tls_key_file})
      if (!f->empty() && !fs::is_regular_file(*f)) return "TLS file " + *f + " does not exist";
    auto tls = std::make_unique<DcmTLSSCU>();
    tls->addTrustedCertFile(opt.tls_ca_file.c_str());
    tls->setPeerCertVerification(DCV_requireCertificate);
    if (!opt.tls_cert_file.empty()) tls->enableAuthentication(opt.tls_key_file.c_str(), opt.tls_cert_file.c_str());
    scu_ptr = std::move(tls);
  } else {
    scu_ptr = std::make_unique<DcmSCU>();
  }
  DcmSCU& scu = *scu_ptr;
  scu.setAETitle(opt.calling_aet.c_str());
  scu.setPeerAETitle(j.job.node.ae_title.c_str());
  scu.setPeerHostName(j.job.node.host.c_str());
  scu.setPeerPort(static_cast<Uint16>(j.job.node.port));
  const Uint32 acse = static_cast<Uint32>(std::max(1.0, std::ceil(opt.connect_timeout_s)));
  scu.setACSETimeout(acse);
  scu.setConnectionTimeout(static_cast<Sint32>(acse));
  scu.setDIMSEBlockingMode(DIMSE_NONBLOCKING);
  scu.setDIMSETimeout(static_cast<Uint32>(std::max(1.0, std::ceil(opt.dimse_timeout_s))));
  OFList<OFString> ts;
  ts.push_back(UID_LittleEndianExplicitTransferSyntax);
  ts.push_back(UID_LittleEndianImplicitTransferSyntax);
  for (const auto& c : classes) scu.addPresentationContext(c.c_str(), ts);
  OFCondition c = scu.initNetwork();
  if (c.bad()) return std::string("network setup failed: ") + c.text();
  c = scu.negotiateAssociation();
  const std::string where = j.job.node.ae_title + "@" + j.job.node.host + ":" + std::to_string(j.job.node.port);
  if (c.bad()) return "no association with " + where + ": " + c.text();
  std::string error;
  int since_save = 0;
  for (auto& i : j.instances) {
    if (i.accepted) continue;
    const T_ASC_PresentationContextID pc = scu.findPresentationContextID(i.sop_class_uid.c_str(), "");
    if (pc == 0) {
      if (error.empty()) error = where + " accepted no presentation context for SOP class " + i.sop_class_uid;
      continue;
    }
    Uint16 status = 0;
    const std::string file = (jobdir / i.file).string();
    c = scu.sendSTORERequest(pc, OFFilename(file.c_str()), nullptr, status);
    if (c.bad()) {
      error = "connection to " + where + " lost while sending instance " + i.sop_instance_uid + ": " + c.text();
      break;
    }
    ++sent;
    if (accepted_status(status)) {
      i.accepted = true;
      ++j.job.accepted;
      if (status != 0 && progress) progress("send: " + where + " accepted " + i.file + " with warning status " + status_text(status));
      if (++since_save >= 50) {
        save_job(jobdir, j);
        since_save = 0;
      }
    } else if (error.empty()) {
      error = where + " refused instance " + i.sop_instance_uid + " (" + i.file + ") with status " + status_text(status);
    }
  }
  save_job(jobdir, j);
  if (scu.isConnected()) {
    if (error.rfind("connection", 0) == 0) scu.abortAssociation();
    else scu.releaseAssociation();
  }
  if (error.empty() && j.job.accepted != static_cast<int>(j.instances.size()))
    error = std::to_string(j.instances.size() - j.job.accepted) + " instances not accepted";
  return error;
}

}  // namespace

std::vector<DicomNode> parse_nodes(const std::string& spec) {
  std::vector<DicomNode> out;
  std::stringstream ss(spec);
  std::string e;
  while (std::getline(ss, e, ',')) {
    while (!e.empty() && e.front() == ' ') e.erase(e.begin());
    while (!e.empty() && e.back() == ' ') e.pop_back();
    if (e.empty()) continue;
    const auto bad = [&](const std::string& why) {
      return InvalidArgument("send.nodes: '" + e + "': " + why + " (expected NAME=AETITLE@HOST:PORT or .../tls)");
    };
    const auto eq = e.find('='), at = e.rfind('@'), colon = e.rfind(':');
    if (eq == std::string::npos || at == std::string::npos || colon == std::string::npos || !(eq < at && at < colon))
      throw bad("malformed");
    DicomNode n;
    n.name = e.substr(0, eq);
    n.ae_title = e.substr(eq + 1, at - eq - 1);
    n.host = e.substr(at + 1, colon - at - 1);
    std::string port = e.substr(colon + 1);
    if (port.size() > 4 && port.compare(port.size() - 4, 4, "/tls") == 0) {
      n.tls = true;
      port.resize(port.size() - 4);
    }
    if (n.name.empty() || n.name.find_first_of(" /") != std::string::npos) throw bad("bad node name");
    if (!valid_ae(n.ae_title)) throw bad("AE title '" + n.ae_title + "' is not 1..16 printable characters");
    if (n.host.empty()) throw bad("no host");
    if (port.empty() || port.find_first_not_of("0123456789") != std::string::npos || port.size() > 5 ||
        std::stoi(port) < 1 || std::stoi(port) > 65535)
      throw bad("port '" + port + "' is not 1..65535");
    n.port = std::stoi(port);
    for (const auto& o : out)
      if (o.name == n.name) throw bad("node name '" + n.name + "' given twice");
    out.push_back(n);
  }
  return out;
}

Outbox::Outbox(std::string dir, bool exclusive) : dir_(std::move(dir)) {
  std::error_code ec;
  fs::create_directories(fs::path(dir_) / "pending", ec);
  fs::create_directories(fs::path(dir_) / "delivered", ec);
  if (ec || !fs::is_directory(fs::path(dir_) / "pending"))
    throw OutputError(dir_, "cannot create the outbox: " + (ec ? ec.message() : std::string("not a folder")));
  if (!exclusive) return;
  const std::string lock = (fs::path(dir_) / ".lock").string();
  lock_fd_ = ::open(lock.c_str(), O_RDWR | O_CREAT, 0644);
  if (lock_fd_ < 0) throw OutputError(lock, "cannot open the outbox lock");
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    ::close(lock_fd_);
    lock_fd_ = -1;
    throw Error("outbox " + dir_ + " is in use by another ct4d process (" + lock + " is locked)");
  }
}

Outbox::~Outbox() {
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

void Outbox::require_lock() const {
  if (lock_fd_ < 0) throw InvalidArgument("outbox " + dir_ + " opened to read only");
}

OutboxJob Outbox::enqueue(const DicomNode& node, const std::vector<std::string>& files, const std::string& description,
                          const std::string& source) {
  require_lock();
  if (files.empty()) throw InvalidArgument("outbox: a series without files");
  JobFile j;
  for (const auto& f : files) {
    DcmFileFormat ff;
    const OFCondition c = ff.loadFile(f.c_str());
    if (c.bad()) throw InputError(f, "file", "", std::string("not readable as DICOM: ") + c.text());
    OFString cls, inst, series;
    ff.getDataset()->findAndGetOFString(DCM_SOPClassUID, cls);
    ff.getDataset()->findAndGetOFString(DCM_SOPInstanceUID, inst);
    ff.getDataset()->findAndGetOFString(DCM_SeriesInstanceUID, series);
    if (cls.empty()) throw InputError(f, "SOPClassUID", "", "missing");
    if (inst.empty()) throw InputError(f, "SOPInstanceUID", "", "missing");
    if (j.job.series_instance_uid.empty()) j.job.series_instance_uid = series.c_str();
    if (j.job.series_instance_uid != series.c_str())
      throw InputError(f, "SeriesInstanceUID", series.c_str(), "differs from " + files.front() + "'s: one series a job");
    char name[32];
    std::snprintf(name, sizeof name, "%05zu.dcm", j.instances.size() + 1);
    j.instances.push_back({name, cls.c_str(), inst.c_str(), false});
  }
  j.job.node = node;
  j.job.description = description;
  j.job.source = source;
  j.job.queued_at = now_iso();
  j.job.instances = static_cast<int>(files.size());
  // A unique, readable job name: time, node, the series UID's tail.
  std::string tail = j.job.series_instance_uid.substr(j.job.series_instance_uid.size() > 12 ? j.job.series_instance_uid.size() - 12 : 0);
  std::string stamp = j.job.queued_at;
  for (char& ch : stamp)
    if (ch == ':' || ch == '.' || ch == '-') ch = '_';
  j.job.id = stamp + "_" + node.name + "_" + tail;
  const fs::path final_dir = fs::path(dir_) / "pending" / j.job.id;
  const fs::path staging = fs::path(dir_) / "pending" / ("." + j.job.id + ".partial");
  std::error_code ec;
  if (fs::exists(final_dir)) throw OutputError(final_dir.string(), "an outbox job of this name exists");
  fs::remove_all(staging, ec);
  fs::create_directories(staging, ec);
  if (ec) throw OutputError(staging.string(), "cannot create: " + ec.message());
  try {
    for (std::size_t k = 0; k < files.size(); ++k) {
      const fs::path dst = staging / j.instances[k].file;
      fs::create_hard_link(files[k], dst, ec);
      if (ec) {
        ec.clear();
        fs::copy_file(files[k], dst, ec);
        if (ec) throw OutputError(dst.string(), "cannot copy " + files[k] + " into the outbox: " + ec.message());
        sync_path(dst.string());
      }
    }
    save_job(staging, j);
    sync_path(staging.string());
    fs::rename(staging, final_dir, ec);
    if (ec) throw OutputError(final_dir.string(), "cannot rename the queued job into place: " + ec.message());
    sync_path((fs::path(dir_) / "pending").string());
  } catch (...) {
    fs::remove_all(staging, ec);
    throw;
  }
  journal(dir_, job_line(j, "queued"));
  return j.job;
}

std::vector<OutboxJob> Outbox::pending() const {
  std::vector<OutboxJob> out;
  std::vector<fs::path> dirs;
  for (const auto& e : fs::directory_iterator(fs::path(dir_) / "pending"))
    if (e.is_directory() && e.path().filename().string().front() != '.') dirs.push_back(e.path());
  std::sort(dirs.begin(), dirs.end());
  for (const auto& d : dirs) out.push_back(read_job(d).job);
  return out;
}

std::vector<OutboxJob> Outbox::delivered() const {
  std::vector<OutboxJob> out;
  std::vector<fs::path> dirs;
  for (const auto& e : fs::directory_iterator(fs::path(dir_) / "delivered"))
    if (e.is_directory() && e.path().filename().string().front() != '.') dirs.push_back(e.path());
  std::sort(dirs.begin(), dirs.end());
  for (const auto& d : dirs) out.push_back(read_job(d).job);
  return out;
}

DeliveryReport Outbox::deliver(const SendOptions& opt, const std::vector<std::string>& only,
                               const std::function<void(const std::string&)>& progress_in,
                               const std::vector<DicomNode>& nodes) {
  require_lock();
  if (!valid_ae(opt.calling_aet)) throw InvalidArgument("send: calling AE title '" + opt.calling_aet + "' is not 1..16 characters");
  if (opt.associations < 1) throw InvalidArgument("send: associations must be >= 1");
  std::vector<OutboxJob> todo;
  for (const OutboxJob& pj : pending())
    if (only.empty() || std::find(only.begin(), only.end(), pj.id) != only.end()) todo.push_back(pj);
  std::mutex log_mutex;  // the journal and the progress callback, shared by the workers
  const std::function<void(const std::string&)> progress = [&](const std::string& line) {
    if (!progress_in) return;
    std::lock_guard<std::mutex> lock(log_mutex);
    progress_in(line);
  };
  auto log_event = [&](const json& line) {
    std::lock_guard<std::mutex> lock(log_mutex);
    journal(dir_, line);
  };
  // One job: up to 1 + retries associations with backoff in between.
  auto run_job = [&](const OutboxJob& pj) -> std::pair<bool, OutboxJob> {
    const fs::path jobdir = fs::path(dir_) / "pending" / pj.id;
    JobFile j = read_job(jobdir);
    for (const auto& n : nodes)
      if (n.name == j.job.node.name && (n.ae_title != j.job.node.ae_title || n.host != j.job.node.host ||
                                        n.port != j.job.node.port || n.tls != j.job.node.tls)) {
        progress("send: node " + n.name + " is now " + n.ae_title + "@" + n.host + ":" + std::to_string(n.port) +
                 " (queued for " + j.job.node.ae_title + "@" + j.job.node.host + ":" + std::to_string(j.job.node.port) + ")");
        j.job.node = n;
        save_job(jobdir, j);
      }
    double wait = opt.backoff_s;
    std::string error;
    for (int a = 0; a <= opt.retries; ++a) {
      if (a > 0) {
        progress("send: retry " + std::to_string(a) + " of " + j.job.id + " in " + std::to_string(wait) + " s");
        std::this_thread::sleep_for(std::chrono::duration<double>(wait));
        wait *= 2;
      }
      ++j.job.attempts;
      j.job.last_attempt_at = now_iso();
      int sent = 0;
      error = attempt(jobdir, j, opt, progress, sent);
      j.job.last_error = error;
      save_job(jobdir, j);
      json line = job_line(j, error.empty() ? "delivered" : "attempt_failed");
      line["sent"] = sent;
      if (!error.empty()) line["error"] = error;
      log_event(line);
      progress("send: " + j.job.description + " -> " + j.job.node.name + ": " + std::to_string(j.job.accepted) + "/" +
               std::to_string(j.instances.size()) + " accepted" + (error.empty() ? "" : ": " + error));
      if (error.empty()) break;
    }
    if (!error.empty()) {
      json l = job_line(j, "queued_for_retry");
      l["error"] = error;
      log_event(l);
      return {false, j.job};
    }
    j.job.delivered = true;
    j.job.delivered_at = now_iso();
    const fs::path done = fs::path(dir_) / "delivered" / j.job.id;
    const fs::path done_tmp = fs::path(dir_) / "delivered" / ("." + j.job.id + ".partial");
    std::error_code ec;
    fs::create_directories(done_tmp, ec);
    save_job(done_tmp, j);
    fs::rename(done_tmp, done, ec);
    if (ec) throw OutputError(done.string(), "cannot record the delivery: " + ec.message());
    fs::remove_all(jobdir, ec);  // the record stays in delivered/, the instance copies go
    if (ec) throw OutputError(jobdir.string(), "delivered, but cannot remove the outbox copy: " + ec.message());
    return {true, j.job};
  };
  // Up to `associations` jobs at once (a node that answers each C-STORE slowly is
  // latency bound, not bandwidth bound).
  std::vector<std::pair<bool, OutboxJob>> results(todo.size());
  std::vector<std::exception_ptr> errors(todo.size());
  std::atomic<std::size_t> next{0};
  auto work = [&] {
    for (std::size_t k; (k = next++) < todo.size();) try {
        results[k] = run_job(todo[k]);
      } catch (...) {
        errors[k] = std::current_exception();
      }
  };
  std::vector<std::thread> pool;
  const std::size_t n = std::min<std::size_t>(todo.size(), static_cast<std::size_t>(opt.associations));
  for (std::size_t t = 1; t < n; ++t) pool.emplace_back(work);
  work();
  for (auto& t : pool) t.join();
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
  DeliveryReport report;
  for (const auto& [ok, job] : results) (ok ? report.delivered : report.queued).push_back(job);
  return report;
}

}  // namespace ct4d::exporter
