// The law's extensions in the config: one section each, off by default, overridable with
// --set, range-checked, and recorded in the provenance (to_json / config_from_json).
#include <gtest/gtest.h>

#include <string>

#include "workflows/io/config.hpp"

namespace {

using workflows::ConfigError;
using workflows::parse_config;

TEST(LawExtensionsConfig, OffByDefaultWithTheirDefaults) {
  const workflows::RunConfig c = parse_config("", "defaults");
  const dem::LawExtensions& x = c.material.extensions;
  EXPECT_FALSE(x.any());
  EXPECT_EQ(x.pressure_dependent_stiffness.exponent, 0.5);
  EXPECT_EQ(x.pressure_dependent_stiffness.reference_overlap_ratio, 1e-3);
  EXPECT_EQ(x.platen_friction.mu_deg, 30.0);
  EXPECT_EQ(x.twisting_resistance.beta_t, 0.1);
  EXPECT_EQ(x.twisting_resistance.eta_t, 0.5);
  EXPECT_EQ(x.contact_cohesion.normal_strength_Pa, 1e6);
  EXPECT_EQ(x.contact_cohesion.shear_strength_Pa, 1e6);
}

TEST(LawExtensionsConfig, TomlAndSetEnableThemAndProvenanceKeepsThem) {
  const workflows::RunConfig c = parse_config(
      "[pressure_dependent_stiffness]\nenabled = true\nexponent = 0.4\n"
      "[platen_friction]\nenabled = true\nmu_deg = 20\n",
      "test.toml",
      {"twisting_resistance.enabled=true", "twisting_resistance.beta_t=0.3",
       "contact_cohesion.enabled=true", "contact_cohesion.normal_strength_Pa=2e5",
       "contact_cohesion.shear_strength_Pa=3e5"});
  const dem::LawExtensions& x = c.material.extensions;
  EXPECT_TRUE(x.pressure_dependent_stiffness.enabled);
  EXPECT_EQ(x.pressure_dependent_stiffness.exponent, 0.4);
  EXPECT_TRUE(x.platen_friction.enabled);
  EXPECT_EQ(x.platen_friction.mu_deg, 20.0);
  EXPECT_TRUE(x.twisting_resistance.enabled);
  EXPECT_EQ(x.twisting_resistance.beta_t, 0.3);
  EXPECT_TRUE(x.contact_cohesion.enabled);
  EXPECT_EQ(x.contact_cohesion.normal_strength_Pa, 2e5);
  EXPECT_EQ(x.contact_cohesion.shear_strength_Pa, 3e5);

  const nlohmann::json j = workflows::to_json(c);
  EXPECT_EQ(j["twisting_resistance"]["enabled"], true);
  EXPECT_EQ(j["contact_cohesion"]["shear_strength_Pa"], 3e5);
  EXPECT_EQ(j["pressure_dependent_stiffness"]["reference_overlap_ratio"], 1e-3);
  const workflows::RunConfig back = workflows::config_from_json(j, "provenance");
  EXPECT_EQ(workflows::to_json(back).dump(), j.dump());
}

TEST(LawExtensionsConfig, RangesAndTypesAreChecked) {
  EXPECT_THROW(parse_config("", "t", {"pressure_dependent_stiffness.exponent=3"}), ConfigError);
  EXPECT_THROW(parse_config("", "t", {"pressure_dependent_stiffness.reference_overlap_ratio=0"}),
               ConfigError);
  EXPECT_THROW(parse_config("", "t", {"platen_friction.mu_deg=90"}), ConfigError);
  EXPECT_THROW(parse_config("", "t", {"twisting_resistance.eta_t=-1"}), ConfigError);
  EXPECT_THROW(parse_config("", "t", {"contact_cohesion.normal_strength_Pa=-5"}), ConfigError);
  try {
    parse_config("[contact_cohesion]\nenabled = 1\n", "t.toml");
    FAIL() << "a number is not a switch";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("[contact_cohesion] enabled"), std::string::npos) << e.what();
  }
}

}  // namespace
