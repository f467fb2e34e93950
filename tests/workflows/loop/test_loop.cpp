// `demcal loop` on "measured" data made by the DEM with one effect switched on (and noise), that
// the loop is not told about: it must choose that effect, with a predict error at most 0.7 of the
// base model refitted on the same tests (LoopTwins, `make loop-twins`: hours); on data of the base
// model itself it must choose none (here, in CI).
//
// Sizes for CI: the loop at 150 spheres (seed 3) to 5 % axial strain, K^n and mu calibrated (the
// rest at Table B), confinements 50 (diagnose), 100 (calibrate), 200 (predict) and 400 kPa
// (diagnose). The twins' data come from another cloud (300 spheres, seed 11) at the default
// loading, so the loop cannot rebuild their sample; the bookkeeping tests use the loop's own
// cloud. The hidden parameters differ from the centre of the calibration box; the noise is 1 %
// of q_peak on q and 2 % of the range on eps_v, deterministic.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "workflows/calibration/sweep.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/lab/triaxial_output.hpp"
#include "workflows/loop/evaluation.hpp"
#include "workflows/loop/loop.hpp"
#include "workflows/loop/predict_seeds.hpp"

namespace {

namespace fs = std::filesystem;
using namespace workflows;

constexpr double kHiddenKn = 1.5e9, kHiddenMu = 26.0;

// The platens start suddenly (loading_ramp_strain = 0, the default before 2026-12): on this
// 150-sphere, 5 % twin the after/before ratio of the Hertz case moves with the start of loading
// (0.43 with 0, below 0.5 with 2e-3, 0.64 with the default 5e-3, 0.57 and 0.97 with a stiffer
// servo) because the exponent the diagnosis picks flips between 0.5 and 1 on differences of
// the curves' noise level. Which exponent is robust at small N is open (README, the loop).
const char* kLoopConfig = R"(set = ["sample.particles=150", "sample.seed=3",
       "triaxial.max_axial_strain=0.05", "engine.threads=1", "triaxial.loading_ramp_strain=0"]
[design]
kind = "lhs"
points = 8
seed = 1
[parameters.kn_Pa]
low = 4e8
high = 4e9
scale = "log"
[parameters.mu_deg]
low = 15
high = 40
[fit]
properties = ["E_MPa", "phi_peak_deg"]
[verification]
tolerance_sd = 2.0
max_rounds = 1
refine_points = 4
shrink = 0.2
)";

// The twins' loop config: kLoopConfig at the default start of loading.
const std::string kTwinConfigText = [] {
  std::string text = kLoopConfig;
  const std::string sudden = ", \"triaxial.loading_ramp_strain=0\"";
  text.erase(text.find(sudden), sudden.size());
  return text;
}();
const char* const kTwinConfig = kTwinConfigText.c_str();

// Under the temp dir, removed when every test passed; or, with DEMCAL_TWIN_OUT set (`make
// loop-twins`), under that folder, kept: a twin's loop.json and report are its result. With
// DEMCAL_TWIN_RESUME set too, a kept folder is not emptied first, so a stopped twin's loop goes on
// from the DEM runs it kept (run_store.hpp; runs of an older engine are reused too).
fs::path test_dir(const std::string& name) {
  const char* kept = std::getenv("DEMCAL_TWIN_OUT");
  return kept && *kept ? fs::path(kept) / name
                       : fs::temp_directory_path() /
                             ("demcal_test_loop_" + std::to_string(::getpid())) / name;
}
fs::path fresh_dir(const std::string& name) {
  const char* kept = std::getenv("DEMCAL_TWIN_OUT");
  const char* resume = std::getenv("DEMCAL_TWIN_RESUME");
  const bool keep = kept && *kept;
  const fs::path dir = test_dir(name);
  if (!(keep && resume && *resume)) fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

// Deterministic noise in [-1, 1].
double noise(std::size_t i, std::size_t salt) {
  const double x = std::sin(12.9898 * double(i + 1) + 78.233 * double(salt + 1)) * 43758.5453;
  return 2 * (x - std::floor(x)) - 1;
}

// One "measured" test of the hidden model `run` on `sample` at `conf`: the DEM curve with noise,
// written as test_<conf>.csv in `dir`, and its [[test]] entry in `manifest` (plus `extra`).
void write_measured_test(const fs::path& dir, const RunConfig& run, const std::string& sample,
                         double conf, const char* role, std::size_t salt, std::ostream& manifest,
                         const std::string& extra = "") {
  RunConfig r = run;
  r.sample.load_from = sample;
  r.triaxial.confinement_kPa = conf;
  dem::Curve curve = run_triaxial(r, {}, true).result.curve;
  double q_peak = 0, ev_lo = 1e9, ev_hi = -1e9;
  for (std::size_t i = 0; i < curve.size(); ++i) {
    q_peak = std::max(q_peak, curve.q_kPa[i]);
    ev_lo = std::min(ev_lo, curve.volumetric_strain[i]);
    ev_hi = std::max(ev_hi, curve.volumetric_strain[i]);
  }
  for (std::size_t i = 1; i < curve.size(); ++i) {
    curve.q_kPa[i] += 0.01 * q_peak * noise(i, salt);
    curve.volumetric_strain[i] += 0.02 * (ev_hi - ev_lo) * noise(i, salt + 100);
  }
  const std::string file = "test_" + std::to_string(int(conf)) + ".csv";
  write_curve_csv((dir / file).string(), curve);
  manifest << "[[test]]\nfile = \"" << file << "\"\nconfinement_kPa = " << conf
           << "\nrole = \"" << role << "\"\n" << extra;
}

RunConfig hidden_model(const CalibrationConfig& c, const std::vector<std::string>& effect) {
  RunConfig run = with_overrides(c.run, effect);
  run.material.kn_Pa = kHiddenKn;
  run.material.mu_deg = kHiddenMu;
  return run;
}

using TestPlan = std::vector<std::pair<double, const char*>>;  // confinement [kPa], role
const TestPlan kTwinTests = {{100, "calibrate"}, {50, "diagnose"}, {400, "diagnose"}, {200, "predict"}};

// The cloud the "measured" data come from: empty, the loop's own (its seed, size and sample
// file: the loop's bookkeeping tests); else overrides of the loop's config, e.g. another seed
// and size, so the loop cannot reproduce the data by rebuilding their sample.
using TwinCloud = std::vector<std::string>;

// Writes the "measured" tests of the hidden model (with `effect` overrides) and their manifest;
// the samples are compacted at the calibrate test's confinement, as the loop's are.
fs::path make_measured_set(const fs::path& dir, const std::vector<std::string>& effect,
                           const TestPlan& tests = kTwinTests, const char* config = kLoopConfig,
                           const TwinCloud& cloud = {}) {
  CalibrationConfig c = parse_calibration_config(config, "loop.toml", "");
  c.run = with_overrides(c.run, cloud);
  c.run.triaxial.confinement_kPa = tests.front().first;
  const RunConfig run = hidden_model(c, effect);
  const std::string sample = (dir / "sample.h5").string();
  ensure_shared_sample(c.run, sample, true);  // the fabric the loop's calibration will prepare
  std::ofstream manifest(dir / "manifest.toml");
  manifest << "name = \"synthetic\"\n";
  std::size_t salt = 0;
  for (const auto& [conf, role] : tests)
    write_measured_test(dir, run, sample, conf, role, salt++, manifest);
  return dir / "manifest.toml";
}

// Keeps `points` rows of every test_*.csv in `dir`, the first and the last: evenly spaced in
// rows, or (`even_in_strain`) the first row at or past each of evenly spaced axial strains, as a
// figure digitised at fixed strain steps.
void coarsen_measured_curves(const fs::path& dir, std::size_t points, bool even_in_strain = false) {
  for (const auto& entry : fs::directory_iterator(dir)) {
    if (entry.path().extension() != ".csv") continue;
    const dem::Curve full = read_csv_curve(entry.path()).curve;
    ASSERT_EQ(full.sigma1_kPa.size(), full.size()) << entry.path();  // as write_measured_test wrote
    dem::Curve coarse;
    for (std::size_t k = 0; k < points; ++k) {
      std::size_t i = k * (full.size() - 1) / (points - 1);
      if (even_in_strain) {
        const double at = full.axial_strain.back() * double(k) / double(points - 1);
        for (i = 0; i + 1 < full.size() && full.axial_strain[i] < at; ++i) {
        }
      }
      coarse.axial_strain.push_back(full.axial_strain[i]);
      coarse.volumetric_strain.push_back(full.volumetric_strain[i]);
      coarse.q_kPa.push_back(full.q_kPa[i]);
      coarse.sigma1_kPa.push_back(full.sigma1_kPa[i]);
      coarse.sigma3_kPa.push_back(full.sigma3_kPa[i]);
    }
    write_curve_csv(entry.path().string(), coarse);
  }
}

LoopHooks quiet_hooks() {
  LoopHooks hooks;
  hooks.quiet = true;
  hooks.plots = false;
  return hooks;
}

// CI's joint fits: 8 design points for each effect's model, so linear surfaces (4 terms in K^n,
// mu and the effect's parameter; a quadratic would need 12), said in loop.json; base_refit gets
// 7, the same 4 residual degrees of freedom.
LoopSettings ci_settings() {
  LoopSettings settings;
  settings.joint_points = 8;
  return settings;
}

// Platen friction alone: the fewest joint fits, for tests of the loop's bookkeeping.
LoopSettings one_cheap_candidate() {
  LoopSettings settings = ci_settings();
  settings.candidates = {{"platen_friction", "mu_deg", {10.0, 30.0}, {}, {}}};
  return settings;
}

// The loop on a twin: data of the hidden model with `effect`, made on another cloud (seed 11,
// twice the loop's size) than the loop's (seed 3), both at the default loading. `spheres`: the
// loop's size (CI: 150).
std::string twin_config_text(std::size_t spheres) {
  std::string config = kTwinConfigText;
  const std::string ci_size = "sample.particles=150";
  config.replace(config.find(ci_size), ci_size.size(),
                 "sample.particles=" + std::to_string(spheres));
  return config;
}

nlohmann::json loop_on(const std::string& name, const std::vector<std::string>& effect,
                       std::size_t spheres = 150, const LoopSettings& settings = ci_settings()) {
  const fs::path dir = fresh_dir(name);
  fs::create_directories(dir / "measured");
  const std::string config = twin_config_text(spheres);
  const TwinCloud cloud = {"sample.particles=" + std::to_string(2 * spheres), "sample.seed=11"};
  const fs::path manifest = make_measured_set(dir / "measured", effect, kTwinTests, config.c_str(), cloud);
  const CalibrationConfig c = parse_calibration_config(config, "loop.toml", "");
  const LoopHooks hooks = quiet_hooks();
  return run_loop(manifest.string(), c, settings, (dir / "loop").string(), hooks);
}

std::string describe(const nlohmann::json& doc) {
  nlohmann::json confirmation = doc.value("confirmation", nlohmann::json::object());
  for (auto* f : {&confirmation["base_refit"]})
    if (f->is_object()) f->erase("held_out_residual_sd_units");
  return doc["diagnosis"].dump(1) + "\nconfirmation " + confirmation.dump(1) +
         "\npredict error before " + doc["predict_error_before"].dump() + ", base_refit " +
         doc.value("predict_error_base_refit", nlohmann::json()).dump() + ", after " +
         doc["predict_error_after"].dump() + "\npredict error over seeds " +
         doc.value("predict_error_seeds", nlohmann::json()).dump(1);
}

// The planted model itself (the hidden parameters with `effect`) on the loop's clouds of the
// predict tests, scored as the loop scores its models (NRMSE of q, mean over the predict tests,
// then mean and se over the seeds). It is what the model family reaches there at the loop's size,
// so a twin that misses its criterion is told apart from data that cannot show the effect at that
// size. Written to <twin>/planted_model.json.
nlohmann::json planted_model_score(const std::string& name, const std::vector<std::string>& effect,
                                   std::size_t spheres, const nlohmann::json& doc) {
  const fs::path dir = test_dir(name), loop = dir / "loop";
  const CalibrationConfig c = parse_calibration_config(twin_config_text(spheres), "loop.toml", "");
  const MeasuredSet set = read_manifest(dir / "measured" / "manifest.toml");
  const std::map<std::string, double> hidden = {{"kn_Pa", kHiddenKn}, {"mu_deg", kHiddenMu}};
  const std::vector<std::uint64_t> seeds = doc["predict_error_seeds"]["seeds"];
  std::vector<PredictError> by_seed;  // one model, the planted one
  for (std::size_t s = 0; s < seeds.size(); ++s) {
    double sum = 0;
    int tests = 0;
    for (std::size_t i = 0; i < set.tests.size(); ++i) {
      const MeasuredTest& t = set.tests[i];
      if (t.role != TestRole::kPredict) continue;
      // The loop's sample of this test on this seed's cloud (loop.json; loop_run.cpp's names).
      const fs::path sample =
          s == 0 ? loop / doc["initial_density"]["samples"][i]["sample"].get<std::string>()
                 : loop / "samples" / ("seed" + std::to_string(seeds[s])) /
                       ("test" + std::to_string(i) + ".h5");
      const RunConfig r = test_run_config(c.run, sample.string(), hidden, t, effect);
      const dem::Curve curve = run_triaxial(r, {}, true).result.curve;
      sum += compare_curves(curve, curve_up_to(t.curve, c.run.triaxial.max_axial_strain)).nrmse_q;
      ++tests;
    }
    by_seed.push_back({{sum / tests}, tests, {}});
  }
  // Mean and se over the seeds as the loop gives its models' (predict_seeds.hpp).
  const PredictOverSeeds stats = predict_statistics(seeds, {"planted"}, by_seed, 0);
  nlohmann::json errors = nlohmann::json::array();
  for (const PredictError& e : by_seed) errors.push_back(e.mean[0]);
  const nlohmann::json out = {
      {"method",
       "the hidden parameters and planted effect on the loop's clouds of its predict "
       "tests: mean NRMSE of q over the predict tests per seed, mean and se over seeds"},
      {"seeds", seeds},
      {"by_seed", errors},
      {"mean", stats.mean[0]},
      {"se", stats.se[0]}};
  std::ofstream(dir / "planted_model.json") << out.dump(1) << "\n";
  return out;
}

// The planted effect chosen, and the predict error with it (the mean over the seeds' clouds) at
// most 0.7 of the base model's refitted on the same tests. A failure also says one cloud's
// scatter, and `also` (what the planted model itself scores on the same clouds).
void expect_found(const nlohmann::json& doc, const std::string& chosen,
                  const std::string& also = "") {
  EXPECT_EQ(doc["diagnosis"]["chosen"], chosen) << describe(doc);
  const double base_refit = doc["predict_error_base_refit"], after = doc["predict_error_after"];
  EXPECT_LE(after, 0.7 * base_refit)
      << describe(doc) << "\n0.7 x base_refit = " << 0.7 * base_refit << "; after's cloud scatter "
      << doc["predict_error_seeds"]["cloud_scatter"]["after"].dump() << also
      << " (a criterion below these cannot be met at this size)";
}

MeasuredSet set_of_void_ratios(const std::vector<double>& e0) {
  MeasuredSet set;
  set.name = "densities";
  set.e_min = 0.677, set.e_max = 1.054;  // Karlsruhe fine sand
  for (double e : e0) {
    MeasuredTest t;
    t.file = "e";
    t.file += std::to_string(e);  // (not "e" + ...: GCC 12 warns -Wrestrict on it falsely)
    t.initial_void_ratio = e;
    set.tests.push_back(t);
  }
  return set;
}

TEST(LoopDensity, VoidRatiosGoToTheSameShareOfTheDemPorosityRange) {
  // Karlsruhe's very dense e0 (TMD22, 21, 25, 23, 24), one below e_min, one above e_max.
  const MeasuredSet set = set_of_void_ratios({0.735, 0.733, 0.718, 0.707, 0.697, 0.6, 1.2});
  std::string why_not;
  const std::vector<double> n = dem_porosity_targets(set, 0.42, 0.50, why_not);
  ASSERT_EQ(n.size(), set.tests.size()) << why_not;
  EXPECT_TRUE(why_not.empty()) << why_not;
  // I_D(0.735) = 0.319 / 0.377 = 0.846: 0.50 - 0.846 * 0.08.
  EXPECT_NEAR(relative_density(0.735, 0.677, 1.054), 0.319 / 0.377, 1e-12);
  EXPECT_NEAR(n[0], 0.50 - 0.319 / 0.377 * 0.08, 1e-12);
  // Denser sand, denser DEM sample: TMD24 (0.697) < TMD23 (0.707) < TMD25 < TMD21 < TMD22.
  EXPECT_LT(n[4], n[3]);
  EXPECT_LT(n[3], n[2]);
  EXPECT_LT(n[2], n[1]);
  EXPECT_LT(n[1], n[0]);
  // Beyond the limiting void ratios the DEM range's ends.
  EXPECT_EQ(n[5], 0.42);
  EXPECT_EQ(n[6], 0.50);
}

TEST(LoopDensity, WithoutLimitingVoidRatiosOrAVoidRatioTheMapIsNotUsedAndSaysWhy) {
  MeasuredSet set = set_of_void_ratios({0.735, 0.707});
  std::string why_not;
  set.tests[1].initial_void_ratio.reset();
  EXPECT_TRUE(dem_porosity_targets(set, 0.42, 0.50, why_not).empty());
  EXPECT_NE(why_not.find("e0.707000 has no initial void ratio"), std::string::npos) << why_not;
  set.e_min.reset(), set.e_max.reset();
  EXPECT_TRUE(dem_porosity_targets(set, 0.42, 0.50, why_not).empty());
  EXPECT_EQ(why_not, "the manifest gives no e_min and e_max");
  set = set_of_void_ratios({0.735});
  EXPECT_TRUE(dem_porosity_targets(set, 0.45, 0.45, why_not).empty());
  EXPECT_NE(why_not.find("not looser"), std::string::npos) << why_not;
}

// Data of the base model on samples of four densities (void ratios 0.70, 0.72, 0.68 and 0.62
// between e_min = 0.6 and e_max = 1.0, placed on the cloud as the loop places them): the loop
// must give each test its density, and the denser predict test is then predicted as well as
// the null case; on the calibration's sample it is not.
TEST(Loop, GivesEachTestItsMeasuredDensity) {
  const fs::path dir = fresh_dir("density");
  const fs::path measured = dir / "measured";
  fs::create_directories(measured);
  CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  // At 150 spheres the porosity jumps by up to 0.01 between nearby preparation frictions; the
  // default tolerance (0.002) is for 1000 spheres and more.
  c.run.sample.porosity_tolerance = 0.006;
  // The preparation it was written on (the defaults until 2026-12-22): at 150 spheres a core 4
  // radii from every wall is about one diameter wide.
  c.run.sample.compaction = "walls";
  c.run.sample.porosity_region = "box";
  RunConfig prep = c.run;
  PreparationReport densest, loosest;
  prepare_sample(prep, densest, true);
  prep.sample.preparation_mu_deg = kMaxPreparationMuDeg;
  prepare_sample(prep, loosest, true);
  prep.sample.preparation_mu_deg = 0;
  const double e_min = 0.6, e_max = 1.0;
  struct Test { double conf; const char* role; double e0; };
  const Test tests[] = {{100, "calibrate", 0.70}, {50, "diagnose", 0.72},
                        {400, "diagnose", 0.68}, {200, "predict", 0.62}};
  std::ofstream manifest(measured / "manifest.toml");
  manifest << "name = \"densities\"\ne_min = " << e_min << "\ne_max = " << e_max << "\n";
  std::vector<double> targets;
  std::size_t salt = 0;
  for (const Test& t : tests) {
    RunConfig r = prep;
    r.sample.target_porosity = porosity_at_relative_density(
        relative_density(t.e0, e_min, e_max), densest.porosity, loosest.porosity);
    targets.push_back(r.sample.target_porosity);
    const std::string sample = (measured / ("sample_" + std::to_string(salt) + ".h5")).string();
    ensure_shared_sample(r, sample, true);
    write_measured_test(measured, hidden_model(c, {}), sample, t.conf, t.role, salt++, manifest,
                        "initial_void_ratio = " + std::to_string(t.e0) + "\n");
  }
  manifest.close();
  // A stop asked for before the start ends the densest packing's compaction (the first work)
  // within a poll, not after the preparations; the rerun below then does everything.
  static volatile std::sig_atomic_t stop = 1;
  LoopHooks stopping = quiet_hooks();
  stopping.stop_requested = &stop;
  EXPECT_THROW(run_loop((measured / "manifest.toml").string(), c, one_cheap_candidate(),
                        (dir / "loop").string(), stopping),
               Interrupted);
  std::ifstream stopped(dir / "loop" / "loop.json");
  const nlohmann::json said = nlohmann::json::parse(stopped);
  EXPECT_EQ(said["status"], "interrupted");
  EXPECT_NE(said["reason"].get<std::string>().find("during the compaction"), std::string::npos)
      << said["reason"];
  const LoopHooks hooks = quiet_hooks();
  const nlohmann::json doc = run_loop((measured / "manifest.toml").string(), c, one_cheap_candidate(),
                                      (dir / "loop").string(), hooks);
  const auto& density = doc["initial_density"];
  ASSERT_TRUE(density["used"].get<bool>()) << density.dump(1);
  EXPECT_NEAR(density["densest_porosity"].get<double>(), densest.porosity, 1e-12);
  for (std::size_t i = 0; i < targets.size(); ++i) {
    const auto& s = density["samples"][i];
    EXPECT_NEAR(s["target_porosity"].get<double>(), targets[i], 1e-12) << s.dump();
    EXPECT_NEAR(s["porosity"].get<double>(), targets[i], c.run.sample.porosity_tolerance) << s.dump();
    EXPECT_TRUE(s["within_tolerance"].get<bool>()) << s.dump();
  }
  EXPECT_EQ(doc["diagnosis"]["chosen"], "none") << describe(doc);
  // The prediction on the loop's own cloud, the one the data were made on (predict_error_before
  // is the mean over the seeds' clouds, which at 150 spheres scatter by more than the density).
  const double predicted = doc["predict_error_seeds"]["by_seed"]["before"][0];
  EXPECT_LT(predicted, 0.1) << describe(doc);
  // The same prediction on the calibration's (looser) sample: the density is what it lacks.
  RunConfig on_calibration = with_overrides(c.run, {});
  on_calibration.sample.load_from = (dir / "loop" / "calibrate-before" / "sample.h5").string();
  on_calibration.triaxial.confinement_kPa = 200;
  for (const auto& [name, value] : doc["parameters_before"].items())
    set_local_parameter(on_calibration.material, name, value.get<double>());
  const MeasuredSet set = read_manifest(measured / "manifest.toml");
  const CurveErrors without = compare_curves(run_triaxial(on_calibration, {}, true).result.curve,
                                             set.tests[3].curve);
  EXPECT_GT(without.nrmse_q, 2 * predicted) << describe(doc);
}

TEST(Loop, ChoosesNoneOnDataOfTheBaseModel) {
  const nlohmann::json doc = loop_on("null", {});
  EXPECT_EQ(doc["diagnosis"]["chosen"], "none") << describe(doc);
  // Nothing was added: "after" is the base model refitted on the same tests.
  EXPECT_EQ(doc["predict_error_after"], doc["predict_error_base_refit"]) << describe(doc);
  EXPECT_LT(doc["predict_error_before"].get<double>(), 0.1) << describe(doc);
  // The predict error is the mean over the confirmation's seeds' clouds, with its se, and the
  // gain over base_refit paired by seed (none: after is base_refit, on every seed).
  const nlohmann::json& seeds = doc["predict_error_seeds"];
  ASSERT_EQ(seeds["seeds"].size(), 3u) << seeds.dump();
  EXPECT_EQ(seeds["seeds_judged"], 3) << seeds.dump();
  double sum = 0;
  for (const auto& e : seeds["by_seed"]["before"]) sum += e.get<double>();
  EXPECT_NEAR(doc["predict_error_before"].get<double>(), sum / 3, 1e-12) << seeds.dump();
  EXPECT_NE(seeds["by_seed"]["before"][0], seeds["by_seed"]["before"][1]) << "another cloud, another run";
  EXPECT_GT(seeds["over_seeds"]["before"]["se"].get<double>(), 0) << seeds.dump();
  EXPECT_EQ(seeds["by_seed"]["after"], seeds["by_seed"]["base_refit"]) << seeds.dump();
  EXPECT_EQ(seeds["gain_over_base_refit"]["after"]["mean"].get<double>(), 0.0) << seeds.dump();
  // One cloud's share of the error: the same model's curves differ from cloud to cloud, and after
  // with none has base_refit's runs, so its scatter too.
  EXPECT_GT(seeds["cloud_scatter"]["before"].get<double>(), 0) << seeds.dump();
  EXPECT_EQ(seeds["cloud_scatter"]["after"], seeds["cloud_scatter"]["base_refit"]) << seeds.dump();
  // Each joint fit says whether its box holds its fit; the summary names those whose box does not.
  std::ifstream summary_file(test_dir("null") / "loop" / "report" / "summary.md");
  const std::string summary{std::istreambuf_iterator<char>(summary_file), {}};
  std::vector<nlohmann::json> fits = {doc["confirmation"]["base_refit"]};
  for (const auto& e : doc["confirmation"]["effects"]) fits.push_back(e);
  for (const auto& f : fits) {
    ASSERT_TRUE(f["box_holds_fit"].is_boolean()) << f.dump();
    const bool holds = f["at_bound"].empty() || f["targets_outside_training"].empty();
    EXPECT_EQ(f["box_holds_fit"].get<bool>(), holds) << f.dump();
    const std::string row = "| " + f["model"].get<std::string>() + " |";
    const std::size_t at = summary.find(row);
    ASSERT_NE(at, std::string::npos) << row;
    const std::string line = summary.substr(at, summary.find('\n', at) - at);
    EXPECT_EQ(line.find("does not reach the data") != std::string::npos, !holds) << line;
  }
  // Each trend carries the measured slope's se (the repeatability) and a simulated slope's
  // scatter between seeds (the held-out runs' noise) for the fitted properties, and an object
  // of the confirmed effects' slopes.
  ASSERT_EQ(doc["trends"].size(), 3u) << doc["trends"].dump();
  for (const auto& t : doc["trends"]) {
    EXPECT_GT(t["measured_se"].get<double>(), 0) << t.dump();
    if (t["property"] == "E_MPa" || t["property"] == "phi_peak_deg") {
      EXPECT_GT(t["seed_se"].get<double>(), 0) << t.dump();
    }
    EXPECT_TRUE(t["effects"].is_object()) << t.dump();
  }
}

// A set of the shapes real data come in: curves digitised at 30 points, no void ratios, and one
// diagnose test of two whose DEM run fails (planted: every run at 400 kPa throws). The loop must
// record the failure, go on, and say what it could not judge; loop.json is the document returned.
TEST(Loop, AFailedRunIsRecordedAndTheLoopGoesOn) {
  const fs::path dir = fresh_dir("failure");
  fs::create_directories(dir / "measured");
  const fs::path manifest = make_measured_set(dir / "measured", {});
  coarsen_measured_curves(dir / "measured", 30);
  const CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  LoopSettings settings = one_cheap_candidate();
  // A candidate none of whose runs can run (marked by an otherwise harmless override): its joint
  // fit fails, and loop.json says so.
  static const std::string kUnrunnable = "twisting_resistance.eta_t=0.123";
  settings.candidates.push_back({"platen_friction", "mu_deg", {10.0, 30.0}, {}, {kUnrunnable}});
  LoopHooks hooks = quiet_hooks();
  hooks.decorate_simulator = [](TestSimulator dem) -> TestSimulator {
    return [dem](const std::map<std::string, double>& p, const MeasuredTest& t,
                 const std::vector<std::string>& o) {
      if (std::find(o.begin(), o.end(), kUnrunnable) != o.end())
        throw std::runtime_error("planted: this candidate cannot run");
      if (t.confinement_kPa == 400) throw std::runtime_error("planted failure at 400 kPa");
      return dem(p, t, o);
    };
  };
  const nlohmann::json doc = run_loop(manifest.string(), c, settings, (dir / "loop").string(), hooks);
  EXPECT_EQ(doc["status"], "ok");
  for (const char* side : {"before", "after"})
    for (const auto& t : doc[side]) {
      const bool planted = t["confinement_kPa"].get<double>() == 400;
      EXPECT_EQ(t["status"], planted ? "failed" : "ok") << t.dump();
      if (planted) {
        EXPECT_NE(t["reason"].get<std::string>().find("planted failure"), std::string::npos);
      }
    }
  EXPECT_EQ(doc["diagnosis"]["chosen"], "none") << describe(doc);  // one diagnose test ran
  EXPECT_EQ(doc["predict_tests_judged"], 1);
  // The fitting tests come from the data, not from the base run's success: 400 kPa stays one.
  // No model runs it, so it leaves every inversion and its held-out runs weigh 0 for all.
  const auto& fitting = doc["confirmation"]["fitting_tests"];
  std::size_t k400 = fitting.size();
  for (std::size_t k = 0; k < fitting.size(); ++k)
    if (fitting[k]["confinement_kPa"].get<double>() == 400) k400 = k;
  ASSERT_LT(k400, fitting.size()) << fitting.dump();
  // Its targets are the measured curve's, as if the base run had run: they once came out 0 with
  // sd 0, and an effect that could run the test then failed its joint fit (an inversion refuses
  // an sd of 0) and dropped out of the ranking unsaid.
  for (const auto& [property, target] : fitting[k400]["targets"].items()) {
    EXPECT_GT(target["sd"].get<double>(), 0) << property << ": " << fitting[k400].dump();
    EXPECT_TRUE(std::isfinite(target["value"].get<double>())) << property;
  }
  EXPECT_GT(fitting[k400]["targets"]["E_MPa"]["value"].get<double>(), 0) << fitting[k400].dump();
  const auto& failed_fits = doc["confirmation"]["failed_joint_fits"];
  ASSERT_EQ(failed_fits.size(), 1u) << failed_fits;
  EXPECT_NE(failed_fits[0].get<std::string>().find("platen_friction: its joint fit failed"), std::string::npos)
      << failed_fits;
  EXPECT_EQ(doc["diagnosis"]["ranking"].size(), 1u) << "the failed fit is not ranked: " << describe(doc);
  const auto& base = doc["confirmation"]["base_refit"];
  EXPECT_NE(base["warnings"].dump().find("test_400.csv: no property could be fitted"), std::string::npos)
      << base["warnings"].dump();
  for (const auto& seed : base["held_out_dem"]) {
    EXPECT_TRUE(seed["failure_charged"][k400].get<bool>()) << seed.dump();
    EXPECT_EQ(seed["cost_per_test"][k400].get<double>(), 0.0) << seed.dump();
    EXPECT_TRUE(std::isfinite(seed["total"].get<double>())) << seed.dump();
  }
  EXPECT_TRUE(std::isfinite(doc["predict_error_before"].get<double>())) << describe(doc);
  const std::string said = doc["not_judged"].dump();
  for (const char* words : {"test_400.csv (400 kPa, diagnose): the base model's run failed",
                            "rests on one diagnose test", "the tests' own densities",
                            "its joint fit failed, so it is not ranked"})
    EXPECT_NE(said.find(words), std::string::npos) << words << " not in " << said;
  std::ifstream on_disk(dir / "loop" / "loop.json");
  EXPECT_EQ(nlohmann::json::parse(on_disk)["not_judged"], doc["not_judged"]);
  std::ifstream summary(dir / "loop" / "report" / "summary.md");
  const std::string md((std::istreambuf_iterator<char>(summary)), std::istreambuf_iterator<char>());
  EXPECT_NE(md.find("## What this run could not judge"), std::string::npos) << md;
}

// Ctrl-C in the middle of the DEM runs (the stop flag raised after the third of them): the loop
// stops with loop.json saying "interrupted"; the same command then finishes it, and once more
// runs no DEM run at all and gives the same verdict (every run kept in DIR/runs).
TEST(Loop, AnInterruptedLoopContinuesWhereItStoppedAndARerunRunsNothingAgain) {
  const fs::path dir = fresh_dir("resume");
  fs::create_directories(dir / "measured");
  const fs::path manifest = make_measured_set(dir / "measured", {});
  const CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  const LoopSettings settings = one_cheap_candidate();
  static volatile std::sig_atomic_t stop = 0;
  auto calls = std::make_shared<std::atomic<int>>(0);
  auto stop_after = std::make_shared<int>(3);
  LoopHooks hooks = quiet_hooks();
  hooks.stop_requested = &stop;
  hooks.decorate_simulator = [calls, stop_after](TestSimulator dem) -> TestSimulator {
    return [dem, calls, stop_after](const std::map<std::string, double>& p, const MeasuredTest& t,
                                    const std::vector<std::string>& o) {
      SimulatedTest s = dem(p, t, o);
      if (++*calls == *stop_after) stop = 1;
      return s;
    };
  };
  const std::string out = (dir / "loop").string();
  EXPECT_THROW(run_loop(manifest.string(), c, settings, out, hooks), Interrupted);
  std::ifstream stopped(dir / "loop" / "loop.json");
  const nlohmann::json said = nlohmann::json::parse(stopped);
  EXPECT_EQ(said["status"], "interrupted");
  EXPECT_NE(said["reason"].get<std::string>().find("rerun the same command"), std::string::npos)
      << said["reason"];
  const int before_stop = calls->load();
  EXPECT_GE(before_stop, 3);

  stop = 0, *stop_after = -1, *calls = 0;
  const nlohmann::json finished = run_loop(manifest.string(), c, settings, out, hooks);
  EXPECT_EQ(finished["status"], "ok");
  EXPECT_GT(calls->load(), 0);
  const int rest = calls->load();

  *calls = 0;
  const nlohmann::json again = run_loop(manifest.string(), c, settings, out, hooks);
  EXPECT_EQ(calls->load(), 0) << "a finished loop ran DEM runs again";
  for (const char* key : {"predict_error_before", "predict_error_base_refit", "predict_error_after"})
    EXPECT_EQ(again[key], finished[key]) << key;
  EXPECT_EQ(again["diagnosis"], finished["diagnosis"]);
  EXPECT_EQ(again["dem_runs"], finished["dem_runs"]) << "the count says what the verdict rests on";
  std::printf("DEM runs through the loop's simulator: %d before the stop, %d after\n", before_stop, rest);
}

// A set at 0.2-1 MPa (calibrate 200, predict 500, diagnose 400 and 1000 kPa), data of the base
// model: every run holds, and the loop chooses none.
TEST(Loop, ASetAtHighConfinementRunsThrough) {
  const fs::path dir = fresh_dir("high_confinement");
  fs::create_directories(dir / "measured");
  const fs::path manifest = make_measured_set(
      dir / "measured", {}, {{200, "calibrate"}, {400, "diagnose"}, {1000, "diagnose"}, {500, "predict"}});
  const CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  const LoopSettings settings = one_cheap_candidate();
  LoopHooks hooks = quiet_hooks();
  const nlohmann::json doc = run_loop(manifest.string(), c, settings, (dir / "loop").string(), hooks);
  for (const char* side : {"before", "after"})
    for (const auto& t : doc[side]) EXPECT_EQ(t["status"], "ok") << t.dump();
  EXPECT_EQ(doc["diagnosis"]["chosen"], "none") << describe(doc);
  EXPECT_LT(doc["predict_error_before"].get<double>(), 0.1) << describe(doc);
}

// A set without diagnose tests: the loop calibrates and predicts, chooses no effect, and says why.
TEST(Loop, ASetWithoutDiagnoseTestsChoosesNoneAndSaysWhy) {
  const fs::path dir = fresh_dir("no_diagnose");
  fs::create_directories(dir / "measured");
  const fs::path manifest = make_measured_set(dir / "measured", {}, {{100, "calibrate"}, {200, "predict"}});
  const CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  const LoopHooks hooks = quiet_hooks();
  const nlohmann::json doc = run_loop(manifest.string(), c, one_cheap_candidate(), (dir / "loop").string(), hooks);
  EXPECT_EQ(doc["diagnosis"]["chosen"], "none");
  EXPECT_TRUE(doc["diagnosis"]["ranking"].empty()) << describe(doc);
  EXPECT_NE(doc["not_judged"].dump().find("the set has no diagnose test"), std::string::npos)
      << doc["not_judged"].dump();
  EXPECT_EQ(doc["predict_tests_judged"], 1);
}

// Too few joint-fit points for base_refit's residual degrees of freedom: an error naming
// --joint-points and the least it takes, in the exception and in loop.json (after the
// calibration, which is kept, and before any joint fit).
TEST(Loop, TooFewJointPointsAreAnErrorNamingTheOption) {
  const fs::path dir = fresh_dir("few_points");
  fs::create_directories(dir / "measured");
  const fs::path manifest = make_measured_set(dir / "measured", {}, {{100, "calibrate"}, {50, "diagnose"}});
  const CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  LoopSettings settings = one_cheap_candidate();
  settings.joint_points = 5;  // K^n, mu and the effect's parameter: linear needs 4 terms + 2
  try {
    run_loop(manifest.string(), c, settings, (dir / "loop").string(), quiet_hooks());
    FAIL() << "5 joint points were accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("--joint-points = 5"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("at least 6"), std::string::npos) << e.what();
  }
  const nlohmann::json doc = nlohmann::json::parse(std::ifstream(dir / "loop" / "loop.json"));
  EXPECT_EQ(doc["status"], "failed");
  EXPECT_NE(doc["reason"].get<std::string>().find("--joint-points"), std::string::npos) << doc.dump(1);
}

// The loop compares whole curves and residuals: a DEM test ended once its features are known
// would not have them, so the loop refuses the setting before it starts.
TEST(Loop, RefusesDemTestsThatEndOnceTheirFeaturesAreKnown) {
  CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  c.run.triaxial.end_after_features_strain = 0.02;
  const fs::path dir = fresh_dir("ends_early");
  try {
    run_loop((dir / "manifest.toml").string(), c, one_cheap_candidate(), (dir / "loop").string(), quiet_hooks());
    FAIL() << "expected a ConfigError";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("end_after_features_strain = 0.02"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(dir / "loop")) << "nothing written";
}

// Curves of 10 points 0.55 % of strain apart cannot resolve E50: it is no target, no test's
// macro error uses it, the loop says so, and the report is still written.
TEST(Loop, AnUnresolvedE50IsLeftOutAndSaid) {
  const fs::path dir = fresh_dir("unresolved");
  fs::create_directories(dir / "measured");
  const fs::path manifest = make_measured_set(dir / "measured", {}, {{100, "calibrate"}, {200, "predict"}});
  coarsen_measured_curves(dir / "measured", 10, /*even_in_strain=*/true);
  const CalibrationConfig c = parse_calibration_config(kLoopConfig, "loop.toml", "");
  const nlohmann::json doc = run_loop(manifest.string(), c, one_cheap_candidate(), (dir / "loop").string(), quiet_hooks());
  EXPECT_EQ(doc["status"], "ok");
  ASSERT_EQ(doc["targets"].size(), 1u) << doc["targets"].dump();
  EXPECT_EQ(doc["targets"][0]["property"], "phi_peak_deg");
  EXPECT_NE(doc["not_judged"].dump().find("E_MPa is not a target"), std::string::npos)
      << doc["not_judged"].dump();
  for (const auto& t : doc["before"]) {
    EXPECT_FALSE(t["macro_errors"].contains("E_MPa")) << t.dump();
    EXPECT_TRUE(t["macro_errors"].contains("phi_peak_deg")) << t.dump();
  }
  EXPECT_TRUE(fs::exists(dir / "loop" / "report" / "summary.md"));
}

// A calibration that cannot run at all (every preparation stops at an overlap bound set far
// below what any contact carries) ends the loop with an error, and loop.json says why.
TEST(Loop, ALoopThatCannotCalibrateLeavesLoopJsonSayingWhy) {
  const fs::path dir = fresh_dir("no_calibration");
  fs::create_directories(dir / "measured");
  std::ofstream manifest(dir / "measured" / "manifest.toml");
  manifest << "name = \"unreachable\"\n";
  const CalibrationConfig good = parse_calibration_config(kLoopConfig, "loop.toml", "");
  const std::string sample = (dir / "measured" / "sample.h5").string();
  ensure_shared_sample(good.run, sample, true);
  write_measured_test(dir / "measured", hidden_model(good, {}), sample, 100, "calibrate", 0, manifest);
  manifest.close();
  CalibrationConfig c = good;
  c.run.engine.max_overlap_ratio = 1e-7;
  const LoopHooks hooks = quiet_hooks();
  EXPECT_THROW(run_loop((dir / "measured" / "manifest.toml").string(), c, LoopSettings{},
                        (dir / "loop").string(), hooks),
               std::exception);
  std::ifstream on_disk(dir / "loop" / "loop.json");
  ASSERT_TRUE(on_disk.good()) << "no loop.json";
  const nlohmann::json doc = nlohmann::json::parse(on_disk);
  EXPECT_EQ(doc["status"], "failed");
  EXPECT_NE(doc["reason"].get<std::string>().find("overlap"), std::string::npos) << doc.dump(1);
}

// ---- The twins at a size of the user's choice: a workflow, not a CI test (`make loop-twins`,
// DEMCAL_TWIN_SPHERES, default 1000); DISABLED_ keeps them out of ctest. Each planted effect must
// be chosen with an after/base_refit predict error of at most 0.7; the base law must give none.

std::size_t twin_spheres() {
  const char* text = std::getenv("DEMCAL_TWIN_SPHERES");
  return text ? std::stoul(text) : 1000;
}

// A twin of `name` with `effect` planted, at the size of the user's choice, must find it.
void expect_twin_found(const std::string& name, const std::vector<std::string>& effect,
                       const std::string& chosen) {
  const nlohmann::json doc = loop_on(name, effect, twin_spheres(), LoopSettings{});
  const nlohmann::json planted = planted_model_score(name, effect, twin_spheres(), doc);
  expect_found(doc, chosen, "; the planted model on the same clouds " + planted.dump());
}

TEST(LoopTwins, DISABLED_PressureDependentStiffness) {
  expect_twin_found(
      "twin_hertz",
      {"pressure_dependent_stiffness.enabled=true", "pressure_dependent_stiffness.exponent=1.0",
       "pressure_dependent_stiffness.reference_overlap_ratio=5e-4"},
      "pressure_dependent_stiffness");
}

// A cemented sand: bonds of 6e5 Pa r^2 (0.6 N at r = 1 mm, about 1.5 times the mean contact force
// at 100 kPa) hold in tension and shear until they break.
TEST(LoopTwins, DISABLED_ContactCohesion) {
  expect_twin_found("twin_cohesion",
                    {"contact_cohesion.enabled=true", "contact_cohesion.normal_strength_Pa=6e5",
                     "contact_cohesion.shear_strength_Pa=6e5"},
                    "contact_cohesion");
}

TEST(LoopTwins, DISABLED_PlatenFriction) {
  expect_twin_found("twin_platen", {"platen_friction.enabled=true", "platen_friction.mu_deg=20"},
                    "platen_friction");
}

TEST(LoopTwins, DISABLED_TwistingResistance) {
  expect_twin_found("twin_twisting",
                    {"twisting_resistance.enabled=true", "twisting_resistance.beta_t=1",
                     "twisting_resistance.eta_t=1"},
                    "twisting_resistance");
}

// Data from another code: YADE with Hertz-Mindlin contacts and a rolling moment
// (data/yade-hertz/README.md), calibrate 100, diagnose 50 and 400, predict 200 kPa. The stiffness
// that grows with pressure is the effect the linear law lacks.
TEST(LoopTwins, DISABLED_YadeHertzMindlin) {
  std::string config = default_loop_config_text();
  const std::string size = "sample.particles=1000";
  config.replace(config.find(size), size.size(), "sample.particles=" + std::to_string(twin_spheres()));
  const CalibrationConfig c = parse_calibration_config(config, "loop.toml", "");
  const fs::path dir = fresh_dir("twin_yade");
  const nlohmann::json doc =
      run_loop((fs::path(DEMCAL_SOURCE_DIR) / "data/yade-hertz/manifest.toml").string(), c,
               LoopSettings{}, (dir / "loop").string(), quiet_hooks());
  expect_found(doc, "pressure_dependent_stiffness");
}

TEST(LoopTwins, DISABLED_BaseModel) {
  const nlohmann::json doc = loop_on("twin_null", {}, twin_spheres(), LoopSettings{});
  EXPECT_EQ(doc["diagnosis"]["chosen"], "none") << describe(doc);
}

}  // namespace
