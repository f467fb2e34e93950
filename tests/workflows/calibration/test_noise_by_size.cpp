// One run's scatter between cloud seeds against the sample size (`demcal noise`): the choice of
// the quiet size on tables of known scatter, and a small DEM measurement end to end.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "workflows/calibration/noise_by_size.hpp"

namespace {

namespace fs = std::filesystem;
using namespace workflows;

// A size whose runs have mean E50 96 MPa (the target's value) and these sds.
SizeNoise size_with(std::size_t particles, double sd_E, double sd_psi, double mean_E = 96) {
  SizeNoise s;
  s.particles = particles;
  s.replicates.sd = {{"E_MPa", sd_E}, {"psi_deg", sd_psi}};
  s.replicates.mean = {{"E_MPa", mean_E}, {"psi_deg", 20}};
  return s;
}

const std::vector<surrogate::Target> kTargets = {{"E_MPa", 96, 5}, {"psi_deg", 11.4, 1}};

TEST(NoiseBySize, TheQuietSizeIsTheSmallestWhoseScatterIsHalfEveryTargetsSd) {
  // Half of the targets' sd: 2.5 MPa and 0.5 deg. 4000 meets psi but not E; 6000 meets both.
  const QuietSize q = smallest_quiet_size(
      {size_with(1000, 6.9, 1.2), size_with(4000, 2.9, 0.47), size_with(6000, 2.4, 0.4),
       size_with(8000, 2.0, 0.35)},
      kTargets);
  ASSERT_TRUE(q.measured.has_value()) << q.why;
  EXPECT_EQ(*q.measured, 6000u);
  EXPECT_FALSE(q.extrapolated.has_value());
  EXPECT_EQ(q.limiting_property, "E_MPa");
}

TEST(NoiseBySize, BeyondTheMeasuredSizesTheSizeIsExtrapolatedAndSaidToBe) {
  // At 4000, E scatters by 2.9 / 2.5 = 1.16 of its allowance: 4000 x 1.16^2 = 5383 -> 5500.
  const QuietSize q = smallest_quiet_size({size_with(1000, 6.9, 1.2), size_with(4000, 2.9, 0.47)}, kTargets);
  EXPECT_FALSE(q.measured.has_value());
  ASSERT_TRUE(q.extrapolated.has_value()) << q.why;
  EXPECT_EQ(*q.extrapolated, 5500u);
  EXPECT_EQ(q.limiting_property, "E_MPa");
  EXPECT_NE(q.why.find("extrapolated, not measured"), std::string::npos) << q.why;
}

// E50 measured at a third of the target's value: 1.0 MPa is 3.3 % of 30 MPa, more than half the
// target's 5 / 96 = 5.2 %, though less than half its 5 MPa.
TEST(NoiseBySize, AStiffnessIsJudgedRelativeToItsValue) {
  const QuietSize q = smallest_quiet_size({size_with(4000, 1.0, 0.3, 30), size_with(6000, 0.75, 0.3, 30)}, kTargets);
  ASSERT_TRUE(q.measured.has_value()) << q.why;
  EXPECT_EQ(*q.measured, 6000u) << q.why;  // 2.5 % of 30 MPa: 0.96 of the allowance
  EXPECT_EQ(q.limiting_property, "E_MPa");
}

// The noise rule sees the scatter, not the mean: a quiet size whose mean E50 is 30 % off the
// largest size's is said apart, with the shift in target sds and its standard error.
TEST(NoiseBySize, AMeanThatMovesWithSizeIsSaidApartFromTheNoiseRule) {
  auto with_runs = [](SizeNoise s, std::size_t n) { s.replicates.n_ok = n; return s; };
  // 6000: quiet (2.4 < 2.5 MPa); its mean 100 against 24000's 70: (100 / 70 - 1) / (5 / 96)
  // = 8.2 target sds, se sqrt(2.4^2 / 6 + 2 ^ 2 / 4) / 70 / (5 / 96) = 0.40.
  const std::vector<SizeNoise> sizes = {with_runs(size_with(6000, 2.4, 0.4, 100), 6),
                                        with_runs(size_with(24000, 2.0, 0.3, 70), 4)};
  const QuietSize q = smallest_quiet_size(sizes, kTargets);
  ASSERT_TRUE(q.measured.has_value()) << q.why;
  EXPECT_EQ(*q.measured, 6000u);
  const auto shift = shift_between_sizes(sizes[0], sizes[1], kTargets[0]);
  ASSERT_TRUE(shift.has_value());
  EXPECT_NEAR(shift->shift_sd, (100.0 / 70 - 1) / (5.0 / 96), 1e-12);
  EXPECT_NEAR(shift->se_sd, std::sqrt(2.4 * 2.4 / 6 + 2.0 * 2.0 / 4) / 70 / (5.0 / 96), 1e-12);
  EXPECT_NE(q.bias.find("E_MPa +8.23"), std::string::npos) << q.bias;
  EXPECT_EQ(q.bias.find("psi_deg"), std::string::npos) << "psi's mean is the same: " << q.bias;
  // The same means: nothing to say.
  const QuietSize same = smallest_quiet_size({with_runs(size_with(6000, 2.4, 0.4, 70), 6), sizes[1]}, kTargets);
  EXPECT_TRUE(same.bias.empty()) << same.bias;
}

TEST(NoiseBySize, ASizeWithoutTheTargetsPropertyIsNotJudged) {
  SizeNoise no_psi = size_with(2000, 1.0, 0.1);
  no_psi.replicates.sd.erase("psi_deg");
  const QuietSize q = smallest_quiet_size({no_psi}, kTargets);
  EXPECT_FALSE(q.measured.has_value());
  EXPECT_FALSE(q.extrapolated.has_value());
  EXPECT_NE(q.why.find("fewer than 2 ok runs"), std::string::npos) << q.why;
}

// Two sizes of two seeds each, to 0.5 % strain: every run and the files a user reads.
TEST(NoiseBySize, MeasuresEachSizeOverItsSeedsAndWritesTheTable) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_test_noise_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  CalibrationConfig c = load_calibration_config(
      std::string(DEMCAL_SOURCE_DIR) + "/data/labenne/calibrate.toml",
      // The densest packing: 100 and 200 walled spheres cannot reach the config's porosity 0.40.
      {"triaxial.max_axial_strain=0.005", "engine.threads=1", "sample.target_porosity=0"});
  NoiseBySizeSettings settings;
  settings.particles = {200, 100};  // sorted by the measurement
  settings.replicates = 2;
  CalibrationHooks hooks;
  hooks.quiet = true;
  const nlohmann::json doc = measure_noise_by_size(c, settings, dir.string(), hooks);
  ASSERT_EQ(doc["sizes"].size(), 2u);
  EXPECT_EQ(doc["sizes"][0]["particles"], 100);
  for (const auto& s : doc["sizes"]) {
    EXPECT_EQ(s["ok"], 2) << s.dump();
    const double sd = s["properties"]["E_MPa"]["sd"];
    EXPECT_TRUE(std::isfinite(sd) && sd > 0) << "two clouds give two E50s: " << s.dump();
  }
  EXPECT_TRUE(fs::exists(dir / "noise.md"));
  EXPECT_TRUE(fs::exists(dir / "n100" / "sample-seed2.h5")) << "the second seed's own cloud";
  std::ifstream on_disk(dir / "noise.json");
  EXPECT_EQ(nlohmann::json::parse(on_disk)["quiet_size"], doc["quiet_size"]);
  fs::remove_all(dir);
}

}  // namespace
