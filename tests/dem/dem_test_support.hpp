#pragma once
// Shared set-ups for the engine's physics tests: thread-count scopes, two hand-placed spheres in a
// large fixed box, and small servo-compacted samples.
#include <omp.h>

#include <cmath>
#include <cstdint>
#include <numbers>
#include <random>
#include <vector>

#include "dem/contact_law.hpp"
#include "dem/packing.hpp"
#include "dem/particles.hpp"
#include "dem/simulation.hpp"
#include "dem/walls.hpp"

namespace dem::test {

// Sets the OpenMP thread count for a scope and restores it afterwards.
class ThreadCount {
 public:
  explicit ThreadCount(int n) : saved_(omp_get_max_threads()) { omp_set_num_threads(n); }
  ~ThreadCount() { omp_set_num_threads(saved_); }
  ThreadCount(const ThreadCount&) = delete;
  ThreadCount& operator=(const ThreadCount&) = delete;

 private:
  int saved_;
};

inline double sphere_mass(double radius_m, double density_kg_m3) {
  return density_kg_m3 * 4.0 / 3.0 * std::numbers::pi * radius_m * radius_m * radius_m;
}

// Two spheres at x_a and x_b (indices 0 and 1).
inline Particles two_spheres(double r_a, const Vec3& x_a, double r_b, const Vec3& x_b,
                             double density_kg_m3) {
  Particles p;
  p.add(x_a, r_a, density_kg_m3);
  p.add(x_b, r_b, density_kg_m3);
  return p;
}

struct SampleSpec {
  std::int64_t particles = 200;
  double mean_radius_m = 1e-3;
  double radius_spread = 0.3;
  double solid_fraction = 0.25;
  std::uint64_t seed = 7;
  double target_stress_Pa = 50e3;
  double servo_max_speed_m_s = 0.5;
  double servo_gain = 0.5;
  double damping = 0.2;
  double max_overlap_ratio = 0.1;
};

// A random cloud in a cubic box whose six walls are servo-controlled towards the target stress.
inline Simulation servo_sample(const SampleSpec& spec, const Material& material) {
  CloudSpec cloud;
  cloud.particles = spec.particles;
  cloud.mean_radius_m = spec.mean_radius_m;
  cloud.radius_spread = spec.radius_spread;
  cloud.solid_fraction = spec.solid_fraction;
  cloud.seed = spec.seed;
  double side = 0;
  Particles p = random_cloud(cloud, material.density_kg_m3, side);
  WallBox box = cubic_box(side);
  for (Wall& w : box.walls) {
    w.control = WallControl::servo;
    w.target_stress_Pa = spec.target_stress_Pa;
  }
  box.servo.max_speed_m_s = spec.servo_max_speed_m_s;
  box.servo.gain = spec.servo_gain;
  EngineSettings settings;
  settings.damping = spec.damping;
  settings.max_overlap_ratio = spec.max_overlap_ratio;
  return Simulation(std::move(p), box, material, settings);
}

// A loose cloud (solid fraction 0.3) of `particles` spheres, default material, walls under servo.
inline Simulation loose_servo_sample(std::int64_t particles) {
  SampleSpec spec;
  spec.particles = particles;
  spec.solid_fraction = 0.3;
  return servo_sample(spec, Material{});
}

// Gives every sphere a random velocity (components uniform in +-v_max) and angular velocity.
inline void randomise_velocities(Particles& p, double v_max_m_s, double w_max_rad_s,
                                 std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  auto u = [&] { return 2.0 * uniform01(rng) - 1.0; };
  for (std::size_t i = 0; i < p.size(); ++i) {
    p.velocity[i] = v_max_m_s * Vec3(u(), u(), u());
    p.angular_velocity[i] = w_max_rad_s * Vec3(u(), u(), u());
  }
}

// Relative difference |a - b| / |b|.
inline double relative_error(double a, double b) {
  return std::abs(a - b) / std::abs(b);
}

}  // namespace dem::test
