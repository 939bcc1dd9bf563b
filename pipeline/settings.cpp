#include "settings.hpp"

#include <yaml-cpp/yaml.h>

#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <sstream>

#include "ct4d/core/errors.hpp"

namespace ct4d::pipeline {

namespace {

const char* type_name(SettingType t) {
  switch (t) {
    case SettingType::Bool: return "a boolean (true/false)";
    case SettingType::Int: return "an integer";
    case SettingType::Double: return "a number";
    case SettingType::String: return "text";
  }
  return "?";
}

bool parse_bool(const std::string& s, bool& out) {
  if (s == "true" || s == "True" || s == "yes" || s == "on" || s == "1") return out = true, true;
  if (s == "false" || s == "False" || s == "no" || s == "off" || s == "0") return out = false, true;
  return false;
}

bool parse_double(const std::string& s, double& out) {
  if (s.empty()) return false;
  errno = 0;
  char* end = nullptr;
  out = std::strtod(s.c_str(), &end);
  return end == s.c_str() + s.size() && errno != ERANGE && std::isfinite(out);
}

bool parse_int(const std::string& s, long long& out) {
  if (s.empty()) return false;
  errno = 0;
  char* end = nullptr;
  out = std::strtoll(s.c_str(), &end, 10);
  return end == s.c_str() + s.size() && errno != ERANGE;
}

std::string fmt_num(double v) {
  std::ostringstream os;
  os << v;
  return os.str();
}

void check_value(const SettingSpec& spec, const std::string& v, const std::string& origin) {
  const std::string where = origin.empty() ? "" : " (from " + origin + ")";
  switch (spec.type) {
    case SettingType::Bool: {
      bool b;
      if (!parse_bool(v, b)) throw ConfigError(spec.key, v, std::string("expected ") + type_name(spec.type) + where);
      break;
    }
    case SettingType::Int: {
      long long i;
      if (!parse_int(v, i)) throw ConfigError(spec.key, v, std::string("expected ") + type_name(spec.type) + where);
      if (spec.min <= spec.max && (i < spec.min || i > spec.max))
        throw ConfigError(spec.key, v, "out of range [" + fmt_num(spec.min) + ", " + fmt_num(spec.max) + "]" + where);
      break;
    }
    case SettingType::Double: {
      double d;
      if (!parse_double(v, d)) throw ConfigError(spec.key, v, std::string("expected ") + type_name(spec.type) + where);
      if (spec.min <= spec.max && (d < spec.min || d > spec.max))
        throw ConfigError(spec.key, v, "out of range [" + fmt_num(spec.min) + ", " + fmt_num(spec.max) + "]" + where);
      break;
    }
    case SettingType::String: {
      if (spec.choices.empty()) break;
      std::stringstream ss(spec.choices);
      std::string c;
      while (std::getline(ss, c, '|'))
        if (c == v) return;
      throw ConfigError(spec.key, v, "expected one of " + spec.choices + where);
    }
  }
}

void walk(const YAML::Node& n, const std::string& prefix, Settings& s, const std::string& origin) {
  if (!n.IsMap()) {
    const std::string line = std::to_string(n.Mark().line + 1);
    throw ConfigError(prefix.empty() ? "(top level)" : prefix, "", "expected a mapping of settings (" + origin + ":" + line + ")");
  }
  for (const auto& kv : n) {
    const std::string k = kv.first.as<std::string>();
    const std::string key = prefix.empty() ? k : prefix + "." + k;
    const std::string at = origin + ":" + std::to_string(kv.first.Mark().line + 1);
    if (kv.second.IsMap()) {
      walk(kv.second, key, s, origin);
      continue;
    }
    if (!find_setting(key)) {
      bool is_prefix = false;
      for (const auto& spec : setting_specs())
        if (spec.key.rfind(key + ".", 0) == 0) is_prefix = true;
      throw ConfigError(key, kv.second.IsScalar() ? kv.second.Scalar() : "(not a scalar)",
                        (is_prefix ? "expected a mapping of settings" : "unknown setting") + std::string(" (") + at + ")");
    }
    if (!kv.second.IsScalar())
      throw ConfigError(key, "(not a scalar)", "expected a single value (" + at + ")");
    s.set(key, kv.second.Scalar(), at);
  }
}

}  // namespace

const SettingSpec* find_setting(const std::string& key) {
  for (const auto& s : setting_specs())
    if (s.key == key) return &s;
  return nullptr;
}

Settings::Settings() {
  for (const auto& s : setting_specs()) {
    values_[s.key] = s.default_value;
    origins_[s.key] = "default";
  }
}

void Settings::load_yaml_file(const std::string& path) {
  YAML::Node root;
  try {
    root = YAML::LoadFile(path);
  } catch (const YAML::BadFile&) {
    throw ConfigError("--config", path, "cannot open the file");
  } catch (const YAML::Exception& e) {
    throw ConfigError("--config", path, "not valid YAML: " + e.msg + " at line " + std::to_string(e.mark.line + 1));
  }
  if (root.IsNull()) return;
  walk(root, "", *this, path);
}

void Settings::load_yaml_text(const std::string& text, const std::string& origin) {
  YAML::Node root;
  try {
    root = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    throw ConfigError("(yaml)", origin, "not valid YAML: " + e.msg);
  }
  if (root.IsNull()) return;
  walk(root, "", *this, origin);
}

void Settings::set(const std::string& key, const std::string& value, const std::string& origin) {
  const SettingSpec* spec = find_setting(key);
  if (!spec) throw ConfigError(key, value, "unknown setting" + (origin.empty() ? "" : " (from " + origin + ")"));
  check_value(*spec, value, origin);
  values_[key] = value;
  origins_[key] = origin;
}

void Settings::set_assignment(const std::string& a, const std::string& origin) {
  const auto eq = a.find('=');
  if (eq == std::string::npos || eq == 0) throw ConfigError(a, "", "expected key=value (" + origin + ")");
  set(a.substr(0, eq), a.substr(eq + 1), origin);
}

const std::string& Settings::raw(const std::string& key, SettingType want) const {
  const SettingSpec* spec = find_setting(key);
  if (!spec) throw ConfigError(key, "", "unknown setting (asked by the program)");
  if (spec->type != want) throw ConfigError(key, "", std::string("read as the wrong type: it is ") + type_name(spec->type));
  return values_.at(key);
}

bool Settings::get_bool(const std::string& key) const {
  bool b = false;
  parse_bool(raw(key, SettingType::Bool), b);
  return b;
}
long long Settings::get_int(const std::string& key) const {
  long long i = 0;
  parse_int(raw(key, SettingType::Int), i);
  return i;
}
double Settings::get_double(const std::string& key) const {
  double d = 0;
  parse_double(raw(key, SettingType::Double), d);
  return d;
}
std::string Settings::get_string(const std::string& key) const { return raw(key, SettingType::String); }
std::string Settings::origin(const std::string& key) const {
  auto it = origins_.find(key);
  return it == origins_.end() ? "" : it->second;
}

std::string Settings::to_yaml() const {
  std::ostringstream os;
  for (const auto& s : setting_specs()) {
    std::string v = values_.at(s.key);
    if (s.type == SettingType::String && (v.empty() || v.find_first_of(":#{}[],&*?|<>=!%@`'\"") != std::string::npos))
      v = "\"" + v + "\"";
    os << s.key << ": " << v << "  # " << (s.unit.empty() ? "" : "[" + s.unit + "] ") << "from " << origins_.at(s.key)
       << "\n";
  }
  return os.str();
}

}  // namespace ct4d::pipeline
