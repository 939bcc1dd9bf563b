#pragma once
/// @file settings.hpp
/// Every user setting of ct4d: one table (key, type, default, range, unit, doc), loaded
/// from YAML (config/default.yaml documents the same table) and `--set key=value`.
/// Unknown keys, wrong types and out-of-range values are ConfigErrors naming the key.

#include <map>
#include <string>
#include <vector>

namespace ct4d::pipeline {

enum class SettingType { Bool, Int, Double, String };

struct SettingSpec {
  std::string key;            ///< dotted, e.g. "recon.filter.window"
  SettingType type;
  std::string default_value;  ///< as text
  double min = 0, max = 0;    ///< inclusive range for Int/Double (ignored when min > max)
  std::string unit;           ///< "mm", "s", "1/mm", "" ...
  std::string choices;        ///< "a|b|c" for String enums, empty = free text
  std::string doc;
};

/// The table of every setting.
const std::vector<SettingSpec>& setting_specs();
const SettingSpec* find_setting(const std::string& key);

class Settings {
 public:
  /// All settings at their defaults.
  Settings();
  /// Merges a YAML file (nested maps; leaves are settings). `origin` names it in errors.
  void load_yaml_file(const std::string& path);
  void load_yaml_text(const std::string& text, const std::string& origin);
  /// Sets one value from text, checking key, type and range.
  void set(const std::string& key, const std::string& value, const std::string& origin);
  /// Parses "key=value".
  void set_assignment(const std::string& assignment, const std::string& origin);

  bool get_bool(const std::string& key) const;
  long long get_int(const std::string& key) const;
  double get_double(const std::string& key) const;
  std::string get_string(const std::string& key) const;
  /// The value as text.
  std::string value(const std::string& key) const { return values_.at(key); }
  /// Where a value came from ("default", a file name, "--set").
  std::string origin(const std::string& key) const;
  /// The effective settings as YAML, each with its unit and origin as a comment.
  std::string to_yaml() const;

 private:
  const std::string& raw(const std::string& key, SettingType want) const;
  std::map<std::string, std::string> values_;
  std::map<std::string, std::string> origins_;
};

}  // namespace ct4d::pipeline
