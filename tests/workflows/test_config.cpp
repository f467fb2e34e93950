// The config parser: defaults, overrides, and errors that name the key and range.
#include <gtest/gtest.h>

#include "workflows/config.hpp"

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

}  // namespace
