// The demcal command line: exit codes and messages on bad input, and kill -9 / resume.
#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>
#include <vector>

#include "file_size_limit.hpp"
#include "workflows/io/hdf5_file.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/lab/triaxial.hpp"

namespace {

namespace fs = std::filesystem;

struct Result {
  int exit_code;
  std::string output;
};

// Runs demcal with `args`; `output` is its stdout and, unless told otherwise, its stderr.
Result run(const std::string& args, bool with_stderr = true) {
  const fs::path log = fs::temp_directory_path() / ("demcal_cli_test_" + std::to_string(::getpid()) + ".log");
  const std::string cmd = std::string(DEMCAL_BINARY) + " " + args + " > " + log.string() +
                          (with_stderr ? " 2>&1" : " 2>/dev/null");
  const int status = std::system(cmd.c_str());
  std::ifstream in(log);
  std::stringstream s;
  s << in.rdbuf();
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, s.str()};
}

std::string read(const fs::path& p) {
  std::ifstream in(p);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

TEST(Cli, HelpListsTheSubcommands) {
  const Result r = run("--help");
  EXPECT_EQ(r.exit_code, 0);
  EXPECT_NE(r.output.find("triaxial"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("bench"), std::string::npos) << r.output;
}

TEST(Cli, NoiseRefusesFewerThanTwoReplicatesNamingTheOption) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_noise_" + std::to_string(::getpid()));
  const Result r = run("noise --config " + std::string(DEMCAL_SOURCE_DIR) +
                       "/data/labenne/calibrate.toml --sizes 100 --replicates 1 --out " + dir.string());
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("--replicates"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir / "noise.json"));
}

// A joint box wider than the parameter space: refused before anything runs, naming the option
// and its range.
TEST(Cli, LoopRefusesAJointBoxWiderThanTheSpaceNamingTheOption) {
  const fs::path dir =
      fs::temp_directory_path() / ("demcal_cli_loop_" + std::to_string(::getpid()));
  const Result r =
      run("loop --measured " + std::string(DEMCAL_SOURCE_DIR) +
          "/data/yade-hertz/manifest.toml --joint-half-width 0.7 --out " + dir.string());
  EXPECT_NE(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("--joint-half-width"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("0.5"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dir));
}

TEST(Cli, BadInputExitsNonZeroNamingTheProblem) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_bad_" + std::to_string(::getpid()));
  Result r = run("triaxial --set material.mu_deg=95 --out " + dir.string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("mu_deg"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("[0, 90)"), std::string::npos) << r.output;

  r = run("triaxial --set material.kn=1 --out " + dir.string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown key"), std::string::npos) << r.output;

  r = run("triaxial --config /nonexistent/x.toml --out " + dir.string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("/nonexistent/x.toml"), std::string::npos) << r.output;

  r = run("triaxial --particles 100 --out /proc/demcal-cannot-write");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("/proc/demcal-cannot-write"), std::string::npos) << r.output;

  r = run("triaxial --particles 100 --set engine.time_step_s=1 --out " + dir.string());
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unstable"), std::string::npos) << r.output;
}

// Lines of a Markdown table whose first cell is a number: its data rows.
std::vector<std::string> table_rows(const std::string& output) {
  std::vector<std::string> rows;
  std::istringstream in(output);
  for (std::string line; std::getline(in, line);)
    if (line.size() > 2 && line.rfind("| ", 0) == 0 && std::isdigit((unsigned char)line[2]))
      rows.push_back(line);
  return rows;
}

// The JSON records the children printed to stderr ("bench: {...}"), one per size.
std::vector<nlohmann::json> child_records(const std::string& output) {
  std::vector<nlohmann::json> records;
  std::istringstream in(output);
  for (std::string line; std::getline(in, line);)
    if (line.rfind("bench: {", 0) == 0) records.push_back(nlohmann::json::parse(line.substr(7)));
  return records;
}

TEST(Cli, BenchSizesPrintsOneTableRowPerSize) {
  const Result r =
      run("bench --sizes 60,120 --steps 20 --threads 1 --set sample.preparation_damping=0.2");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("| N | threads | particle-steps/s | s/step |"), std::string::npos)
      << r.output;
  const std::vector<std::string> rows = table_rows(r.output);
  ASSERT_EQ(rows.size(), 2u) << r.output;
  EXPECT_EQ(rows[0].rfind("| 60 | 1 |", 0), 0u) << rows[0];
  EXPECT_EQ(rows[1].rfind("| 120 | 1 |", 0), 0u) << rows[1];
  EXPECT_EQ(rows[0].substr(rows[0].size() - 5), "| - |") << "no exponent without a row above";
  EXPECT_EQ(rows[1].find("| - |"), std::string::npos) << "the second row has its exponent";
  // Every size is prepared the scaling table's way (5 deg friction); the user's --set wins.
  const std::vector<nlohmann::json> records = child_records(r.output);
  ASSERT_EQ(records.size(), 2u) << r.output;
  for (const nlohmann::json& j : records) {
    EXPECT_EQ(j.at("preparation").at("mu_deg").get<double>(), 5.0) << j.dump();
    EXPECT_EQ(j.at("preparation").at("damping").get<double>(), 0.2) << j.dump();
    EXPECT_GT(j.at("preparation").at("steps").get<std::int64_t>(), 0) << j.dump();
  }
}

TEST(Cli, BenchRepeatsReportTheMedianSegmentAndEverySegment) {
  const Result r = run("bench --particles 60 --steps 20 --repeats 3 --threads 1", false);
  ASSERT_EQ(r.exit_code, 0) << r.output;
  std::istringstream lines(r.output);
  std::string last;
  for (std::string line; std::getline(lines, line);)
    if (!line.empty()) last = line;
  const nlohmann::json j = nlohmann::json::parse(last);  // bench's record is its last line
  EXPECT_EQ(j.at("repeats").get<int>(), 3) << j.dump();
  std::vector<double> rates = j.at("particle_steps_per_s_of_each_repeat").get<std::vector<double>>();
  ASSERT_EQ(rates.size(), 3u) << j.dump();
  std::sort(rates.begin(), rates.end());
  EXPECT_EQ(j.at("particle_steps_per_s").get<double>(), rates[1]) << "the median of three";
  EXPECT_EQ(j.at("particle_steps_per_s_range"), nlohmann::json({rates[0], rates[2]}));
  EXPECT_NEAR(j.at("seconds_per_step").get<double>() * rates[1], 60.0, 1e-6)
      << "particles / (seconds per step) of the median segment";

  const Result bad = run("bench --particles 60 --steps 20 --repeats 0");
  EXPECT_EQ(bad.exit_code, 2);
  EXPECT_NE(bad.output.find("--repeats"), std::string::npos) << bad.output;
  EXPECT_NE(bad.output.find("[1, 1000]"), std::string::npos) << bad.output;
}

TEST(Cli, BenchSizesRefusesSizesItCannotTabulate) {
  Result r = run("bench --sizes 200,100 --steps 10");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("increasing"), std::string::npos) << r.output;

  r = run("bench --sizes 10,100 --steps 10");  // the config's own range of sample.particles
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("particles"), std::string::npos) << r.output;

  r = run("bench --sizes 100,200 --particles 300");
  EXPECT_NE(r.exit_code, 0);
  EXPECT_NE(r.output.find("excludes"), std::string::npos) << r.output;
}

// Runs demcal with every file it writes limited to `kib` KiB: a full disk (test::FileSizeLimit;
// the child inherits the limit and the ignored SIGXFSZ).
Result run_with_file_limit(const std::string& args, int kib) {
  test::FileSizeLimit limit(rlim_t(kib) * 1024);
  return run(args);
}

std::vector<std::string> names_in(const fs::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : fs::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

TEST(Cli, AFullDiskIsAClearErrorAndKeepsTheEarlierResults) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_full_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const std::string args = "triaxial --particles 100 --max-axial-strain 0.01 --threads 1 --out " +
                           dir.string() + " --set sample.seed=";
  ASSERT_EQ(run(args + "1").exit_code, 0);
  const std::vector<std::string> files = {"curve.csv", "macro.json", "run.h5"};
  std::vector<std::string> before;
  for (const std::string& f : files) before.push_back(read(dir / f));
  const std::vector<std::string> listing = names_in(dir);

  // Another run into the same folder; its run.h5 (about 70 kB) passes the 40 KiB limit.
  const Result full = run_with_file_limit(args + "2", 40);
  EXPECT_EQ(full.exit_code, 2) << full.output;
  EXPECT_NE(full.output.find("run.h5"), std::string::npos) << full.output;
  EXPECT_NE(full.output.find("disk full"), std::string::npos) << full.output;
  EXPECT_EQ(full.output.find("Segmentation"), std::string::npos) << full.output;
  for (std::size_t k = 0; k < files.size(); ++k)
    EXPECT_EQ(read(dir / files[k]), before[k]) << files[k] << " of the earlier run is kept whole";
  EXPECT_EQ(names_in(dir), listing) << "no staged or temporary file is left behind";
}

TEST(Cli, AFullDiskDuringVtkDumpsStopsTheRunAndKeepsNoCutFile) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_vtk_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  // The force chains of 100 spheres take about 18 kB, the reference state about 5 kB.
  const Result full = run_with_file_limit(
      "triaxial --particles 100 --max-axial-strain 0.01 --threads 1 --vtk-every-strain 0.002 "
      "--out " + dir.string(), 8);
  EXPECT_EQ(full.exit_code, 2) << full.output;
  EXPECT_NE(full.output.find(".vtp"), std::string::npos) << full.output;
  EXPECT_NE(full.output.find("disk full"), std::string::npos) << full.output;
  // VTK's writer returns success after a short write; only its error code tells.
  for (const auto& e : fs::directory_iterator(dir / "vtk")) {
    const std::string text = read(e.path());
    EXPECT_EQ(e.path().string().find(".tmp"), std::string::npos) << e.path();
    EXPECT_NE(text.find("</VTKFile>", text.size() > 32 ? text.size() - 32 : 0), std::string::npos)
        << e.path() << " is cut short";
  }
}

TEST(Cli, APlotCutShortByAFullDiskIsNotKept) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_png_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const std::string args =
      "triaxial --particles 100 --max-axial-strain 0.01 --threads 1 --out " + dir.string();
  const Result plotted = run(args);
  ASSERT_EQ(plotted.exit_code, 0) << plotted.output;
  if (!fs::exists(dir / "curves.png")) GTEST_SKIP() << "no gnuplot here: " << plotted.output;
  const auto png_bytes = fs::file_size(dir / "curves.png");
  const auto h5_bytes = fs::file_size(dir / "run.h5");
  ASSERT_GT(png_bytes, h5_bytes + 1024) << "the limit below must fall between the two files";
  // A limit the results pass under and the PNG does not: the run succeeds without its plot.
  const int kib = int((h5_bytes + png_bytes) / 2 / 1024);
  const Result cut = run_with_file_limit(args, kib);
  EXPECT_EQ(cut.exit_code, 0) << cut.output;
  EXPECT_NE(cut.output.find("cut short"), std::string::npos) << cut.output;
  EXPECT_FALSE(fs::exists(dir / "curves.png")) << "neither the cut PNG nor the earlier one";
  EXPECT_NE(cut.output.find("run.h5}"), std::string::npos) << "the outputs line leaves it out";
}

TEST(Cli, SaveSampleWritesThePreparedSampleNotTheShearedOne) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_save_sample_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const Result r = run("triaxial --particles 200 --max-axial-strain 0.03 --threads 1 --save-sample --out " +
                       dir.string());
  ASSERT_EQ(r.exit_code, 0) << r.output;
  // The file holds what a preparation of the same config makes, before any shear: the same
  // box and the same sphere positions (a run sheared to 3 % would have its axial walls 4 %
  // closer).
  workflows::RunConfig config;
  config.sample.particles = 200;
  config.threads = 1;
  workflows::PreparationReport report;
  const dem::Simulation prepared = workflows::prepare_sample(config, report, /*quiet=*/true);
  const dem::Simulation saved = workflows::load_sample((dir / "sample.h5").string(), config);
  for (int axis = 0; axis < 3; ++axis)
    EXPECT_DOUBLE_EQ(saved.walls().length_m(axis), prepared.walls().length_m(axis)) << axis;
  ASSERT_EQ(saved.particles().size(), prepared.particles().size());
  for (int k = 0; k < 3; ++k)
    EXPECT_DOUBLE_EQ(saved.particles().position[17][k], prepared.particles().position[17][k]) << k;
  fs::remove_all(dir);
}

bool has_checkpoint(const fs::path& h5) {
  if (!fs::exists(h5)) return false;
  try {
    workflows::H5File f(h5.string(), workflows::H5File::Mode::read);
    return f.exists("/checkpoint");
  } catch (const std::exception&) {
    return false;
  }
}

TEST(Cli, KilledRunResumesToTheSameCurve) {
  const fs::path dir = fs::temp_directory_path() / ("demcal_cli_resume_" + std::to_string(::getpid()));
  fs::remove_all(dir);
  const std::string args =
      "triaxial --particles 200 --max-axial-strain 0.02 --checkpoint-every-strain 0.004 "
      "--threads 1 --set sample.seed=3 --out ";
  ASSERT_EQ(run(args + (dir / "full").string()).exit_code, 0);

  const fs::path killed = dir / "killed";
  const fs::path pid_file = dir / "pid";
  const std::string bg = std::string(DEMCAL_BINARY) + " " + args + killed.string() +
                         " > /dev/null 2>&1 & echo $! > " + pid_file.string();
  ASSERT_EQ(std::system(bg.c_str()), 0);
  bool found = false;
  for (int i = 0; i < 6000 && !found; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    found = has_checkpoint(killed / "run.h5");
  }
  ASSERT_TRUE(found) << "no checkpoint appeared";
  const std::string pid = read(pid_file);
  ASSERT_EQ(std::system(("kill -9 " + pid).c_str()), 0) << "the run ended before it could be killed";
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  ASSERT_FALSE(fs::exists(killed / "curve.csv")) << "the run finished before the kill";

  const Result resumed = run("triaxial --resume " + killed.string());
  ASSERT_EQ(resumed.exit_code, 0) << resumed.output;
  EXPECT_EQ(read(dir / "full" / "curve.csv"), read(killed / "curve.csv"))
      << "the resumed curve differs from the uninterrupted one";
}

}  // namespace
