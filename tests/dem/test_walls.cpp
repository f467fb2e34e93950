// Sphere-wall contact: a sphere pressed into each of the six walls feels k_n delta with
// k_n = r K/2 (ContactLaw::wall), and the wall records it; servo walls bring a small sample to
// its target stress.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <numbers>
#include <string>
#include <vector>

#include "dem/contact_law.hpp"
#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

using test::ThreadCount;

TEST(WallContact, PressedSphereFeelsKnDeltaOnEveryWall) {
  test::ThreadCount one_thread(1);
  const Material material;
  const double r = 1e-3, overlap = 3e-6, side = 0.01;
  const double kn = 4.8e5;  // r K/2 = 1e-3 * 9.6e8 / 2, by hand
  ASSERT_NEAR(ContactLaw(material).wall(r, 0.0).kn, kn, 1e-9);
  for (int w = 0; w < 6; ++w) {
    SCOPED_TRACE("wall " + std::to_string(w));
    const int axis = w / 2, side_index = w % 2;
    Vec3 x = Vec3::Constant(0.5 * side);
    x[axis] = side_index == 0 ? r - overlap : side - r + overlap;
    Particles p;
    p.add(x, r, material.density_kg_m3);
    EngineSettings settings;
    settings.damping = 0;
    Simulation sim(std::move(p), cubic_box(side), material, settings);
    sim.step();

    Vec3 expected = Vec3::Zero();  // on the sphere, pointing into the box
    expected[axis] = (side_index == 0 ? 1.0 : -1.0) * kn * overlap;
    EXPECT_LT((sim.particles().force[0] - expected).norm(), 1e-9 * expected.norm())
        << "force on the sphere: expected " << expected.transpose() << " N, got "
        << sim.particles().force[0].transpose() << " N";
    EXPECT_EQ(sim.particles().torque[0], Vec3::Zero()) << "a normal push makes no torque";
    const Wall& wall = sim.walls().walls[w];
    EXPECT_NEAR(wall.normal_force_N, kn * overlap, 1e-9 * kn * overlap)
        << "wall normal_force_N: expected k_n delta = " << kn * overlap << " N";
    EXPECT_LT((wall.force_N + expected).norm(), 1e-9 * expected.norm())
        << "force on the wall is the reaction";
    EXPECT_EQ(wall.contacts, 1);
    EXPECT_NEAR(wall.contact_stiffness_N_m, kn, 1e-9 * kn);
    for (int o = 0; o < 6; ++o) {
      if (o == w) continue;
      EXPECT_EQ(sim.walls().walls[o].normal_force_N, 0.0) << "untouched wall " << o;
      EXPECT_EQ(sim.walls().walls[o].contacts, 0) << "untouched wall " << o;
    }
    EXPECT_NEAR(sim.walls().stress_Pa(axis), 0.5 * kn * overlap / (side * side),
                1e-9 * kn * overlap / (side * side))
        << "stress of an axis = mean normal force of its two walls / area";
  }
}

// A sphere held at a constant overlap on the floor while sliding along it: with wall friction the
// shear force reaches tan(mu_w) F_n and stays there; without, there is none.
TEST(WallContact, WallFrictionCapsTheShearForce) {
  test::ThreadCount one_thread(1);
  for (double mu_w : {0.2, 0.0}) {
    SCOPED_TRACE("wall friction " + std::to_string(mu_w));
    const Material material;
    const double r = 1e-3, overlap = 3e-6, side = 0.01;
    Particles p;
    p.add(Vec3(0.5 * side, 0.5 * side, r - overlap), r, material.density_kg_m3);
    p.velocity[0] = Vec3(5.0, 0.0, 0.0);
    WallBox box = cubic_box(side);
    box.friction_tan = mu_w;
    EngineSettings settings;
    settings.damping = 0;
    settings.time_step_s = 1e-8;
    Simulation sim(std::move(p), box, material, settings);
    // Slip to the cap: tan(mu_w) k_n delta / k_s = 0.2 * 3e-6 / 0.04 = 1.5e-5 m, i.e. 300 steps.
    for (int s = 0; s < 1000; ++s) {
      sim.particles().position[0].z() = r - overlap;
      sim.particles().velocity[0].z() = 0;
      sim.step();
    }
    const double fn = 4.8e5 * overlap;
    ASSERT_NEAR(sim.walls().low(2).normal_force_N, fn, 1e-9 * fn);
    const Vec3 f = sim.walls().low(2).force_N;
    EXPECT_NEAR(f.x(), mu_w * fn, 1e-9 * fn)
        << "sliding on the wall: shear force on the wall expected +tan(mu_w) F_n = " << mu_w * fn
        << " N (drag along the sliding direction), got " << f.x() << " N";
    EXPECT_NEAR(f.y(), 0.0, 1e-12 * fn);
    if (mu_w > 0) {
      EXPECT_GT(dissipated_energy_J(sim), 0.0) << "wall sliding dissipates";
      EXPECT_LT(sim.particles().velocity[0].x(), 5.0) << "friction slows the sphere";
    } else {
      EXPECT_EQ(dissipated_energy_J(sim), 0.0);
      EXPECT_EQ(sim.particles().velocity[0].x(), 5.0) << "a frictionless wall does not slow it";
    }
  }
}

struct ServoRun {
  std::vector<Vec3> positions;
  std::array<double, 6> wall_forces{};
  std::array<double, 6> wall_positions{};
};

TEST(ServoWalls, SmallSampleReachesTargetStress) {
  const double target = 50e3;
  std::vector<ServoRun> runs;
  for (int threads : {1, 2}) {
    SCOPED_TRACE("threads " + std::to_string(threads));
    ThreadCount scope(threads);
    test::SampleSpec spec;
    spec.particles = 100;
    spec.solid_fraction = 0.3;
    spec.target_stress_Pa = target;
    spec.servo_max_speed_m_s = 1.0;
    Simulation sim = test::servo_sample(spec, Material{});
    const double porosity_before = porosity(sim);
    sim.run(6000);
    for (int axis = 0; axis < 3; ++axis) {
      EXPECT_NEAR(sim.walls().stress_Pa(axis), target, 0.01 * target)
          << "axis " << axis << ": servo stress expected " << target << " Pa";
    }
    for (int w = 0; w < 6; ++w) {
      const Wall& wall = sim.walls().walls[w];
      const double expected = target * sim.walls().area_m2(wall.axis);
      EXPECT_NEAR(wall.normal_force_N, expected, 0.02 * expected) << "wall " << w;
      EXPECT_GT(wall.contacts, 0) << "wall " << w;
    }
    EXPECT_LT(porosity(sim), porosity_before - 0.15) << "the sample must have compacted";
    EXPECT_GT(coordination_number(sim), 1.0) << "a compacted sample has contacts";
    const Eigen::Matrix3d sigma = love_weber_stress_Pa(sim);
    for (int axis = 0; axis < 3; ++axis) {
      EXPECT_NEAR(sigma(axis, axis), target, 0.03 * target)
          << "Love-Weber sigma_" << axis << axis << " in equilibrium vs the wall stress";
    }
    ServoRun run;
    run.positions = sim.particles().position;
    for (int w = 0; w < 6; ++w) {
      run.wall_forces[w] = sim.walls().walls[w].normal_force_N;
      run.wall_positions[w] = sim.walls().walls[w].position_m;
    }
    runs.push_back(run);
  }
  EXPECT_EQ(runs[0].positions, runs[1].positions) << "1 and 2 threads: positions differ";
  EXPECT_EQ(runs[0].wall_forces, runs[1].wall_forces) << "1 and 2 threads: wall forces differ";
  EXPECT_EQ(runs[0].wall_positions, runs[1].wall_positions) << "1 and 2 threads: walls differ";
}

// A simple cubic lattice of n^3 touching spheres fills pi/6 of any box cut along its cell
// planes. Taking away the outer layer loosens the box, not its core.
TEST(CorePorosity, ALatticeCoreIsOneMinusPiOverSixWhateverTheLayerAlongTheWalls) {
  const double r = 1e-3;
  const int n = 8;
  auto lattice = [&](int skip_outer) {
    Particles p;
    for (int i = skip_outer; i < n - skip_outer; ++i)
      for (int j = skip_outer; j < n - skip_outer; ++j)
        for (int k = skip_outer; k < n - skip_outer; ++k)
          p.add(Vec3(r + 2 * r * i, r + 2 * r * j, r + 2 * r * k), r, 2650);
    return Simulation(std::move(p), cubic_box(2 * r * n), Material{}, EngineSettings{});
  };
  const Simulation full = lattice(0), hollow = lattice(1);
  EXPECT_NEAR(porosity(full), 1 - std::numbers::pi / 6, 1e-12);
  EXPECT_GT(porosity(hollow), porosity(full) + 0.2);
  for (const int cells : {1, 2, 3}) {
    EXPECT_NEAR(core_porosity(full, 2 * r * cells), 1 - std::numbers::pi / 6, 1e-12) << cells;
    EXPECT_NEAR(core_porosity(hollow, 2 * r * cells), 1 - std::numbers::pi / 6, 1e-12) << cells;
  }
  EXPECT_NEAR(core_porosity(hollow, 0), porosity(hollow), 1e-12) << "no margin: the box";
  EXPECT_TRUE(std::isnan(core_porosity(full, r * n))) << "a margin of half the box leaves no core";
  // By depth in shells one cell thick: the hollow lattice's empty outer layer, then the lattice;
  // the 16-radius box leaves a centre 4 radii wide after three shells.
  const std::vector<double> shells = porosity_by_depth(hollow, 2 * r);
  ASSERT_EQ(shells.size(), 4u);
  EXPECT_NEAR(shells[0], 1, 1e-12);
  for (std::size_t k = 1; k < shells.size(); ++k) EXPECT_NEAR(shells[k], 1 - std::numbers::pi / 6, 1e-12) << k;
}

}  // namespace
}  // namespace dem
