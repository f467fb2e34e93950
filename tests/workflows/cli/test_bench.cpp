// The pieces of `demcal bench --sizes` that need no DEM run: the growth exponent of the cost per
// step, the Markdown table, the preparation every size shares, and the peak resident memory. And
// one small bench run: the kernel and the loaded sample timed beside the engine.
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <sstream>
#include <string>
#include <vector>

#include "workflows/cli/bench.hpp"

namespace workflows {
namespace {

nlohmann::json run_at(std::int64_t particles, double seconds_per_step) {
  return {{"particles", particles},
          {"threads", 2},
          {"seconds_per_step", seconds_per_step},
          {"particle_steps_per_s", double(particles) / seconds_per_step},
          {"engine_bytes_per_particle", 2500.0},
          {"peak_rss_bytes_per_particle", 9000.0},
          {"list_builds", 7}};
}

std::vector<std::string> lines_of(const std::string& s) {
  std::vector<std::string> lines;
  std::istringstream in(s);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

TEST(Bench, GrowthExponentIsOneForLinearAndTwoForQuadraticCost) {
  EXPECT_NEAR(growth_exponent(1000, 1e-3, 10000, 1e-2), 1.0, 1e-12);
  EXPECT_NEAR(growth_exponent(1000, 1e-3, 10000, 1e-1), 2.0, 1e-12);
  // 10 % more than linear over a decade: exponent 1 + log10(1.1).
  EXPECT_NEAR(growth_exponent(1000, 1e-3, 10000, 1.1e-2), 1.0 + std::log10(1.1), 1e-12);
}

TEST(Bench, TableHasAHeaderAndOneRowPerSizeWithTheExponentFromTheRowAbove) {
  const std::string table =
      scaling_table_markdown({run_at(1000, 1e-3), run_at(10000, 1e-2), run_at(100000, 2e-1)});
  const std::vector<std::string> lines = lines_of(table);
  ASSERT_EQ(lines.size(), 5u) << table;
  EXPECT_NE(lines[0].find("particle-steps/s"), std::string::npos) << lines[0];
  EXPECT_NE(lines[0].find("peak RSS bytes/particle"), std::string::npos) << lines[0];
  EXPECT_EQ(lines[2], "| 1000 | 2 | 1e+06 | 0.001 | 2500 | 9000 | 7 | - |");
  EXPECT_EQ(lines[3], "| 10000 | 2 | 1e+06 | 0.01 | 2500 | 9000 | 7 | 1.00 |");
  EXPECT_EQ(lines[4], "| 100000 | 2 | 5e+05 | 0.2 | 2500 | 9000 | 7 | 1.30 |");
}

TEST(Bench, TableGivesTheRangeOfTheRepeatsBesideTheirMedian) {
  nlohmann::json repeated = run_at(1000, 1e-3);
  repeated["repeats"] = 3;
  repeated["particle_steps_per_s_range"] = {9e5, 1.1e6};
  nlohmann::json single = run_at(10000, 1e-2);
  single["repeats"] = 1;
  single["particle_steps_per_s_range"] = {1e6, 1e6};
  const std::vector<std::string> lines = lines_of(scaling_table_markdown({repeated, single}));
  ASSERT_EQ(lines.size(), 4u);
  EXPECT_EQ(lines[2], "| 1000 | 2 | 1e+06 (9e+05 to 1.1e+06) | 0.001 | 2500 | 9000 | 7 | - |");
  EXPECT_EQ(lines[3], "| 10000 | 2 | 1e+06 | 0.01 | 2500 | 9000 | 7 | 1.00 |");
}

// The scaling table's preparation overrides only the (untimed) preparation, not what is timed.
TEST(Bench, ScalingPreparationChangesThePreparationOnly) {
  const RunConfig defaults = parse_config("", "defaults");
  const RunConfig c = with_overrides(defaults, scaling_preparation_overrides());
  EXPECT_EQ(c.sample.preparation_mu_deg, 5.0);
  EXPECT_EQ(c.sample.preparation_damping, 0.3);
  EXPECT_EQ(c.material.mu_deg, defaults.material.mu_deg) << "the shear's friction";
  EXPECT_EQ(c.engine.damping, defaults.engine.damping) << "the shear's damping";
  RunConfig back = c;
  back.sample.preparation_mu_deg = defaults.sample.preparation_mu_deg;
  back.sample.preparation_damping = defaults.sample.preparation_damping;
  EXPECT_EQ(to_json(back), to_json(defaults)) << "nothing else changes";
}

TEST(Bench, PeakResidentMemoryIsSaneAndNeverDecreases) {
  const std::size_t before = peak_rss_bytes();
  EXPECT_GT(before, std::size_t(1) << 20) << "a test process holds more than 1 MiB";
  EXPECT_LT(before, std::size_t(1) << 34) << "and less than 16 GiB";
  std::vector<char> block(std::size_t(64) << 20, 1);  // touched: resident
  const std::size_t after = peak_rss_bytes();
  EXPECT_GE(after, before);
  EXPECT_GE(after, block.size()) << "64 MiB touched, yet the peak is " << after << " bytes";
  EXPECT_EQ(block[block.size() / 2], 1);
}

// A rate or ratio of the bench's JSON: present, finite and positive.
double positive_figure(const nlohmann::json& j, const std::string& path) {
  const nlohmann::json::json_pointer pointer(path);
  EXPECT_TRUE(j.contains(pointer)) << path << " missing in " << j.dump();
  if (!j.contains(pointer)) return 0;
  const double v = j.at(pointer).get<double>();
  EXPECT_TRUE(std::isfinite(v) && v > 0) << path << " = " << v;
  return v;
}

// The kernel is the engine's law: one step of each from the same state gives the spheres away
// from the walls the same contact forces (to 1e-12 of their sum), at 1 and 2 threads; its rate,
// the loaded sample's and their ratios to the engine's are reported.
TEST(Bench, TimesTheKernelOfTheSameLawAndALoadedSampleBesideTheEngine) {
  namespace fs = std::filesystem;
  const fs::path sample =
      fs::temp_directory_path() / ("demcal_test_bench_" + std::to_string(::getpid()) + ".h5");
  const RunConfig config =
      with_overrides(parse_config("", "defaults"), scaling_preparation_overrides());
  for (const int threads : {1, 2}) {
    BenchOptions options;
    options.particles = 400;
    options.steps = 20;
    options.repeats = 3;
    options.threads = threads;
    options.kernel = true;
    options.save_sample_to = sample.string();
    const nlohmann::json j = run_bench(config, options, true);
    SCOPED_TRACE("threads " + std::to_string(threads));
    const double engine = positive_figure(j, "/particle_steps_per_s");
    const double kernel = positive_figure(j, "/kernel/particle_steps_per_s");
    EXPECT_NEAR(positive_figure(j, "/engine_over_kernel/of_medians"), engine / kernel,
                1e-12 * engine / kernel);
    positive_figure(j, "/engine_over_kernel/median_of_pairs");
    EXPECT_EQ(j.at("/kernel/particle_steps_per_s_of_each_repeat"_json_pointer).size(), 3u);
    const double loaded = positive_figure(j, "/loaded/particle_steps_per_s");
    EXPECT_NEAR(positive_figure(j, "/loaded_over_fresh/of_medians"), loaded / engine,
                1e-12 * loaded / engine);
    positive_figure(j, "/loaded_over_fresh/median_of_pairs");
    // A dense packing: about 4 to 6 contacts per sphere, each listed once.
    const double contacts = positive_figure(j, "/kernel/contacts_per_particle");
    EXPECT_GT(contacts, 1.0);
    EXPECT_LT(contacts, 4.0);
    const nlohmann::json& check = j.at("/kernel/force_check"_json_pointer);
    EXPECT_GT(check.at("spheres").get<int>(), 20) << "spheres away from the walls";
    positive_figure(j, "/kernel/force_check/contact_force_sum_N");
    EXPECT_LE(check.at("relative_difference").get<double>(), 1e-12)
        << "expected the engine's contact forces, got " << check.dump();
  }
  fs::remove(sample);
}

}  // namespace
}  // namespace workflows
