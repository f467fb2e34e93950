// The loop's store of DEM runs (run_store.hpp) with a counting stand-in for the DEM: a kept run
// is read back bit for bit instead of run again, a failure is kept (a stopped shear with its
// curve so far), an interruption is not, a stop starts no new run, and a torn or foreign file is
// run again.
#include <gtest/gtest.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <limits>
#include <stdexcept>
#include <string>

#include "workflows/io/hash.hpp"
#include "workflows/lab/triaxial.hpp"
#include "workflows/loop/run_store.hpp"

namespace {

namespace fs = std::filesystem;
using namespace workflows;

using Parameters = std::map<std::string, double>;
using Overrides = std::vector<std::string>;

fs::path fresh_dir(const std::string& name) {
  const fs::path dir =
      fs::temp_directory_path() / ("demcal_test_run_store_" + std::to_string(::getpid())) / name;
  fs::remove_all(dir);
  return dir;
}

// A stand-in for the DEM: a curve and macro properties made from the inputs (one NaN among
// them, as an unresolved property), counting its calls; kn_Pa < 0 fails, kn_Pa = 0 is
// interrupted.
struct CountingSimulator {
  std::shared_ptr<std::atomic<int>> calls = std::make_shared<std::atomic<int>>(0);
  TestSimulator simulator() const {
    auto n = calls;
    return [n](const Parameters& p, const MeasuredTest& t, const Overrides&) {
      ++*n;
      const double kn = p.at("kn_Pa");
      if (kn < 0) throw std::runtime_error("planted failure: K^n " + std::to_string(kn));
      if (kn == 0) throw Interrupted("interrupted in the run");
      SimulatedTest s;
      for (int i = 0; i < 5; ++i) {
        s.curve.axial_strain.push_back(0.01 * i);
        s.curve.volumetric_strain.push_back(-1e-3 * i / 3.0);
        s.curve.q_kPa.push_back(kn * 1e-7 * std::sqrt(double(i)) + t.confinement_kPa);
        s.curve.sigma1_kPa.push_back(s.curve.q_kPa.back() + t.confinement_kPa);
        s.curve.sigma3_kPa.push_back(t.confinement_kPa);
      }
      s.macro = {{"E_MPa", kn / 3e7}, {"nu", std::numeric_limits<double>::quiet_NaN()}};
      s.loaded_overlap_ratio = 1.0 / 3.0;
      return s;
    };
  }
};

RunIdentity by_inputs() {
  return [](const Parameters& p, const MeasuredTest& t, const Overrides& o) {
    std::string id = t.file + "@" + std::to_string(t.confinement_kPa);
    for (const auto& [k, v] : p) id += ";" + k + "=" + std::to_string(v);
    for (const auto& x : o) id += ";" + x;
    return id;
  };
}

MeasuredTest test_at(double kPa) {
  MeasuredTest t;
  t.file = "test_" + std::to_string(int(kPa)) + ".csv";
  t.confinement_kPa = kPa;
  return t;
}

TEST(RunStore, AKeptRunIsReadBackBitForBitInsteadOfRunAgain) {
  const fs::path dir = fresh_dir("kept");
  CountingSimulator dem;
  const TestSimulator stored = stored_simulator(dem.simulator(), by_inputs(), dir, nullptr);
  const MeasuredTest t = test_at(100);
  const SimulatedTest first = stored({{"kn_Pa", 1.3e9}}, t, {"a=1"});
  const SimulatedTest again = stored({{"kn_Pa", 1.3e9}}, t, {"a=1"});
  EXPECT_EQ(dem.calls->load(), 1);
  EXPECT_EQ(again.curve.q_kPa, first.curve.q_kPa);
  EXPECT_EQ(again.curve.volumetric_strain, first.curve.volumetric_strain);
  EXPECT_EQ(again.curve.sigma3_kPa, first.curve.sigma3_kPa);
  EXPECT_EQ(again.macro.at("E_MPa"), first.macro.at("E_MPa"));
  EXPECT_TRUE(std::isnan(again.macro.at("nu")));
  EXPECT_EQ(again.loaded_overlap_ratio, first.loaded_overlap_ratio);
  // Any input changed is another run.
  stored({{"kn_Pa", 1.3e9}}, t, {"a=2"});
  stored({{"kn_Pa", 1.4e9}}, t, {"a=1"});
  stored({{"kn_Pa", 1.3e9}}, test_at(200), {"a=1"});
  EXPECT_EQ(dem.calls->load(), 4);
  // Another store on the same folder (a new process) reads them too.
  CountingSimulator later;
  stored_simulator(later.simulator(), by_inputs(), dir, nullptr)({{"kn_Pa", 1.4e9}}, t, {"a=1"});
  EXPECT_EQ(later.calls->load(), 0);
}

TEST(RunStore, AFailureIsKeptAndAnInterruptionIsNot) {
  const fs::path dir = fresh_dir("failures");
  CountingSimulator dem;
  const TestSimulator stored = stored_simulator(dem.simulator(), by_inputs(), dir, nullptr);
  const MeasuredTest t = test_at(400);
  for (int k = 0; k < 2; ++k) {
    try {
      stored({{"kn_Pa", -1.0}}, t, {});
      ADD_FAILURE() << "the planted failure did not throw";
    } catch (const Interrupted&) {
      ADD_FAILURE() << "a failure came back as an interruption";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find("planted failure"), std::string::npos) << e.what();
    }
  }
  EXPECT_EQ(dem.calls->load(), 1) << "a failed run fails the same way: it is not run again";
  EXPECT_THROW(stored({{"kn_Pa", 0.0}}, t, {}), Interrupted);
  EXPECT_THROW(stored({{"kn_Pa", 0.0}}, t, {}), Interrupted);
  EXPECT_EQ(dem.calls->load(), 3) << "an interrupted run is to be run again";
}

// A shear stopped by a step (ShearStopped) is a failure kept with its curve so far, and read back
// as the same ShearStopped: the predict error compares models over the range such a curve covers.
TEST(RunStore, AStoppedShearIsKeptWithItsCurveSoFar) {
  const fs::path dir = fresh_dir("stopped");
  auto calls = std::make_shared<std::atomic<int>>(0);
  dem::Curve so_far;
  for (int i = 0; i < 4; ++i) {
    so_far.axial_strain.push_back(0.01 * i + 1.0 / 3.0);
    so_far.volumetric_strain.push_back(-1e-3 * i / 7.0);
    so_far.q_kPa.push_back(100.0 / 3.0 * i);
    so_far.sigma1_kPa.push_back(200.0 / 3.0 * i);
    so_far.sigma3_kPa.push_back(100.0 / 7.0);
  }
  const TestSimulator stops = [calls, so_far](const Parameters&, const MeasuredTest&, const Overrides&) -> SimulatedTest {
    ++*calls;
    throw ShearStopped("step 7: an overlap reached 0.11", so_far);
  };
  for (int k = 0; k < 2; ++k) {
    try {
      stored_simulator(stops, by_inputs(), dir, nullptr)({{"kn_Pa", 1e8}}, test_at(200), {});
      ADD_FAILURE() << "the stopped shear did not throw";
    } catch (const ShearStopped& e) {
      EXPECT_EQ(std::string(e.what()), "step 7: an overlap reached 0.11");
      EXPECT_EQ(e.curve.axial_strain, so_far.axial_strain) << "read " << k;
      EXPECT_EQ(e.curve.volumetric_strain, so_far.volumetric_strain);
      EXPECT_EQ(e.curve.q_kPa, so_far.q_kPa);
      EXPECT_EQ(e.curve.sigma1_kPa, so_far.sigma1_kPa);
      EXPECT_EQ(e.curve.sigma3_kPa, so_far.sigma3_kPa);
    }
  }
  EXPECT_EQ(calls->load(), 1) << "the second was read back, not run";
}

TEST(RunStore, AStopStartsNoNewRunAndStillReadsTheKeptOnes) {
  const fs::path dir = fresh_dir("stop");
  CountingSimulator dem;
  volatile std::sig_atomic_t stop = 0;
  const TestSimulator stored = stored_simulator(dem.simulator(), by_inputs(), dir, &stop);
  const MeasuredTest t = test_at(100);
  stored({{"kn_Pa", 1e9}}, t, {});
  stop = 1;
  EXPECT_NO_THROW(stored({{"kn_Pa", 1e9}}, t, {}));
  try {
    stored({{"kn_Pa", 2e9}}, t, {});
    ADD_FAILURE() << "a new run started after the stop";
  } catch (const Interrupted& e) {
    EXPECT_NE(std::string(e.what()).find(dir.string()), std::string::npos) << e.what();
  }
  EXPECT_EQ(dem.calls->load(), 1);
}

TEST(RunStore, ATornOrForeignFileIsRunAgainAndOverwritten) {
  const fs::path dir = fresh_dir("torn");
  const MeasuredTest t = test_at(100);
  const Parameters p = {{"kn_Pa", 1e9}};
  const fs::path file = dir / (fnv1a_hex(by_inputs()(p, t, {})) + ".json");
  fs::create_directories(dir);
  for (const std::string& text : {std::string("{\"identity\": \"tru"),
                                  std::string("{\"identity\": \"another run\", \"status\": \"ok\"}")}) {
    std::ofstream(file) << text;
    CountingSimulator dem;
    const SimulatedTest s = stored_simulator(dem.simulator(), by_inputs(), dir, nullptr)(p, t, {});
    EXPECT_EQ(dem.calls->load(), 1) << text;
    EXPECT_EQ(s.macro.at("E_MPa"), 1e9 / 3e7);
    CountingSimulator next;
    stored_simulator(next.simulator(), by_inputs(), dir, nullptr)(p, t, {});
    EXPECT_EQ(next.calls->load(), 0) << "the file was not overwritten with the run";
  }
}

}  // namespace
