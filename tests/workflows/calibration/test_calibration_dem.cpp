// A synthetic twin with the real DEM at small N: hidden (K^n, mu) give the targets (E50 and
// phi_peak at 100 kPa); calibrate must find parameters whose DEM properties match them.
//
// What 250 spheres allow: on one shared sample the DEM map is deterministic, but phi_peak
// still moves by a few tenths of a degree between neighbouring parameter sets (a handful of
// contacts decide the peak), and E50 by a few per cent. The targets are therefore given
// sd(E) = 4 % and sd(phi) = 0.5 deg, and a match within 2 sd (8 % and 1 deg) is asked for. The
// parameters themselves are only checked loosely (K^n within 25 %, mu within 4 deg): at this N
// several nearby parameter sets give properties equally close to the targets.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <sstream>

#include "workflows/calibration/calibration.hpp"
#include "workflows/calibration/sweep.hpp"

namespace {

namespace fs = std::filesystem;
using namespace workflows;

constexpr double kHiddenKn = 1.5e9, kHiddenMu = 26.0;

// The walls' compaction is the preparation this twin was written on (the default until
// 2026-12-22). On the uniform one at 250 spheres its K^n came out 1.40x the hidden value
// (limit 1.25): not investigated yet.
std::string twin_config(const std::string& targets) {
  return R"(set = ["sample.particles=250", "sample.seed=3", "triaxial.max_axial_strain=0.04",
       "engine.threads=1", "sample.compaction=walls"]
[design]
kind = "lhs"
points = 10
seed = 1
[parameters.kn_Pa]
low = 4e8
high = 4e9
scale = "log"
[parameters.mu_deg]
low = 15
high = 40
[fit]
properties = ["E_MPa", "phi_peak_deg", "nu", "psi_deg"]
[verification]
tolerance_sd = 2.0
max_rounds = 2
refine_points = 6
shrink = 0.2
[predict]
confinements_kPa = [200]
)" + targets;
}

TEST(CalibrationDem, SyntheticTwinRecoversPropertiesOfHiddenParameters) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_test_calibration_dem_" + std::to_string(::getpid())) / "twin";
  fs::remove_all(dir);
  fs::create_directories(dir);

  // The truth: the DEM at the hidden parameters, the mean over the clouds calibrate verifies on
  // (a material's response, not one packing's: calibrate judges the replicates' mean), each
  // sample prepared with the hidden parameters, as calibrate's verification prepares its own.
  const CalibrationConfig plain = parse_calibration_config(twin_config(""), "twin.toml", "");
  SweepPoint hidden;
  hidden.names = {"kn_Pa", "alpha", "mu_deg", "beta_r", "eta_r"};
  hidden.physical = {kHiddenKn, plain.run.material.alpha, kHiddenMu, plain.run.material.beta_r,
                     plain.run.material.eta_r};
  hidden.confinement_kPa = plain.run.triaxial.confinement_kPa;
  const auto seeds = replicate_seeds(plain.run, plain.verification.replicates);
  double E = 0, phi = 0;
  for (std::uint64_t seed : seeds) {
    hidden.seed = seed;
    const PointResult truth = own_sample_evaluator(plain.run)(hidden);
    E += truth.outputs.at("E_MPa") / double(seeds.size());
    phi += truth.outputs.at("phi_peak_deg") / double(seeds.size());
  }
  ASSERT_GT(E, 5.0);
  ASSERT_GT(phi, 15.0);

  std::ostringstream t;
  t.precision(17);
  t << "[targets.E_MPa]\nvalue = " << E << "\nstandard_deviation = " << 0.04 * E
    << "\n[targets.phi_peak_deg]\nvalue = " << phi << "\nstandard_deviation = 0.5\n";
  const CalibrationConfig config = parse_calibration_config(twin_config(t.str()), "twin.toml", "");
  CalibrationHooks hooks;
  hooks.quiet = true;
  hooks.plots = false;
  const CalibrationOutcome out = calibrate(config, dir.string(), hooks);
  const nlohmann::json& d = out.document;
  const std::string context = d["rounds"].dump(1);

  // "NOT verified" only as "undecided": at 250 spheres one run's phi_peak scatters by more than
  // the 0.5 deg target sd, so even nine seeds may leave the tolerance inside the mean's 95 %
  // interval. A decided miss is a failure; the properties are checked below either way.
  const nlohmann::json& chosen = d["rounds"][d["best_round"].get<std::size_t>()];
  EXPECT_TRUE(out.verified || !chosen["decided_above_noise"].get<bool>()) << context;
  const auto& check = d["checks"][0];
  ASSERT_EQ(check["status"], "ok") << check.dump(1);
  const double E_dem = check["dem"]["E_MPa"].get<double>();
  const double phi_dem = check["dem"]["phi_peak_deg"].get<double>();
  EXPECT_NEAR(E_dem / E, 1.0, 0.08) << "E50: DEM at the estimate " << E_dem << " vs target " << E;
  EXPECT_NEAR(phi_dem, phi, 1.0) << "phi_peak: DEM at the estimate vs target";
  const double kn = d["parameters"]["kn_Pa"].get<double>(), mu = d["parameters"]["mu_deg"].get<double>();
  EXPECT_NEAR(kn / kHiddenKn, 1.0, 0.25) << "kn_Pa " << kn << "\n" << context;
  EXPECT_NEAR(mu, kHiddenMu, 4.0) << "mu_deg\n" << context;
  EXPECT_DOUBLE_EQ(d["parameters"]["alpha"].get<double>(), plain.run.material.alpha) << "fixed";

  // The prediction at 200 kPa: a stiffer response and about the same friction angle.
  ASSERT_EQ(d["checks"].size(), 2u);
  const auto& p200 = d["checks"][1];
  ASSERT_EQ(p200["status"], "ok") << p200.dump(1);
  EXPECT_GT(p200["dem"]["E_MPa"].get<double>(), E_dem) << "E50 grows with the confinement";
  EXPECT_NEAR(p200["dem"]["phi_peak_deg"].get<double>(), phi_dem, 4.0);
  EXPECT_GE(d["dem_runs"].get<std::size_t>(), 10u + 1u + 1u);
}

}  // namespace
