// Energy bookkeeping of an undamped many-particle run with friction and rolling: kinetic +
// elastic + dissipated stays equal to the initial energy, and the dissipation never decreases.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

struct EnergyRun {
  double initial_J = 0;
  double max_balance_error_J = 0;  // max |E_k + E_e + D - E_0|
  double min_dissipation_increment_J = 0;
  double final_dissipated_J = 0;
  double max_elastic_J = 0;
  std::int64_t max_contacts = 0;
  std::vector<double> totals;
  std::vector<Vec3> positions;
};

// 200 spheres of a loose cloud in a fixed box, random velocities up to 2 m/s and spins up to
// 2000 rad/s, no damping; Table B friction and rolling unless `elastic`.
EnergyRun gas(int threads, bool elastic) {
  test::ThreadCount scope(threads);
  Material material;
  if (elastic) {
    material.mu_deg = 0;
    material.beta_r = 0;
  }
  CloudSpec cloud;
  cloud.particles = 200;
  cloud.solid_fraction = 0.3;
  cloud.seed = 11;
  double side = 0;
  Particles p = random_cloud(cloud, material.density_kg_m3, side);
  test::randomise_velocities(p, 2.0, 2000.0, 5);
  EngineSettings settings;
  settings.damping = 0;
  settings.time_step_safety = 0.05;  // ~40 steps per contact, so the leapfrog error is small
  Simulation sim(std::move(p), cubic_box(side), material, settings);

  EnergyRun out;
  out.initial_J = kinetic_energy_J(sim);
  double previous_dissipated = 0;
  out.min_dissipation_increment_J = 0;
  for (int sample = 0; sample < 30; ++sample) {
    sim.run(100);
    const double kinetic = kinetic_energy_J(sim), elastic = elastic_energy_J(sim);
    const double dissipated = dissipated_energy_J(sim);
    const double total = kinetic + elastic + dissipated;
    out.totals.push_back(total);
    out.max_balance_error_J = std::max(out.max_balance_error_J, std::abs(total - out.initial_J));
    out.min_dissipation_increment_J =
        std::min(out.min_dissipation_increment_J, dissipated - previous_dissipated);
    previous_dissipated = dissipated;
    out.max_elastic_J = std::max(out.max_elastic_J, elastic);
    out.max_contacts = std::max(out.max_contacts, contact_count(sim));
  }
  out.final_dissipated_J = previous_dissipated;
  out.positions = sim.particles().position;
  return out;
}

// Frictionless, no rolling: only the normal springs store energy, the leapfrog conserves it.
TEST(Energy, ElasticRunConservesKineticPlusElastic) {
  const EnergyRun r = gas(1, true);
  EXPECT_LT(r.max_balance_error_J, 1e-3 * r.initial_J)
      << "E_k + E_e drifted from E_0 = " << r.initial_J << " J by up to " << r.max_balance_error_J
      << " J (tolerance 0.1 %)";
  EXPECT_EQ(r.final_dissipated_J, 0.0) << "nothing can dissipate";
  EXPECT_GT(r.max_contacts, 5) << "too few collisions";
}

TEST(Energy, UndampedRunConservesKineticPlusElasticPlusDissipated) {
  const EnergyRun one = gas(1, false);
  const EnergyRun two = gas(2, false);
  for (const EnergyRun* r : {&one, &two}) {
    EXPECT_LT(r->max_balance_error_J, 0.01 * r->initial_J)
        << "E_k + E_e + D drifted from E_0 = " << r->initial_J << " J by up to "
        << r->max_balance_error_J << " J (tolerance 1 %)";
    EXPECT_GE(r->min_dissipation_increment_J, 0.0) << "dissipation decreased between samples";
    // The run must exercise the law: contacts, stored energy and friction/rolling losses.
    EXPECT_GT(r->max_contacts, 5) << "too few collisions";
    EXPECT_GT(r->max_elastic_J, 0.0);
    EXPECT_GT(r->final_dissipated_J, 0.05 * r->initial_J)
        << "friction and rolling should dissipate";
  }
  EXPECT_EQ(one.totals, two.totals) << "1 and 2 threads differ";
  EXPECT_EQ(one.positions, two.positions) << "1 and 2 threads differ";
}

}  // namespace
}  // namespace dem
