// `ct4d send` and `ct4d send-status`: C-STORE of exported series through the outbox
// (export/: DcmSCU, the outbox on disk, the delivery journal).
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <iostream>

#include <nlohmann/json.hpp>

#include "commands.hpp"
#include "ct4d/core/errors.hpp"
#include "ct4d/export.hpp"
#include "inputs.hpp"
#include "log.hpp"
#include "outputs.hpp"

namespace ct4d::pipeline {

namespace fs = std::filesystem;

namespace {

exporter::SendOptions send_options(const Context& ctx) {
  exporter::SendOptions o;
  o.calling_aet = ctx.settings.get_string("send.calling_aet");
  o.connect_timeout_s = ctx.settings.get_double("send.connect_timeout_s");
  o.dimse_timeout_s = ctx.settings.get_double("send.dimse_timeout_s");
  o.retries = static_cast<int>(ctx.settings.get_int("send.retries"));
  o.backoff_s = ctx.settings.get_double("send.backoff_s");
  o.associations = static_cast<int>(ctx.settings.get_int("send.associations"));
  o.tls_ca_file = ctx.settings.get_string("send.tls_ca_file");
  o.tls_cert_file = ctx.settings.get_string("send.tls_cert_file");
  o.tls_key_file = ctx.settings.get_string("send.tls_key_file");
  if (o.calling_aet.empty() || o.calling_aet.size() > 16)
    throw ConfigError("send.calling_aet", o.calling_aet, "an AE title is 1..16 characters");
  return o;
}

/// The outbox: the option, else send.outbox, else "outbox" beside the export folder.
std::string outbox_path(const Context& ctx, const std::string& option, const std::string& export_dir) {
  if (!option.empty()) return option;
  const std::string s = ctx.settings.get_string("send.outbox");
  if (!s.empty()) return s;
  if (export_dir.empty()) throw ConfigError("--outbox", "", "no outbox: give --outbox or set send.outbox");
  fs::path e = fs::path(export_dir);
  if (!e.has_filename()) e = e.parent_path();
  return (e.parent_path() / "outbox").string();
}

/// Delivers what the outbox holds (only `jobs` when not empty) and reports.
int deliver(const Context& ctx, exporter::Outbox& box, const std::vector<std::string>& jobs) {
  // The nodes as configured now: a corrected address applies to what waits.
  std::vector<exporter::DicomNode> nodes;
  try {
    nodes = exporter::parse_nodes(ctx.settings.get_string("send.nodes"));
  } catch (const InvalidArgument& e) {
    throw ConfigError("send.nodes", ctx.settings.get_string("send.nodes"), e.what());
  }
  const exporter::DeliveryReport r =
      box.deliver(send_options(ctx), jobs, [](const std::string& line) { log_info(line); }, nodes);
  for (const auto& j : r.delivered)
    log_info("send: delivered " + j.description + " (" + std::to_string(j.instances) + " instances) to " + j.node.name +
             " (" + j.node.ae_title + "@" + j.node.host + ":" + std::to_string(j.node.port) + ")");
  for (const auto& j : r.queued)
    log_error("send: NOT delivered: " + j.description + " to " + j.node.name + ", " + std::to_string(j.accepted) + "/" +
              std::to_string(j.instances) + " instances accepted after " + std::to_string(j.attempts) +
              " attempts: " + j.last_error + "; kept in " + box.dir() + "/pending/" + j.id);
  if (!r.queued.empty()) {
    log_error("send: " + std::to_string(r.queued.size()) + " series wait in the outbox " + box.dir() +
              "; `ct4d send --retry --outbox " + box.dir() + "` delivers them later");
    return 1;
  }
  return 0;
}

}  // namespace

std::vector<exporter::DicomNode> select_nodes(const Context& ctx, const std::vector<std::string>& names) {
  if (names.empty()) return {};
  const std::string spec = ctx.settings.get_string("send.nodes");
  std::vector<exporter::DicomNode> all;
  try {
    all = exporter::parse_nodes(spec);
  } catch (const InvalidArgument& e) {
    throw ConfigError("send.nodes", spec, e.what());
  }
  std::vector<exporter::DicomNode> out;
  for (const auto& n : names) {
    auto it = std::find_if(all.begin(), all.end(), [&](const exporter::DicomNode& x) { return x.name == n; });
    if (it == all.end()) {
      std::string known;
      for (const auto& x : all) known += (known.empty() ? "" : ", ") + x.name;
      throw ConfigError("--send", n, "not a configured node (send.nodes: " + (known.empty() ? "none" : known) + ")");
    }
    out.push_back(*it);
  }
  return out;
}

int send_export(const Context& ctx, const std::string& export_dir, const std::vector<exporter::DicomNode>& nodes,
                const std::string& outbox_option) {
  const fs::path dir(export_dir);
  const nlohmann::json summary = read_json((dir / "export.json").string());
  // Every series of the export: the CT series (folders), then each registration object.
  std::vector<std::pair<std::string, std::vector<std::string>>> series;  // description, files
  try {
    for (const auto& s : summary.at("series")) {
      const fs::path folder = dir / s.at("folder").get<std::string>();
      std::vector<std::string> files;
      for (const auto& e : fs::directory_iterator(folder))
        if (e.path().extension() == ".dcm") files.push_back(e.path().string());
      std::sort(files.begin(), files.end());
      if (files.size() != s.at("images").get<std::size_t>())
        throw InputError(folder.string(), "images", std::to_string(files.size()),
                         "export.json says " + std::to_string(s.at("images").get<std::size_t>()));
      series.emplace_back(s.value("description", s.at("folder").get<std::string>()), files);
      if (s.at("folder") == "prior") series.back().first = "CT prior (full scan)";
    }
    if (summary.contains("registrations"))
      for (const auto& r : summary.at("registrations"))
        series.push_back({r.at("description").get<std::string>(), {(dir / r.at("file").get<std::string>()).string()}});
  } catch (const nlohmann::json::exception& e) {
    throw InputError((dir / "export.json").string(), "series", "", std::string("not a ct4d export summary: ") + e.what());
  }
  const std::string box_dir = outbox_path(ctx, outbox_option, export_dir);
  exporter::Outbox box(box_dir);
  std::vector<std::string> jobs;
  for (const auto& node : nodes)
    for (const auto& [desc, files] : series) jobs.push_back(box.enqueue(node, files, desc, fs::absolute(dir).string()).id);
  log_info("send: " + std::to_string(jobs.size()) + " series queued in " + box_dir);
  return deliver(ctx, box, jobs);
}

int run_send(const Context& ctx, const SendArgs& a) {
  if (a.retry) {
    if (!a.export_dir.empty() || !a.to.empty())
      throw ConfigError("--retry", "", "retries what the outbox holds; give no export folder and no --to");
    const std::string box_dir = outbox_path(ctx, a.outbox, "");
    require_input("--outbox", box_dir, true);
    exporter::Outbox box(box_dir);
    const auto pending = box.pending();
    if (pending.empty()) {
      log_info("send: the outbox " + box_dir + " holds nothing to deliver");
      return 0;
    }
    log_info("send: retrying " + std::to_string(pending.size()) + " series from " + box_dir);
    return deliver(ctx, box, {});
  }
  if (a.export_dir.empty() || a.to.empty())
    throw ConfigError("send", "", "give an export folder and --to NODE, or --retry");
  require_input("export", a.export_dir, true);
  return send_export(ctx, a.export_dir, select_nodes(ctx, a.to), a.outbox);
}

int run_send_status(const Context& ctx, const SendStatusArgs& a) {
  require_input("outbox", a.outbox, true);
  if (!fs::is_directory(fs::path(a.outbox) / "pending"))
    throw InputError(a.outbox, "pending", "", "not a ct4d outbox (no pending/ folder)");
  const exporter::Outbox box(a.outbox, false);  // read only: works while a send runs
  const auto pending = box.pending();
  const auto delivered = box.delivered();
  auto to_json = [](const exporter::OutboxJob& j) {
    return nlohmann::json{{"job", j.id},
                          {"node", j.node.name},
                          {"ae_title", j.node.ae_title},
                          {"host", j.node.host},
                          {"port", j.node.port},
                          {"series_instance_uid", j.series_instance_uid},
                          {"description", j.description},
                          {"instances", j.instances},
                          {"accepted", j.accepted},
                          {"attempts", j.attempts},
                          {"queued_at", j.queued_at},
                          {"last_attempt_at", j.last_attempt_at},
                          {"delivered_at", j.delivered_at},
                          {"last_error", j.last_error}};
  };
  if (a.json) {
    nlohmann::json o{{"outbox", a.outbox}, {"pending", nlohmann::json::array()}, {"delivered", nlohmann::json::array()}};
    for (const auto& j : pending) o["pending"].push_back(to_json(j));
    for (const auto& j : delivered) o["delivered"].push_back(to_json(j));
    std::cout << o.dump(2) << "\n";
    return 0;
  }
  std::cout << "outbox " << a.outbox << ": " << pending.size() << " series pending, " << delivered.size()
            << " delivered\n";
  for (const auto& j : pending)
    std::cout << "  PENDING   " << j.description << " -> " << j.node.name << " (" << j.node.ae_title << "@" << j.node.host
              << ":" << j.node.port << "): " << j.accepted << "/" << j.instances << " accepted, " << j.attempts
              << " attempts, queued " << j.queued_at << (j.last_error.empty() ? "" : ", last error: " + j.last_error)
              << "\n";
  for (const auto& j : delivered)
    std::cout << "  DELIVERED " << j.description << " -> " << j.node.name << ": " << j.instances << " instances at "
              << j.delivered_at << " (" << j.attempts << " attempts)\n";
  return 0;
}

}  // namespace ct4d::pipeline
