// The sweep store with an analytic evaluator: what a point keeps, failed points, resume after a
// crash (an escaping exception and a real abort), interruption, foreign and corrupt stores,
// design limits.
#include <gtest/gtest.h>

#include <chrono>
#include <thread>
#include <omp.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <mutex>
#include <fstream>
#include <set>
#include <string>

#include "file_size_limit.hpp"
#include "workflows/calibration/sweep.hpp"
#include "workflows/io/hdf5_file.hpp"
#include "workflows/io/version.hpp"

namespace {

namespace fs = std::filesystem;
using namespace workflows;

fs::path fresh_dir(const std::string& name) {
  // Per process, so concurrent test runs do not share files.
  const fs::path dir = fs::temp_directory_path() /
                       ("demcal_test_sweep_" + std::to_string(::getpid())) / name;
  fs::remove_all(dir);
  if (fs::exists(dir.parent_path()))
    for (const auto& e : fs::directory_iterator(dir.parent_path()))
      if (e.path().filename().string().rfind(name + ".superseded-", 0) == 0) fs::remove_all(e.path());
  return dir;
}

surrogate::ParameterSpace space2() {
  return {{{"kn_Pa", 1e8, 1e10, surrogate::Scale::kLog, std::nullopt},
           {"mu_deg", 10, 40, surrogate::Scale::kLinear, std::nullopt},
           {"eta_r", 0.5, 2.0, surrogate::Scale::kLinear, 1.0}}};
}

RunConfig run_config() { return parse_config("", "test", {}); }

// E and phi from kn and mu, and a three-row curve, so every stored field can be checked.
PointResult analytic(const SweepPoint& p) {
  PointResult r;
  r.outputs["E_MPa"] = 100 * std::pow(p.value("kn_Pa") / 1e9, 0.8);
  r.outputs["phi_peak_deg"] = 10 + 0.6 * p.value("mu_deg");
  r.curve.axial_strain = {0, 0.01, 0.02};
  r.curve.volumetric_strain = {0, 0.001, -0.002};
  r.curve.q_kPa = {0, 100, 150};
  r.curve.sigma1_kPa = {100, 200, 250};
  r.curve.sigma3_kPa = {100, 100, 100};
  r.steps = 42;
  return r;
}

SweepPlan plan_of(std::size_t points, std::uint64_t seed = 1) {
  DesignSpec d;
  d.points = points;
  d.seed = seed;
  return make_design_plan(space2(), d, run_config());
}

SweepOptions quiet() {
  SweepOptions o;
  o.quiet = true;
  return o;
}

std::size_t files_in(const fs::path& dir, const std::string& suffix) {
  std::size_t n = 0;
  for (const auto& e : fs::directory_iterator(dir)) {
    const std::string name = e.path().filename().string();
    if (name.size() >= suffix.size() && name.substr(name.size() - suffix.size()) == suffix) ++n;
  }
  return n;
}

TEST(Sweep, StoresEveryPointWithInputsOutputsCurveStatusAndProvenance) {
  const fs::path dir = fresh_dir("stores");
  const SweepPlan plan = plan_of(8);
  const SweepSummary s = run_sweep(dir.string(), plan, run_config(), analytic, quiet());
  EXPECT_EQ(s.n_ok, 8u);
  EXPECT_EQ(s.n_evaluated, 8u);
  EXPECT_FALSE(s.interrupted);

  const SweepStore store = read_sweep_store(dir.string());
  ASSERT_EQ(store.points.size(), 8u);
  EXPECT_EQ(store.hash, plan.hash);
  ASSERT_EQ(store.space.size(), 3u);
  EXPECT_EQ(store.space[0].scale, surrogate::Scale::kLog);
  EXPECT_DOUBLE_EQ(*store.space[2].fixed_value, 1.0);
  for (std::size_t i = 0; i < 8; ++i) {
    const StoredPoint& p = store.points[i];
    EXPECT_EQ(p.index, i);
    EXPECT_EQ(p.status, PointStatus::kOk);
    ASSERT_EQ(p.physical.size(), 3u);
    for (std::size_t k = 0; k < 3; ++k) {
      EXPECT_EQ(p.physical[k], plan.points[i].physical[k]) << "point " << i << " input " << k;
      EXPECT_EQ(p.unit[k], plan.points[i].unit[k]) << "point " << i << " input " << k;
    }
    EXPECT_DOUBLE_EQ(p.physical[2], 1.0) << "fixed eta_r";
    EXPECT_NEAR(p.outputs.at("E_MPa"), 100 * std::pow(p.physical[0] / 1e9, 0.8), 1e-9);
    EXPECT_NEAR(p.outputs.at("phi_peak_deg"), 10 + 0.6 * p.physical[1], 1e-12);
    ASSERT_EQ(p.curve.size(), 3u);
    EXPECT_DOUBLE_EQ(p.curve.q_kPa[2], 150);
    EXPECT_DOUBLE_EQ(p.curve.sigma3_kPa[1], 100);
    EXPECT_EQ(p.seed, run_config().sample.seed);
    EXPECT_EQ(p.steps, 42);
    EXPECT_GE(p.wall_s, 0.0);
    EXPECT_DOUBLE_EQ(p.confinement_kPa, 100.0);
  }
  H5File f((dir / "sweep.h5").string(), H5File::Mode::read);
  EXPECT_EQ(f.string_attribute("/", "demcal_version"), workflows::demcal_version());
  EXPECT_TRUE(f.has_attribute("/", "config_json"));
  EXPECT_EQ(f.string_attribute("/", "parameter_names"), "kn_Pa,mu_deg,eta_r");
  std::size_t cols = 0;
  EXPECT_EQ(f.read_doubles("/table/physical", &cols).size(), 24u);
  EXPECT_EQ(cols, 3u);
  EXPECT_EQ(f.read_doubles("/table/E_MPa").size(), 8u);

  // Rerunning a complete store evaluates nothing.
  int calls = 0;
  const SweepSummary again = run_sweep(
      dir.string(), plan, run_config(),
      [&](const SweepPoint& p) {
        ++calls;
        return analytic(p);
      },
      quiet());
  EXPECT_EQ(calls, 0);
  EXPECT_EQ(again.n_ok, 8u);
}

// Points side by side (worker threads): every point evaluated once, on a worker with the OpenMP
// thread count asked for, and the same store as one at a time; a point whose evaluator throws a
// std::exception is recorded as failed, and an exception of another kind stops the sweep with
// the finished points on disk, as in the serial sweep.
TEST(Sweep, PointsSideBySideGiveTheSameStoreAsOneAtATime) {
  const SweepPlan plan = plan_of(9);
  SweepOptions serial = quiet();
  const fs::path one = fresh_dir("side_by_side_1"), three = fresh_dir("side_by_side_3");
  run_sweep(one.string(), plan, run_config(), analytic, serial);

  std::mutex m;
  std::multiset<std::size_t> seen;
  std::set<int> omp_threads;
  SweepOptions parallel = quiet();
  parallel.side_by_side = 3;
  RunConfig run = run_config();
  run.threads = 1;
  const SweepSummary s = run_sweep(
      three.string(), plan, run,
      [&](const SweepPoint& p) {
        {
          std::lock_guard lock(m);
          seen.insert(p.index);
          omp_threads.insert(omp_get_max_threads());
        }
        if (p.index == 4) throw std::runtime_error("unstable at point 4");
        return analytic(p);
      },
      parallel);
  EXPECT_EQ(s.n_evaluated, 9u);
  EXPECT_EQ(s.n_ok, 8u);
  EXPECT_EQ(s.n_failed, 1u);
  EXPECT_EQ(seen.size(), 9u);
  for (std::size_t i = 0; i < 9; ++i) EXPECT_EQ(seen.count(i), 1u) << "point " << i;
  EXPECT_EQ(omp_threads, std::set<int>{1});

  const SweepStore a = read_sweep_store(one.string()), b = read_sweep_store(three.string());
  ASSERT_EQ(b.points.size(), 9u);
  for (std::size_t i = 0; i < 9; ++i) {
    EXPECT_EQ(b.points[i].index, i);
    if (i == 4) {
      EXPECT_EQ(b.points[i].status, PointStatus::kFailed);
      EXPECT_EQ(b.points[i].reason, "unstable at point 4");
      continue;
    }
    EXPECT_EQ(b.points[i].outputs, a.points[i].outputs) << "point " << i;
    EXPECT_EQ(b.points[i].physical, a.points[i].physical) << "point " << i;
  }

  // An exception that is not a point's failure (here not a std::exception) stops the sweep and
  // reaches the caller once the running points are done; the finished ones are on disk.
  struct Crash {};
  const fs::path crashed = fresh_dir("side_by_side_crash");
  EXPECT_THROW(run_sweep(crashed.string(), plan, run,
                         [&](const SweepPoint& p) -> PointResult {
                           if (p.index == 2) throw Crash{};
                           return analytic(p);
                         },
                         parallel),
               Crash);
  EXPECT_GE(files_in(crashed / "points", ".h5"), 2u);
  const SweepSummary rerun = run_sweep(crashed.string(), plan, run, analytic, parallel);
  EXPECT_EQ(rerun.n_ok, 9u);
  EXPECT_LE(rerun.n_evaluated, 7u);
}

TEST(Sweep, FailedPointIsRecordedWithItsReasonAndTheSweepGoesOn) {
  const fs::path dir = fresh_dir("failed");
  const SweepPlan plan = plan_of(6);
  auto flaky = [](const SweepPoint& p) {
    if (p.index == 3) throw std::runtime_error("no equilibrium after 4000000 steps (test)");
    return analytic(p);
  };
  const SweepSummary s = run_sweep(dir.string(), plan, run_config(), flaky, quiet());
  EXPECT_EQ(s.n_ok, 5u);
  EXPECT_EQ(s.n_failed, 1u);
  const SweepStore store = read_sweep_store(dir.string());
  EXPECT_EQ(store.points[3].status, PointStatus::kFailed);
  EXPECT_NE(store.points[3].reason.find("no equilibrium"), std::string::npos)
      << "reason: " << store.points[3].reason;
  EXPECT_TRUE(store.points[3].outputs.empty());
  EXPECT_EQ(store.points[4].status, PointStatus::kOk) << "the sweep went on after the failure";
  H5File f((dir / "sweep.h5").string(), H5File::Mode::read);
  EXPECT_TRUE(std::isnan(f.read_doubles("/table/E_MPa")[3]));
  EXPECT_EQ(f.read_ints("/table/status")[3], 0);

  // A rerun keeps the failure (the same inputs fail again); --retry-failed reruns only it.
  int calls = 0;
  auto counting = [&](const SweepPoint& p) {
    ++calls;
    return analytic(p);
  };
  run_sweep(dir.string(), plan, run_config(), counting, quiet());
  EXPECT_EQ(calls, 0);
  SweepOptions retry = quiet();
  retry.retry_failed = true;
  const SweepSummary r = run_sweep(dir.string(), plan, run_config(), counting, retry);
  EXPECT_EQ(calls, 1);
  EXPECT_EQ(r.n_ok, 6u);
}

struct Crash {};  // not a std::exception: escapes the sweep like a crash would end it

TEST(Sweep, ResumeAfterACrashRunsOnlyTheMissingPointsAndKeepsEachOnce) {
  const fs::path dir = fresh_dir("crash");
  const SweepPlan plan = plan_of(10);
  int calls = 0;
  auto crashing = [&](const SweepPoint& p) {
    if (++calls == 5) throw Crash{};
    return analytic(p);
  };
  EXPECT_THROW(run_sweep(dir.string(), plan, run_config(), crashing, quiet()), Crash);
  EXPECT_EQ(files_in(dir / "points", ".h5"), 4u) << "four points were committed before the crash";
  EXPECT_FALSE(fs::exists(dir / "sweep.h5"));
  EXPECT_THROW(read_sweep_store(dir.string()), std::runtime_error);
  // What a crash in the middle of writing leaves: a temporary file, never a point.
  std::ofstream(dir / "points" / "point_000004.h5.tmp") << "half a point";

  std::set<std::size_t> evaluated;
  auto recording = [&](const SweepPoint& p) {
    evaluated.insert(p.index);
    return analytic(p);
  };
  const SweepSummary s = run_sweep(dir.string(), plan, run_config(), recording, quiet());
  EXPECT_EQ(s.n_evaluated, 6u);
  EXPECT_EQ(evaluated, (std::set<std::size_t>{4, 5, 6, 7, 8, 9}));
  const SweepStore store = read_sweep_store(dir.string());
  ASSERT_EQ(store.points.size(), 10u);
  std::set<std::size_t> indices;
  for (const auto& p : store.points) {
    EXPECT_EQ(p.status, PointStatus::kOk) << "point " << p.index;
    indices.insert(p.index);
  }
  EXPECT_EQ(indices.size(), 10u) << "every point exactly once";
  EXPECT_EQ(files_in(dir / "points", ".h5"), 10u);
}

TEST(Sweep, ResumeAfterTheProcessAbortsMidSweep) {
  // "fast": the child is a fork of this process, so it writes into this test's folder (the
  // evaluator below starts no threads, so forking is safe here).
  GTEST_FLAG_SET(death_test_style, "fast");
  const fs::path dir = fresh_dir("abort");
  const SweepPlan plan = plan_of(7);
  EXPECT_EXIT(
      {
        int calls = 0;
        run_sweep(dir.string(), plan, run_config(),
                  [&](const SweepPoint& p) {
                    if (++calls == 4) std::abort();  // dies inside the fourth point
                    return analytic(p);
                  },
                  quiet());
        std::exit(0);
      },
      testing::KilledBySignal(SIGABRT), "");
  ASSERT_EQ(files_in(dir / "points", ".h5"), 3u);
  int calls = 0;
  run_sweep(
      dir.string(), plan, run_config(),
      [&](const SweepPoint& p) {
        ++calls;
        return analytic(p);
      },
      quiet());
  EXPECT_EQ(calls, 4) << "only the four missing points are run";
  const SweepStore store = read_sweep_store(dir.string());
  EXPECT_EQ(store.count(PointStatus::kOk), 7u);
}

// The sweep with a stop requested (Ctrl-C) during its `points`-th point.
SweepSummary interrupted_during_point(const fs::path& dir, const SweepPlan& plan, int points) {
  volatile std::sig_atomic_t stop = 0;
  SweepOptions o = quiet();
  o.stop_requested = &stop;
  int calls = 0;
  return run_sweep(dir.string(), plan, run_config(),
                   [&](const SweepPoint& p) {
                     if (++calls == points) stop = 1;
                     return analytic(p);
                   },
                   o);
}

TEST(Sweep, InterruptionStopsBetweenPointsAndTheRerunCompletes) {
  const fs::path dir = fresh_dir("interrupt");
  const SweepPlan plan = plan_of(5);
  const SweepSummary s = interrupted_during_point(dir, plan, 2);
  EXPECT_TRUE(s.interrupted);
  EXPECT_EQ(s.n_ok, 2u) << "the point under way is finished and kept";
  EXPECT_EQ(s.n_missing, 3u);
  EXPECT_EQ(read_sweep_store(dir.string()).count(PointStatus::kMissing), 3u);
  const SweepSummary done = run_sweep(dir.string(), plan, run_config(), analytic, quiet());
  EXPECT_EQ(done.n_evaluated, 3u);
  EXPECT_EQ(done.n_ok, 5u);
}

// A resumed stage's cost is that of all its calls: the store keeps the sum, and a store of
// another plan in the folder (superseded) does not add to it.
TEST(Sweep, TheStoreSumsTheWallTimeOfEveryCallOnIt) {
  const fs::path dir = fresh_dir("wall_time");
  const SweepPlan plan = plan_of(4);
  const SweepSummary first = interrupted_during_point(dir, plan, 2);
  ASSERT_TRUE(first.interrupted);
  EXPECT_EQ(first.wall_s_all_calls, first.wall_s);
  auto slow = [](const SweepPoint& p) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    return analytic(p);
  };
  const SweepSummary second = run_sweep(dir.string(), plan, run_config(), slow, quiet());
  EXPECT_EQ(second.n_evaluated, 2u);
  EXPECT_GE(second.wall_s, 0.04);
  EXPECT_DOUBLE_EQ(second.wall_s_all_calls, first.wall_s + second.wall_s);
  const SweepSummary third = run_sweep(dir.string(), plan, run_config(), slow, quiet());
  EXPECT_EQ(third.n_evaluated, 0u);
  EXPECT_DOUBLE_EQ(third.wall_s_all_calls, second.wall_s_all_calls + third.wall_s);
  SweepOptions supersede = quiet();
  supersede.supersede_foreign = true;
  const SweepSummary other = run_sweep(dir.string(), plan_of(3, 7), run_config(), slow, supersede);
  EXPECT_EQ(other.wall_s_all_calls, other.wall_s);
}

TEST(Sweep, AFullDiskStopsTheSweepNamingTheFileAndLosesNoPoint) {
  const fs::path dir = fresh_dir("full_disk");
  const SweepPlan plan = plan_of(6);
  interrupted_during_point(dir, plan, 3);
  ASSERT_EQ(read_sweep_store(dir.string()).count(PointStatus::kOk), 3u);
  {
    test::FileSizeLimit limit(1024);  // a point file takes several kB
    try {
      run_sweep(dir.string(), plan, run_config(), analytic, quiet());
      ADD_FAILURE() << "a full disk should stop the sweep";
    } catch (const std::runtime_error& e) {
      EXPECT_NE(std::string(e.what()).find(dir.string()), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("disk full"), std::string::npos) << e.what();
    }
  }
  EXPECT_EQ(read_sweep_store(dir.string()).count(PointStatus::kOk), 3u) << "the store as it was";
  EXPECT_EQ(files_in(dir / "points", ".h5"), 3u) << "no point file cut short";
  EXPECT_EQ(files_in(dir / "points", ".tmp"), 0u);
  const SweepSummary done = run_sweep(dir.string(), plan, run_config(), analytic, quiet());
  EXPECT_EQ(done.n_evaluated, 3u);
  EXPECT_EQ(done.n_ok, 6u);
}

TEST(Sweep, StoreOfAnotherDesignIsRefusedNamingTheDifference) {
  const fs::path dir = fresh_dir("foreign_design");
  run_sweep(dir.string(), plan_of(6), run_config(), analytic, quiet());
  try {
    run_sweep(dir.string(), plan_of(7), run_config(), analytic, quiet());
    FAIL() << "expected a refusal";
  } catch (const std::runtime_error& e) {
    const std::string what = e.what();
    EXPECT_NE(what.find("another design"), std::string::npos) << what;
    EXPECT_NE(what.find("design.points: 6 in the store vs 7"), std::string::npos) << what;
  }
  // A different run config is another design too.
  RunConfig other = run_config();
  other.sample.particles = 500;
  DesignSpec d;
  d.points = 6;
  try {
    run_sweep(dir.string(), make_design_plan(space2(), d, other), other, analytic, quiet());
    FAIL() << "expected a refusal";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("run.sample.particles"), std::string::npos) << e.what();
  }
  EXPECT_EQ(read_sweep_store(dir.string()).count(PointStatus::kOk), 6u) << "nothing was lost";

  // Threads and paths do not change results, so they do not change the design.
  RunConfig threads = run_config();
  threads.threads = 2;
  threads.sample.load_from = "/elsewhere/sample.h5";
  EXPECT_EQ(make_design_plan(space2(), d, threads).hash, plan_of(6).hash);

  // Derived stores (calibrate's) are superseded instead, the old one kept aside.
  SweepOptions o = quiet();
  o.supersede_foreign = true;
  const SweepPlan seven = plan_of(7);
  run_sweep(dir.string(), seven, run_config(), analytic, o);
  EXPECT_EQ(read_sweep_store(dir.string()).points.size(), 7u);
  EXPECT_TRUE(fs::exists(dir.string() + ".superseded-" + plan_of(6).hash + "/sweep.h5"));
  fs::remove_all(dir.string() + ".superseded-" + plan_of(6).hash);
}

TEST(Sweep, CorruptOrForeignFilesAreClearErrorsAndLoseNothing) {
  const fs::path dir = fresh_dir("corrupt");
  const SweepPlan plan = plan_of(4);
  run_sweep(dir.string(), plan, run_config(), analytic, quiet());

  // A corrupt point file is moved aside and that point alone recomputed.
  std::ofstream(dir / "points" / "point_000002.h5", std::ios::trunc) << "garbage";
  int calls = 0;
  run_sweep(
      dir.string(), plan, run_config(),
      [&](const SweepPoint& p) {
        ++calls;
        return analytic(p);
      },
      quiet());
  EXPECT_EQ(calls, 1);
  EXPECT_TRUE(fs::exists(dir / "points" / "point_000002.h5.corrupt"));
  EXPECT_EQ(read_sweep_store(dir.string()).count(PointStatus::kOk), 4u);

  // A point file of another design in this store is refused.
  const fs::path other = fresh_dir("corrupt_other");
  run_sweep(other.string(), plan_of(4, 99), run_config(), analytic, quiet());
  fs::copy_file(other / "points" / "point_000001.h5", dir / "points" / "point_000001.h5",
                fs::copy_options::overwrite_existing);
  try {
    run_sweep(dir.string(), plan, run_config(), analytic, quiet());
    FAIL() << "expected a refusal";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("belongs to another design"), std::string::npos)
        << e.what();
  }

  // Stores that are not sweeps.
  const fs::path junk = fresh_dir("corrupt_junk");
  fs::create_directories(junk);
  std::ofstream(junk / "sweep.h5") << "not HDF5 at all";
  try {
    read_sweep_store(junk.string());
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find((junk / "sweep.h5").string()), std::string::npos)
        << e.what();
  }
  {
    H5File f((junk / "sweep.h5").string(), H5File::Mode::create);
    f.set_attribute("/", "kind", "demcal triaxial run");
  }
  try {
    read_sweep_store(junk.string());
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("not a demcal sweep store"), std::string::npos)
        << e.what();
  }
  // A folder with a sweep.h5 but no design file is not taken over by a new sweep.
  EXPECT_THROW(run_sweep(junk.string(), plan, run_config(), analytic, quiet()), std::runtime_error);
  // A corrupt design file says so.
  std::ofstream(dir / "sweep_design.json", std::ios::trunc) << "{ not json";
  try {
    run_sweep(dir.string(), plan, run_config(), analytic, quiet());
    FAIL() << "expected an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("corrupt or foreign sweep design file"),
              std::string::npos)
        << e.what();
  }
}

// A corrupt store's point count, index or step count (NaN, negative, beyond int64) is an error
// naming the file, the attribute and its range, not an undefined cast to an integer.
TEST(Sweep, CorruptCountsInTheStoreAreClearErrors) {
  const fs::path dir = fresh_dir("corrupt_counts");
  run_sweep(dir.string(), plan_of(3), run_config(), analytic, quiet());
  const std::string store = (dir / "sweep.h5").string();
  // Sets one attribute of the store and returns the error of reading it back.
  auto error_with = [&](const std::string& object, const std::string& name, double value) {
    H5File(store, H5File::Mode::read_write).set_attribute(object, name, value);
    try {
      read_sweep_store(dir.string());
    } catch (const std::runtime_error& e) {
      return std::string(e.what());
    }
    return std::string("(no error)");
  };
  for (const double bad : {std::nan(""), -1.0, 2.5, 1e19, 10001.0}) {
    const std::string e = error_with("/", "n_points", bad);
    EXPECT_NE(e.find(store + ": attribute n_points of / = "), std::string::npos) << e;
    EXPECT_NE(e.find(" is not a whole number in [0, 10000]"), std::string::npos) << e;
  }
  EXPECT_EQ(error_with("/", "n_points", 3), "(no error)");
  std::string e = error_with("/points/000001", "index", 1e19);
  EXPECT_NE(e.find(store + ": attribute index of /points/000001 = 1e+19 is not a whole number in "
                           "[0, 9999]"),
            std::string::npos)
      << e;
  error_with("/points/000001", "index", 1);
  e = error_with("/points/000002", "steps", -1);
  EXPECT_NE(e.find(store + ": attribute steps of /points/000002 = -1 is not a whole number in "
                           "[0, 9007199254740991]"),
            std::string::npos)
      << e;
}

TEST(Sweep, DesignLimitsAndBadBoundsAreClearErrors) {
  DesignSpec big;
  big.points = kMaxSweepPoints + 1;
  try {
    make_design_plan(space2(), big, run_config());
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("10000"), std::string::npos) << e.what();
  }
  surrogate::ParameterSpace bad = space2();
  bad.dimensions[1].low = 40;
  bad.dimensions[1].high = 10;
  try {
    make_design_plan(bad, DesignSpec{}, run_config());
    FAIL() << "expected an error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("'mu_deg': low (40) must be below high (10)"),
              std::string::npos)
        << e.what();
  }
  surrogate::ParameterSpace fixed = space2();
  fixed.dimensions[0].fixed_value = 1e9;
  fixed.dimensions[1].fixed_value = 30;
  EXPECT_THROW(make_design_plan(fixed, DesignSpec{}, run_config()), std::invalid_argument);

  DesignSpec oat;
  oat.kind = DesignKind::kOneAtATime;
  oat.levels = 4;
  const SweepPlan p = make_design_plan(space2(), oat, run_config(), {1e9, 30, 1.0});
  EXPECT_EQ(p.points.size(), 1u + 2u * 4u) << "base + 2 free parameters x 4 levels";
  EXPECT_DOUBLE_EQ(p.points[0].physical[1], 30.0) << "the base point first";
}

TEST(Sweep, LocalParametersMapOntoTheMaterial) {
  dem::Material m;
  set_local_parameter(m, "kn_Pa", 2e9);
  set_local_parameter(m, "alpha", 0.1);
  set_local_parameter(m, "mu_deg", 25);
  set_local_parameter(m, "beta_r", 0.3);
  set_local_parameter(m, "eta_r", 0.7);
  EXPECT_EQ(m.kn_Pa, 2e9);
  EXPECT_EQ(m.alpha, 0.1);
  EXPECT_EQ(m.mu_deg, 25);
  EXPECT_EQ(m.beta_r, 0.3);
  EXPECT_EQ(m.eta_r, 0.7);
  EXPECT_THROW(set_local_parameter(m, "kn", 1), std::invalid_argument);
}

}  // namespace
