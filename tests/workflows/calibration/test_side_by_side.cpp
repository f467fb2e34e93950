// Runs side by side: every job once, results in job order, the OpenMP setting of each worker,
// the first exception passed on, the serial path in the calling thread.
#include <gtest/gtest.h>
#include <omp.h>

#include <atomic>
#include <chrono>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>

#include "workflows/calibration/side_by_side.hpp"

namespace {

using workflows::map_side_by_side;
using workflows::run_side_by_side;

TEST(SideBySide, EveryJobOnceInOrderWithTheWorkersOpenMpSetting) {
  std::atomic<int> calls{0};
  std::mutex m;
  std::set<std::thread::id> threads;
  std::set<int> omp;
  const std::vector<double> out = map_side_by_side<double>(17, 3, 1, [&](std::size_t i) {
    ++calls;
    std::lock_guard lock(m);
    threads.insert(std::this_thread::get_id());
    omp.insert(omp_get_max_threads());
    return 2.0 * double(i);
  });
  ASSERT_EQ(out.size(), 17u);
  for (std::size_t i = 0; i < out.size(); ++i) EXPECT_EQ(out[i], 2.0 * double(i));
  EXPECT_EQ(calls, 17);
  EXPECT_LE(threads.size(), 3u);
  EXPECT_EQ(threads.count(std::this_thread::get_id()), 0u) << "jobs run on the workers";
  EXPECT_EQ(omp, std::set<int>{1});
}

TEST(SideBySide, OneAtATimeRunsInTheCallingThread) {
  std::set<std::thread::id> threads;
  map_side_by_side<int>(4, 1, 1, [&](std::size_t i) {
    threads.insert(std::this_thread::get_id());
    return int(i);
  });
  EXPECT_EQ(threads, std::set<std::thread::id>{std::this_thread::get_id()});
}

TEST(SideBySide, TheFirstExceptionReachesTheCallerAfterTheRunningJobs) {
  // Job 3 fails while the other worker is inside a job. That job must be finished, not
  // abandoned, when the exception reaches the caller; and no job may start once the failure is
  // recorded. The failure is recorded a moment after the throw (the first throw of a process can
  // take milliseconds), so jobs take time, more of it after the throw: instant jobs let the
  // other worker run through all 46 left in that moment (CI saw 49 of 49 finished).
  std::atomic<int> started{0}, finished{0};
  std::atomic<bool> thrown{false};
  EXPECT_THROW(map_side_by_side<int>(50, 2, 1,
                                     [&](std::size_t i) {
                                       ++started;
                                       if (i == 3) {
                                         thrown = true;
                                         throw std::runtime_error("unstable");
                                       }
                                       std::this_thread::sleep_for(
                                           std::chrono::milliseconds(thrown ? 50 : 1));
                                       ++finished;
                                       return int(i);
                                     }),
               std::runtime_error);
  EXPECT_EQ(finished + 1, started) << "every job begun, but the failing one, is finished";
  // 20 jobs begun would take the failing worker being held off for about 0.8 s.
  EXPECT_LT(started, 20) << "no new job starts after the failure";
}

TEST(SideBySide, StopsBetweenJobsAndSaysSo) {
  std::vector<std::size_t> jobs(20);
  for (std::size_t i = 0; i < jobs.size(); ++i) jobs[i] = i;
  std::atomic<int> started{0};
  std::size_t handed = 0;
  const bool complete = run_side_by_side<int>(
      jobs, 2, 1, [&] { return started >= 4; },
      [&](std::size_t i) {
        ++started;
        return int(i);
      },
      [&](std::size_t, int) { ++handed; });
  EXPECT_FALSE(complete);
  EXPECT_EQ(handed, std::size_t(started.load())) << "every job begun is handed over";
  EXPECT_LT(handed, 20u);
}

TEST(SideBySide, AutoUsesTheCoresAtTheRunsThreadCount) {
  const int cores = omp_get_num_procs();
  EXPECT_EQ(workflows::runs_side_by_side(0, 0), std::size_t(cores));
  EXPECT_EQ(workflows::runs_side_by_side(0, cores), 1u);
  EXPECT_EQ(workflows::runs_side_by_side(3, 1), 3u);
  EXPECT_EQ(workflows::threads_of_each_run(1, 0), cores);
  EXPECT_EQ(workflows::threads_of_each_run(2, 5), 5);
}

}  // namespace
