// Runs side by side: every job once, results in job order, the OpenMP setting of each worker,
// the first exception passed on, the serial path in the calling thread.
#include <gtest/gtest.h>
#include <omp.h>

#include <atomic>
#include <mutex>
#include <set>
#include <stdexcept>
#include <thread>

#include "workflows/side_by_side.hpp"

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
  std::atomic<int> finished{0};
  EXPECT_THROW(map_side_by_side<int>(50, 2, 1,
                                     [&](std::size_t i) {
                                       if (i == 3) throw std::runtime_error("unstable");
                                       ++finished;
                                       return int(i);
                                     }),
               std::runtime_error);
  EXPECT_LT(finished, 49) << "no new job starts after the failure";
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
