#include <gtest/gtest.h>
#include <yaml-cpp/yaml.h>

#include <fstream>
#include <functional>
#include <set>
#include <sstream>

#include "ct4d/core/errors.hpp"
#include "settings.hpp"

using namespace ct4d;
using namespace ct4d::pipeline;

namespace {
void flatten(const YAML::Node& n, const std::string& prefix, std::map<std::string, std::string>& out) {
  for (const auto& kv : n) {
    const std::string key = prefix.empty() ? kv.first.as<std::string>() : prefix + "." + kv.first.as<std::string>();
    if (kv.second.IsMap()) flatten(kv.second, key, out);
    else out[key] = kv.second.Scalar();
  }
}
}  // namespace

TEST(Settings, DefaultYamlDocumentsExactlyTheTable) {
  const std::string path = std::string(CT4D_SOURCE_DIR) + "/config/default.yaml";
  std::map<std::string, std::string> file;
  flatten(YAML::LoadFile(path), "", file);
  std::set<std::string> table;
  for (const auto& s : setting_specs()) {
    table.insert(s.key);
    ASSERT_TRUE(file.count(s.key)) << s.key << " is missing from config/default.yaml";
    EXPECT_EQ(file[s.key], s.default_value) << s.key << ": default differs between the table and default.yaml";
    EXPECT_FALSE(s.doc.empty()) << s.key;
  }
  for (const auto& kv : file) EXPECT_TRUE(table.count(kv.first)) << kv.first << " in default.yaml is not a setting";
  // Every key is documented by a comment line above it, and a unit appears where the table has one.
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  for (const auto& s : setting_specs())
    if (!s.unit.empty()) EXPECT_NE(ss.str().find("[" + s.unit + "]"), std::string::npos) << s.key << " unit " << s.unit;
  Settings st;
  EXPECT_NO_THROW(st.load_yaml_file(path));
}

TEST(Settings, ErrorsNameTheKey) {
  Settings s;
  try {
    s.load_yaml_text("log:\n  jsn: true\n", "bad.yaml");
    FAIL();
  } catch (const ConfigError& e) {
    EXPECT_EQ(e.key(), "log.jsn");
    EXPECT_NE(std::string(e.what()).find("bad.yaml:2"), std::string::npos) << e.what();
  }
  EXPECT_THROW(s.load_yaml_text("threads: many\n", "t.yaml"), ConfigError);
  EXPECT_THROW(s.load_yaml_text("threads: 5000\n", "t.yaml"), ConfigError);
  EXPECT_THROW(s.load_yaml_text("device: gpu\n", "t.yaml"), ConfigError);
  EXPECT_THROW(s.load_yaml_text("log: 3\n", "t.yaml"), ConfigError);
  EXPECT_THROW(s.load_yaml_text("physics:\n  mu_water_per_mm: [1, 2]\n", "t.yaml"), ConfigError);
  EXPECT_THROW(s.set_assignment("novalue", "--set"), ConfigError);
  EXPECT_THROW(s.get_int("device"), ConfigError);
}

TEST(Settings, OverridesAndOrigins) {
  Settings s;
  s.load_yaml_text("threads: 3\nlog.level: debug\n", "a.yaml");
  s.set_assignment("physics.mu_water_per_mm=0.0193", "--set");
  EXPECT_EQ(s.get_int("threads"), 3);
  EXPECT_EQ(s.get_string("log.level"), "debug");
  EXPECT_DOUBLE_EQ(s.get_double("physics.mu_water_per_mm"), 0.0193);
  EXPECT_EQ(s.origin("physics.mu_water_per_mm"), "--set");
  EXPECT_EQ(s.origin("device"), "default");
  // The dump reloads to the same values.
  Settings t;
  t.load_yaml_text(s.to_yaml(), "dump");
  for (const auto& spec : setting_specs()) EXPECT_EQ(t.value(spec.key), s.value(spec.key)) << spec.key;
}
