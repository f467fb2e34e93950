#pragma once
// Independent DEM runs side by side in one process: worker threads, each with its own OpenMP
// thread count (an OpenMP setting is per thread). On a small machine, several 1-thread runs of a
// small sample beat one run at a time with all threads (README, quick start). Results
// are handed to the calling thread as they finish, so that only it writes files. The engine's
// results do not depend on the thread count, so neither do the runs'.
#include <omp.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <deque>
#include <exception>
#include <functional>
#include <mutex>
#include <optional>
#include <thread>
#include <utility>
#include <vector>

namespace workflows {

// How many runs go at once: `requested` if > 0, else as many as the cores hold at
// `threads_per_run` (0 = one thread per run).
inline std::size_t runs_side_by_side(std::size_t requested, int threads_per_run) {
  if (requested > 0) return requested;
  const int cores = std::max(1, omp_get_num_procs());
  return std::size_t(std::max(1, cores / std::max(1, threads_per_run)));
}
// The OpenMP threads of each run: its own setting, or the cores shared among the runs.
inline int threads_of_each_run(std::size_t at_once, int threads_per_run) {
  if (threads_per_run > 0) return threads_per_run;
  return std::max(1, std::max(1, omp_get_num_procs()) / int(std::max<std::size_t>(at_once, 1)));
}

// Runs job(i) for i in `jobs` with `at_once` workers of `omp_threads` OpenMP threads each and
// calls on_result(i, result) in the calling thread as each finishes. `stopped` is polled before
// each new job; returns false if it stopped early (the jobs begun are finished and handed over).
// The first exception of a job or of on_result stops the rest and is rethrown once the workers
// are done. With at_once <= 1 everything runs in the calling thread.
template <class Result>
bool run_side_by_side(const std::vector<std::size_t>& jobs, std::size_t at_once, int omp_threads,
                      const std::function<bool()>& stopped,
                      const std::function<Result(std::size_t)>& job,
                      const std::function<void(std::size_t, Result)>& on_result) {
  if (at_once <= 1) {
    for (std::size_t i : jobs) {
      if (stopped && stopped()) return false;
      on_result(i, job(i));
    }
    return true;
  }
  std::mutex m;
  std::condition_variable ready;
  std::deque<std::pair<std::size_t, Result>> finished;
  std::size_t next = 0, running = 0;
  bool stop = false;
  std::exception_ptr failure;
  auto worker = [&] {
    omp_set_num_threads(omp_threads);
    for (;;) {
      std::size_t i;
      {
        std::lock_guard lock(m);
        if (!stop && stopped && stopped()) stop = true;
        if (stop || next == jobs.size()) return;
        i = jobs[next++];
        ++running;
      }
      std::optional<Result> r;
      std::exception_ptr error;
      try {
        r.emplace(job(i));
      } catch (...) {
        error = std::current_exception();
      }
      std::lock_guard lock(m);
      if (r) finished.emplace_back(i, std::move(*r));
      if (error) {
        if (!failure) failure = error;
        stop = true;
      }
      --running;
      ready.notify_one();
      if (error) return;
    }
  };
  std::vector<std::thread> workers;
  for (std::size_t w = 0; w < std::min(at_once, jobs.size()); ++w) workers.emplace_back(worker);
  try {
    std::unique_lock lock(m);
    for (std::size_t handed = 0; handed < jobs.size();) {
      // Wakes for a result, or for a stop once the running jobs are done (a failure hands
      // nothing over); the time-out is for polling `stopped`.
      ready.wait_for(lock, std::chrono::milliseconds(200),
                     [&] { return !finished.empty() || (stop && running == 0); });
      while (!finished.empty()) {
        auto [i, r] = std::move(finished.front());
        finished.pop_front();
        lock.unlock();
        on_result(i, std::move(r));
        ++handed;
        lock.lock();
      }
      if (!stop && stopped && stopped()) stop = true;
      if (stop && running == 0) break;
    }
  } catch (...) {
    std::lock_guard lock(m);
    if (!failure) failure = std::current_exception();
    stop = true;
  }
  for (std::thread& t : workers) t.join();
  if (failure) std::rethrow_exception(failure);
  return !stop;
}

// Every job's result, in the order of `jobs`' indices 0..n-1 (no stop).
template <class Result>
std::vector<Result> map_side_by_side(std::size_t n, std::size_t at_once, int omp_threads,
                                     const std::function<Result(std::size_t)>& job) {
  std::vector<std::size_t> jobs(n);
  for (std::size_t i = 0; i < n; ++i) jobs[i] = i;
  std::vector<std::optional<Result>> slots(n);
  run_side_by_side<Result>(jobs, at_once, omp_threads, nullptr, job,
                           [&](std::size_t i, Result r) { slots[i].emplace(std::move(r)); });
  std::vector<Result> out;
  out.reserve(n);
  for (auto& s : slots) out.push_back(std::move(*s));
  return out;
}

}  // namespace workflows
