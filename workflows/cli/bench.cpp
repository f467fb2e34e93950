#include "workflows/cli/bench.hpp"

#include <omp.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <iostream>
#include <numeric>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "dem/kernel.hpp"
#include "workflows/io/state_io.hpp"
#include "workflows/lab/triaxial.hpp"

extern char** environ;

namespace workflows {
namespace {

// The middle value (the mean of the two middle ones for an even count).
double median_of(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t h = v.size() / 2;
  return v.size() % 2 == 1 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

nlohmann::json to_json(const dem::EngineMemory& m) {
  return {{"particles", m.particles_bytes}, {"pair_lists", m.pair_lists_bytes},
          {"wall_list", m.wall_list_bytes}, {"contributions", m.contributions_bytes},
          {"cell_grid", m.cell_grid_bytes}, {"total", m.total_bytes()}};
}

std::string joined(const std::vector<std::string>& words) {
  std::string s;
  for (const std::string& w : words) s += (s.empty() ? "" : " ") + w;
  return s;
}

// Runs argv[0] with argv (no shell), its stderr shared with ours; returns what it wrote to stdout.
std::string run_capturing_stdout(const std::vector<std::string>& argv) {
  int pipe_fd[2];
  if (pipe(pipe_fd) != 0) throw std::runtime_error("bench: cannot create a pipe");
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, pipe_fd[1], STDOUT_FILENO);
  posix_spawn_file_actions_addclose(&actions, pipe_fd[0]);
  posix_spawn_file_actions_addclose(&actions, pipe_fd[1]);
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  pid_t pid = 0;
  const int spawn_error = posix_spawn(&pid, args[0], &actions, nullptr, args.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  close(pipe_fd[1]);
  if (spawn_error != 0) {
    close(pipe_fd[0]);
    throw std::runtime_error("bench: cannot start " + argv[0] + ": " + std::strerror(spawn_error));
  }
  std::string out;
  char buffer[4096];
  for (;;) {
    const ssize_t got = read(pipe_fd[0], buffer, sizeof buffer);
    if (got > 0)
      out.append(buffer, std::size_t(got));
    else if (got == 0 || errno != EINTR)
      break;
  }
  close(pipe_fd[0]);
  int status = 0;
  while (waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) throw std::runtime_error("bench: lost track of " + joined(argv));
  }
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    const std::string why = WIFEXITED(status)
                                ? "exit status " + std::to_string(WEXITSTATUS(status))
                                : "killed by signal " + std::to_string(WTERMSIG(status));
    throw std::runtime_error("bench: " + joined(argv) + " failed (" + why + ")");
  }
  return out;
}

// The last non-empty line of a child's output, as JSON.
nlohmann::json last_json_line(const std::string& out, const std::string& command) {
  std::istringstream lines(out);
  std::string line, last;
  while (std::getline(lines, line))
    if (!line.empty()) last = line;
  try {
    return nlohmann::json::parse(last);
  } catch (const nlohmann::json::exception&) {
    throw std::runtime_error("bench: " + command + " printed no JSON line (got \"" + last + "\")");
  }
}

std::string format(const char* spec, double value) {
  char s[64];
  std::snprintf(s, sizeof s, spec, value);
  return s;
}

// The rates of timed segments of `steps` steps each: the median, every segment's, their range.
nlohmann::json rates_json(const std::vector<double>& segment_s, double particle_steps) {
  std::vector<double> rates;
  for (double s : segment_s) rates.push_back(particle_steps / s);
  return {{"particle_steps_per_s", particle_steps / median_of(segment_s)},
          {"particle_steps_per_s_of_each_repeat", rates},
          {"particle_steps_per_s_range",
           {*std::min_element(rates.begin(), rates.end()), *std::max_element(rates.begin(), rates.end())}}};
}

// Rate ratios of two series of segments: the ratio of their medians, and pair by pair (segment k
// of each ran one after the other, so the pair shares the machine's spell).
nlohmann::json ratio_json(const std::vector<double>& numerator_s, const std::vector<double>& denominator_s) {
  std::vector<double> pairs;
  for (std::size_t k = 0; k < numerator_s.size(); ++k) pairs.push_back(denominator_s[k] / numerator_s[k]);
  return {{"of_medians", median_of(denominator_s) / median_of(numerator_s)},
          {"median_of_pairs", median_of(pairs)},
          {"of_each_repeat", pairs}};
}

// One step of the engine and of the kernel from the same state: the contact forces they give the
// spheres with no wall in their list (whose force is the contacts' alone), sum |F_engine - F_kernel|
// over sum |F_kernel|, and how many spheres were compared.
nlohmann::json kernel_force_check(dem::Simulation& sim, dem::FixedContactKernel& kernel) {
  sim.step();
  kernel.step();
  const dem::Particles &e = sim.particles(), &k = kernel.particles();
  const dem::WallContactList& walls = sim.wall_contacts();
  double difference = 0, total = 0;
  std::int64_t compared = 0;
  for (std::size_t i = 0; i < e.size(); ++i) {
    if (walls.first[i] != walls.first[i + 1]) continue;
    difference += (e.force[i] - k.force[i]).norm() + (e.torque[i] - k.torque[i]).norm();
    total += k.force[i].norm();
    ++compared;
  }
  return {{"spheres", compared},
          {"relative_difference", total > 0 ? difference / total : HUGE_VAL},
          {"contact_force_sum_N", total}};
}

}  // namespace

std::vector<std::string> scaling_preparation_overrides() {
  return {"sample.preparation_mu_deg=5", "sample.preparation_damping=0.3"};
}

std::size_t peak_rss_bytes() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  return std::size_t(usage.ru_maxrss) * 1024;  // Linux reports kilobytes
}

nlohmann::json run_bench(const RunConfig& base, const BenchOptions& options, bool quiet) {
  if (options.steps < 1)
    throw std::invalid_argument("bench --steps = " + std::to_string(options.steps) +
                                " must be >= 1");
  if (options.repeats < 1 || options.repeats > 1000)
    throw std::invalid_argument("bench --repeats = " + std::to_string(options.repeats) +
                                " must be in [1, 1000]");
  // Libraries and config only: what the process holds before any sphere exists.
  const std::size_t rss_before_sample = peak_rss_bytes();
  RunConfig config = base;
  config.sample.particles = options.particles;
  // A prepared sample ([sample] load_from) skips the (untimed) preparation; its size wins.
  PreparationReport prep;
  dem::Simulation sim = config.sample.load_from.empty()
                            ? prepare_sample(config, prep, quiet)
                            : load_sample(config.sample.load_from, config);
  if (!options.save_sample_to.empty()) save_sample(options.save_sample_to, sim, config);
  // A large sample saved before preparations ended sorted (compact) is timed as a new one would
  // be; for a newer one this changes nothing.
  if (!config.sample.load_from.empty()) sim.sort_spatially_if_large();
  const std::int64_t particles = static_cast<std::int64_t>(sim.particles().size());
  omp_set_num_threads(options.threads);

  // Shear set-up as in the triaxial test, then time `steps` steps of it.
  const double rate = strain_rate_per_s(config);
  auto set_up_shear = [&](dem::Simulation& s) {
    s.set_friction_deg(config.material.mu_deg);
    const double h0 = s.walls().length_m(2);
    for (int side = 0; side < 2; ++side) {
      dem::Wall& w = s.walls().walls[dem::WallBox::index(2, side)];
      w.control = dem::WallControl::velocity;
      w.velocity_m_s = (side == 0 ? 0.5 : -0.5) * rate * h0;
    }
    s.walls().servo.max_speed_m_s = 10 * rate * s.walls().length_m(0);
    s.run(50);  // warm-up: first list build, page faults
  };
  set_up_shear(sim);
  // The saved sample loaded back, as every sweep point starts (only beside a fresh one).
  std::optional<dem::Simulation> loaded;
  if (!options.save_sample_to.empty() && config.sample.load_from.empty()) {
    loaded.emplace(load_sample(options.save_sample_to, config));
    loaded->sort_spatially_if_large();
    set_up_shear(*loaded);
  }
  std::optional<dem::FixedContactKernel> kernel;
  nlohmann::json force_check;
  if (options.kernel) {
    kernel.emplace(sim);
    force_check = kernel_force_check(sim, *kernel);
  }
  const dem::StepTimings before = sim.timings();
  const std::int64_t builds0 = sim.list_builds();
  // Segments of each, one after the other (engine, loaded, kernel), `repeats` times.
  auto timed = [&](auto& runner) {
    const auto t0 = std::chrono::steady_clock::now();
    runner.run(options.steps);
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  std::vector<double> segment_s, loaded_s, kernel_s;
  for (int k = 0; k < options.repeats; ++k) {
    segment_s.push_back(timed(sim));
    if (loaded) loaded_s.push_back(timed(*loaded));
    if (kernel) kernel_s.push_back(timed(*kernel));
  }
  const double wall_s = std::accumulate(segment_s.begin(), segment_s.end(), 0.0);
  const double median_s = median_of(segment_s);
  const double particle_steps = double(particles) * double(options.steps);
  const nlohmann::json engine_rates = rates_json(segment_s, particle_steps);
  const dem::StepTimings& t = sim.timings();
  // After the timed steps: the lists have their shear-phase size.
  const dem::EngineMemory memory = sim.memory();
  const std::size_t peak_rss = peak_rss_bytes();
  nlohmann::json j;
  j["particles"] = particles;
  j["steps"] = options.steps;
  j["repeats"] = options.repeats;
  j["threads"] = options.threads;
  j["porosity"] = dem::porosity(sim);
  j["contacts_per_particle"] = dem::coordination_number(sim);
  j["verlet_pairs_per_particle"] = double(sim.pairs().size()) / double(particles);
  j["list_builds"] = sim.list_builds() - builds0;
  j["wall_s"] = wall_s;
  j["seconds_per_step"] = median_s / double(options.steps);
  j["time_share"] = {{"lists", (t.lists_s - before.lists_s) / wall_s},
                     {"contacts_and_motion",
                      (t.contacts_and_motion_s - before.contacts_and_motion_s) / wall_s},
                     {"walls_servo", (t.walls_s - before.walls_s) / wall_s}};
  for (const auto& [key, value] : engine_rates.items()) j[key] = value;  // of the median segment
  if (kernel) {
    j["kernel"] = rates_json(kernel_s, particle_steps);
    j["kernel"]["contacts_per_particle"] = double(kernel->contacts()) / double(particles);
    j["kernel"]["force_check"] = force_check;
    j["engine_over_kernel"] = ratio_json(segment_s, kernel_s);
  }
  if (loaded) {
    j["loaded"] = rates_json(loaded_s, particle_steps);
    j["loaded_over_fresh"] = ratio_json(loaded_s, segment_s);
  }
  j["engine_memory_bytes"] = to_json(memory);
  j["engine_bytes_per_particle"] = double(memory.total_bytes()) / double(particles);
  j["peak_rss_bytes"] = peak_rss;
  j["peak_rss_bytes_per_particle"] = double(peak_rss) / double(particles);
  j["peak_rss_before_sample_bytes"] = rss_before_sample;
  if (config.sample.load_from.empty())
    j["preparation"] = {{"mu_deg", prep.preparation_mu_deg},
                        {"damping", config.sample.preparation_damping},
                        {"steps", prep.steps},
                        {"wall_s", prep.wall_s},
                        {"porosity", prep.porosity}};
  return j;
}

std::vector<nlohmann::json> run_bench_sizes(const std::vector<std::string>& command,
                                            const std::vector<std::int64_t>& sizes) {
  std::vector<nlohmann::json> runs;
  for (const std::int64_t n : sizes) {
    std::vector<std::string> argv = command;
    argv.insert(argv.end(), {"--particles", std::to_string(n)});
    runs.push_back(last_json_line(run_capturing_stdout(argv), joined(argv)));
    std::cerr << "bench: " << runs.back().dump() << std::endl;  // each size's full record
  }
  return runs;
}

double growth_exponent(double n1, double seconds_per_step1, double n2, double seconds_per_step2) {
  return std::log(seconds_per_step2 / seconds_per_step1) / std::log(n2 / n1);
}

namespace {
// The run's rate, with the range of its repeats when there were several.
std::string rate_text(const nlohmann::json& run) {
  std::string s = format("%.3g", run.at("particle_steps_per_s").get<double>());
  if (run.value("repeats", 1) > 1) {
    const nlohmann::json& range = run.at("particle_steps_per_s_range");
    s += format(" (%.3g", range.at(0).get<double>()) + format(" to %.3g)", range.at(1).get<double>());
  }
  return s;
}
}  // namespace

std::string scaling_table_markdown(const std::vector<nlohmann::json>& runs) {
  std::string s =
      "| N | threads | particle-steps/s | s/step | engine bytes/particle | peak RSS bytes/particle "
      "| list builds | cost growth exponent |\n"
      "|---:|---:|---:|---:|---:|---:|---:|---:|\n";
  for (std::size_t k = 0; k < runs.size(); ++k) {
    const nlohmann::json& r = runs[k];
    const double n = r.at("particles").get<double>(), t = r.at("seconds_per_step").get<double>();
    std::string exponent = "-";
    if (k > 0) {
      const nlohmann::json& prev = runs[k - 1];
      exponent = format("%.2f", growth_exponent(prev.at("particles").get<double>(),
                                                prev.at("seconds_per_step").get<double>(), n, t));
    }
    s += "| " + std::to_string(r.at("particles").get<std::int64_t>()) + " | " +
         std::to_string(r.at("threads").get<int>()) + " | " +
         rate_text(r) + " | " + format("%.3g", t) +
         " | " + format("%.0f", r.at("engine_bytes_per_particle").get<double>()) + " | " +
         format("%.0f", r.at("peak_rss_bytes_per_particle").get<double>()) + " | " +
         std::to_string(r.at("list_builds").get<std::int64_t>()) + " | " + exponent + " |\n";
  }
  return s;
}

}  // namespace workflows
