#pragma once
// `demcal bench`: particle-steps per second of the triaxial shear phase on a dense packing under
// the moment law, neighbour search, walls and servo included. The packing is prepared first
// (untimed), then sheared for `steps` steps. Also reports memory: the engine's arrays and the
// process's peak resident set, both per particle.
//
// Beside the engine, the same run times the bare kernel of its law (dem::FixedContactKernel: the
// contact law on the fixed list of contacts of the prepared packing, no neighbour search, no
// walls, no servo) in segments alternating with the engine's, on a copy of the same state, and
// reports the ratio engine / kernel. Before timing, one step of each from the same state checks
// that the kernel is the same law: the contact forces on the spheres away from the walls agree
// (`kernel.force_check`). With --save-sample, the saved sample is loaded back and timed too, in
// segments alternating with the fresh one's, so that a loaded sample slower than a fresh one shows.
//
// `demcal bench --sizes N1,N2,...`: the same at several sizes, each in a child process of its own
// (the peak resident set is per process), and a Markdown table of cost against size. Every size
// is prepared alike by scaling_preparation_overrides().
#include <cstddef>
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "workflows/io/config.hpp"

namespace workflows {

struct BenchOptions {
  std::int64_t particles = 10000;
  std::int64_t steps = 2000;  // timed steps, >= 1
  // Timed segments of `steps` steps each, one after the other on the same shear: the rate
  // reported is the median segment's, with every segment's rate beside it (a VM's noise is
  // +-20 % between single runs).
  int repeats = 1;
  int threads = 1;
  // If set, the prepared sample is saved here (for load_from), loaded back and timed beside the
  // fresh one (`loaded`, `loaded_over_fresh`).
  std::string save_sample_to;
  bool kernel = false;  // `--kernel`: time the bare kernel beside the engine (`kernel`, `engine_over_kernel`)
};

nlohmann::json run_bench(const RunConfig& config, const BenchOptions& options, bool quiet);

// Peak resident memory of this process so far [bytes] (getrusage's ru_maxrss).
std::size_t peak_rss_bytes();

// The preparation of `demcal bench --sizes`, as overrides put before the user's own (which win):
// a little friction (5 deg) and lighter damping (0.3) jam the cloud (52 400 steps, 500 s at one
// thread at 100 000 spheres), where the default frictionless compaction under damping 0.7 creeps
// on as N^0.42 (77 000 steps at 10 000, over an hour at 100 000). Damping 0.1 is faster at 10 000
// (7800 steps) but at 100 000 the walls, whose speed cap is a strain rate, move fast enough that
// an overlap passed 0.1 r at step 706. Only the untimed preparation changes: the timed shear
// runs at the config's friction and damping.
std::vector<std::string> scaling_preparation_overrides();

// Runs `command` plus "--particles N" for every size N, one child process after the other, and
// returns the JSON line each prints. `command` is a demcal executable and the bench arguments
// every size shares. Throws if a child fails.
std::vector<nlohmann::json> run_bench_sizes(const std::vector<std::string>& command,
                                            const std::vector<std::int64_t>& sizes);

// log(t2/t1) / log(n2/n1) for the cost per step t at sizes n: 1 when it grows linearly.
double growth_exponent(double n1, double seconds_per_step1, double n2, double seconds_per_step2);

// The runs of `run_bench_sizes` (increasing sizes) as a Markdown table, one row per size, with
// the growth exponent of the cost per step from the row above.
std::string scaling_table_markdown(const std::vector<nlohmann::json>& runs);

}  // namespace workflows
