// The config parser: defaults, overrides, and errors that name the key and range.
#include <gtest/gtest.h>

#include <string>
#include <utility>
#include <vector>

#include "workflows/io/config.hpp"

namespace {

using workflows::ConfigError;
using workflows::parse_config;

std::string error_of(const std::string& toml, const std::vector<std::string>& overrides = {}) {
  try {
    parse_config(toml, "test.toml", overrides);
  } catch (const ConfigError& e) {
    return e.what();
  }
  return "";
}

TEST(Config, DefaultsAndValues) {
  const auto c = parse_config("[material]\nkn_Pa = 9.6e8\nalpha = 0.04\nmu_deg = 30\n", "t");
  EXPECT_DOUBLE_EQ(c.material.kn_Pa, 9.6e8);
  EXPECT_DOUBLE_EQ(c.material.mu_deg, 30.0);
  EXPECT_EQ(c.sample.particles, 10000);
  EXPECT_DOUBLE_EQ(c.triaxial.confinement_kPa, 100.0);
}

TEST(Config, OverridesWinAndAcceptBareStrings) {
  const auto c = parse_config("[material]\nmu_deg = 30\n", "t",
                              {"material.mu_deg=20", "sample.load_from=/tmp/x.h5",
                               "sample.particles=500"});
  EXPECT_DOUBLE_EQ(c.material.mu_deg, 20.0);
  EXPECT_EQ(c.sample.load_from, "/tmp/x.h5");
  EXPECT_EQ(c.sample.particles, 500);
}

TEST(Config, UnknownKeyIsAnErrorNamingIt) {
  const std::string e = error_of("[material]\nkn = 1e9\n");
  EXPECT_NE(e.find("[material] kn"), std::string::npos) << e;
  EXPECT_NE(e.find("unknown key"), std::string::npos) << e;
  EXPECT_NE(error_of("[materials]\nkn_Pa = 1e9\n").find("unknown section"), std::string::npos);
}

// The two words-valued keys of the preparation take only their words, and say which.
TEST(Config, CompactionAndPorosityRegionTakeTheirWordsOnly) {
  const auto c = parse_config("[sample]\ncompaction = \"uniform\"\nporosity_region = \"core\"\n", "t");
  EXPECT_EQ(c.sample.compaction, "uniform");
  EXPECT_EQ(c.sample.porosity_region, "core");
  // The defaults since 2026-12-22 (before: "walls" and "box", which result identities still
  // treat as the absence of the keys).
  EXPECT_EQ(parse_config("", "t").sample.compaction, "uniform");
  EXPECT_EQ(parse_config("", "t").sample.porosity_region, "core");
  EXPECT_EQ(parse_config("[sample]\ncompaction = \"walls\"\n", "t").sample.compaction, "walls");
  const std::string compaction = error_of("[sample]\ncompaction = \"radius\"\n");
  EXPECT_NE(compaction.find("[sample] compaction = \"radius\""), std::string::npos) << compaction;
  EXPECT_NE(compaction.find("allowed \"walls\" or \"uniform\""), std::string::npos) << compaction;
  const std::string region = error_of("", {"sample.porosity_region=centre"});
  EXPECT_NE(region.find("[sample] porosity_region = \"centre\""), std::string::npos) << region;
  EXPECT_NE(region.find("allowed \"box\" or \"core\""), std::string::npos) << region;
}

TEST(Config, OutOfRangeValuesNameKeyAndRange) {
  struct Case {
    std::string toml, key, range;
  };
  const std::vector<Case> cases = {
      {"[material]\nkn_Pa = -1e9\n", "kn_Pa", "(0, inf)"},
      {"[material]\nmu_deg = 90\n", "mu_deg", "[0, 90)"},
      {"[material]\nmu_deg = -1\n", "mu_deg", "[0, 90)"},
      {"[material]\nbeta_r = -0.1\n", "beta_r", "[0, inf)"},
      {"[material]\neta_r = -1\n", "eta_r", "[0, inf)"},
      {"[triaxial]\nconfinement_kPa = 0\n", "confinement_kPa", "(0, 1e+06]"},
      {"[sample]\nparticles = 10\n", "particles", "[50, 1e+08]"},
      {"[triaxial]\ninertial_number = 0.2\n", "inertial_number", "(0, 0.1]"},
      {"[engine]\ndamping = 1.0\n", "damping", "[0, 1)"},
  };
  for (const auto& c : cases) {
    const std::string e = error_of(c.toml);
    EXPECT_NE(e.find(c.key), std::string::npos) << "expected the key " << c.key << " in: " << e;
    EXPECT_NE(e.find(c.range), std::string::npos) << "expected the range " << c.range << " in: " << e;
  }
}

TEST(Config, TypeErrorsAndMalformedToml) {
  EXPECT_NE(error_of("[sample]\nparticles = 10.5\n").find("whole number"), std::string::npos);
  EXPECT_NE(error_of("[material]\nmu_deg = \"thirty\"\n").find("must be a number"), std::string::npos);
  EXPECT_NE(error_of("[material\nmu_deg = 3\n").find("malformed TOML"), std::string::npos);
  EXPECT_NE(error_of("", {"material.mu_deg"}).find("section.key=value"), std::string::npos);
  EXPECT_NE(error_of("", {"material.mu_deg=nan"}).find("mu_deg"), std::string::npos);
}

TEST(Config, ResolvedJsonHoldsEveryKey) {
  const auto c = parse_config("", "t", {"material.alpha=0.5"});
  const auto j = workflows::to_json(c);
  EXPECT_DOUBLE_EQ(j["material"]["alpha"].get<double>(), 0.5);
  EXPECT_EQ(j["sample"]["particles"].get<std::int64_t>(), 10000);
  EXPECT_TRUE(j["engine"].contains("time_step_safety"));
}

// `depth` arrays nested in one another around `inner`.
std::string nested_arrays(int depth, const std::string& inner = "1") {
  return std::string(depth, '[') + inner + std::string(depth, ']');
}

TEST(Config, NestingDeeperThanTheLimitNamesFileLineAndDepth) {
  // 64 levels reach toml11 (which rejects an array for kn_Pa); 65 stop before it.
  const std::string allowed = error_of("[material]\nkn_Pa = " + nested_arrays(64) + "\n");
  EXPECT_NE(allowed.find("must be a number"), std::string::npos) << allowed;
  const std::string arrays =
      error_of("# a comment\n[material]\nkn_Pa = " + nested_arrays(65) + "\n");
  EXPECT_NE(arrays.find("test.toml: line 3:"), std::string::npos) << arrays;
  EXPECT_NE(arrays.find("allowed 64 levels"), std::string::npos) << arrays;
  std::string tables = "x = ";
  for (int k = 0; k < 100; ++k) tables += "{a=";
  const std::string inline_tables = error_of(tables + "1" + std::string(100, '}') + "\n");
  EXPECT_NE(inline_tables.find("test.toml: line 1:"), std::string::npos) << inline_tables;
  EXPECT_NE(inline_tables.find("nested deeper"), std::string::npos) << inline_tables;
  // Through --set the error names the override (it is not retried as a bare string).
  const std::string set = error_of("", {"material.kn_Pa=" + nested_arrays(5000)});
  EXPECT_EQ(set.rfind("--set material.kn_Pa=[[[", 0), 0u) << set.substr(0, 200);
  EXPECT_NE(set.find("allowed 64 levels"), std::string::npos) << set.substr(set.size() - 200);
}

TEST(Config, BracketsInStringsAndCommentsDoNotCountAsNesting) {
  const std::string deep = std::string(100, '[') + std::string(100, '{');
  // Every kind of TOML string, with quotes and escapes that do not end it, and a comment.
  const std::vector<std::pair<std::string, std::string>> cases = {
      {"\"" + deep + " \\\" \\\\\"", deep + " \" \\"},
      {"'" + deep + " \\'", deep + " \\"},
      {"\"\"\"\n" + deep + "\n\"\" \\\"\"\" \"\"\"", deep + "\n\"\" \"\"\" "},
      {"'''" + deep + "\n'' '''", deep + "\n'' "},
  };
  for (const auto& [toml_string, expected] : cases) {
    const std::string text = "# " + deep + "\n[sample]\nload_from = " + toml_string + "  # " +
                             deep + "\n[material]\nalpha = 0.5\n";
    SCOPED_TRACE(text);
    const auto c = parse_config(text, "t");
    EXPECT_EQ(c.sample.load_from, expected);
    EXPECT_DOUBLE_EQ(c.material.alpha, 0.5);
  }
  // Lines are counted through a multi-line string.
  const std::string e = error_of(
      "[sample]\nload_from = '''\n[\n[\n'''\n[material]\nkn_Pa = " + nested_arrays(70) + "\n");
  EXPECT_NE(e.find("test.toml: line 7:"), std::string::npos) << e;
}

TEST(Config, SeedIsBoundedToWhatReadsBackExactly) {
  const std::string range = "[0, 9007199254740991]";  // 2^53 - 1
  for (const char* toml : {"[sample]\nseed = 1.0e19\n", "[sample]\nseed = 9007199254740992\n",
                           "[sample]\nseed = -1\n"}) {
    const std::string e = error_of(toml);
    EXPECT_NE(e.find("[sample] seed = "), std::string::npos) << e;
    EXPECT_NE(e.find("outside the allowed range " + range), std::string::npos) << e;
  }
  const std::string set = error_of("", {"sample.seed=1e19"});
  EXPECT_NE(set.find("--set: [sample] seed = 1e+19 is outside the allowed range " + range),
            std::string::npos)
      << set;
  // The largest seed is kept exactly, and to_json writes what config_from_json reads back.
  const auto c = parse_config("[sample]\nseed = 9007199254740991\n", "t");
  EXPECT_EQ(c.sample.seed, 9007199254740991u);
  const auto j = workflows::to_json(c);
  EXPECT_EQ(workflows::config_from_json(j, "t").sample.seed, 9007199254740991u);
}

}  // namespace
