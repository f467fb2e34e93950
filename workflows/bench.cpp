#include "workflows/bench.hpp"

#include <omp.h>

#include <chrono>

#include "workflows/state_io.hpp"
#include "workflows/triaxial.hpp"

namespace workflows {

nlohmann::json run_bench(const RunConfig& base, const BenchOptions& options, bool quiet) {
  RunConfig config = base;
  config.sample.particles = options.particles;
  // A prepared sample ([sample] load_from) skips the (untimed) preparation; its size wins.
  PreparationReport prep;
  dem::Simulation sim = config.sample.load_from.empty()
                            ? prepare_sample(config, prep, quiet)
                            : load_sample(config.sample.load_from, config);
  if (!options.save_sample_to.empty()) save_sample(options.save_sample_to, sim, config);
  const std::int64_t particles = static_cast<std::int64_t>(sim.particles().size());
  sim.set_friction_deg(config.material.mu_deg);
  omp_set_num_threads(options.threads);

  // Shear set-up as in the triaxial test, then time `steps` steps of it.
  RunConfig shear_config = config;
  shear_config.triaxial.max_axial_strain = 1.0;  // never reached: the loop below stops first
  const double rate = strain_rate_per_s(config);
  const double h0 = sim.walls().length_m(2);
  for (int side = 0; side < 2; ++side) {
    dem::Wall& w = sim.walls().walls[dem::WallBox::index(2, side)];
    w.control = dem::WallControl::velocity;
    w.velocity_m_s = (side == 0 ? 0.5 : -0.5) * rate * h0;
  }
  sim.walls().servo.max_speed_m_s = 10 * rate * sim.walls().length_m(0);
  sim.run(50);  // warm-up: first list build, page faults
  const dem::StepTimings before = sim.timings();
  const std::int64_t builds0 = sim.list_builds();
  const auto t0 = std::chrono::steady_clock::now();
  sim.run(options.steps);
  const double wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const dem::StepTimings& t = sim.timings();
  nlohmann::json j;
  j["particles"] = particles;
  j["steps"] = options.steps;
  j["threads"] = options.threads;
  j["porosity"] = dem::porosity(sim);
  j["contacts_per_particle"] = dem::coordination_number(sim);
  j["verlet_pairs_per_particle"] = double(sim.pairs().size()) / double(particles);
  j["list_builds"] = sim.list_builds() - builds0;
  j["wall_s"] = wall_s;
  j["time_share"] = {{"lists", (t.lists_s - before.lists_s) / wall_s},
                     {"contact_forces", (t.forces_s - before.forces_s) / wall_s},
                     {"integration", (t.integrate_s - before.integrate_s) / wall_s},
                     {"walls_servo", (t.walls_s - before.walls_s) / wall_s}};
  j["particle_steps_per_s"] = double(particles) * double(options.steps) / wall_s;
  return j;
}

}  // namespace workflows
