// Objectivity of the incremental springs under a rigid rotation of a loaded pair (in the engine
// and in the law used directly), and the balance laws of a Simulation step: the contact forces
// sum to zero and so does the total moment sum (x x F + T).
#include <gtest/gtest.h>

#include <cmath>
#include <string>
#include <vector>

#include "dem/contact_law.hpp"
#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

// A pair of spheres (1 and 0.8 mm) overlapping by 10 um along an oblique normal n0, and the
// rigid rotation applied to it: angular velocity Omega about the pair's centre c.
struct RotatingPair {
  double r_a = 1.0e-3, r_b = 0.8e-3, overlap = 1.0e-5;
  Vec3 c = Vec3::Constant(0.05);
  Vec3 n0 = Vec3(1.0, 1.0, 1.0).normalized();
  Vec3 t1 = Vec3(1.0, -1.0, 0.0).normalized();  // tangent directions at n0
  Vec3 t2 = n0.cross(t1);
  Vec3 omega = 400.0 * (n0 + 2.0 * t1 - t2).normalized();  // [rad/s], has a spin part along n0
  double distance() const { return r_a + r_b - overlap; }
  Vec3 x_a0() const { return c - 0.5 * distance() * n0; }
  Vec3 x_b0() const { return c + 0.5 * distance() * n0; }
  Eigen::Matrix3d rotation(double t_s) const {
    return Eigen::AngleAxisd(omega.norm() * t_s, omega.normalized()).toRotationMatrix();
  }
  // Loading: B slides along t1 (speed u at the contact point) and rolls about t2 relative to A.
  double u = 0.3;         // [m/s]
  double rolling = 5000;  // [rad/s]
};

struct SpringDrift {
  double shear_magnitude = 0;   // max | |F_s| / |F_s0| - 1 |
  double moment_magnitude = 0;  // max | |M| / |M0| - 1 |
  double shear_normal = 0;      // max |F_s . n| / |F_s|
  double moment_normal = 0;     // max |M . n| / |M|
  double shear_corotation = 0;  // max |F_s - R F_s0| / |F_s0|
  double moment_corotation = 0;
  double normal_force = 0;  // max | F . n / (k_n delta) - 1 |
};

void record(SpringDrift& d, const Vec3& fs, const Vec3& m, const Vec3& fs0, const Vec3& m0,
            const Eigen::Matrix3d& R, const Vec3& n) {
  d.shear_magnitude = std::max(d.shear_magnitude, std::abs(fs.norm() / fs0.norm() - 1));
  d.moment_magnitude = std::max(d.moment_magnitude, std::abs(m.norm() / m0.norm() - 1));
  d.shear_normal = std::max(d.shear_normal, std::abs(fs.dot(n)) / fs.norm());
  d.moment_normal = std::max(d.moment_normal, std::abs(m.dot(n)) / m.norm());
  d.shear_corotation = std::max(d.shear_corotation, (fs - R * fs0).norm() / fs0.norm());
  d.moment_corotation = std::max(d.moment_corotation, (m - R * m0).norm() / m0.norm());
}

constexpr int kLoadSteps = 200;
constexpr int kRotationSteps = 3000;

// The engine drives the pair: before every step the positions, velocities and angular
// velocities are set by hand, so the step sees exactly the imposed motion.
TEST(Objectivity, EngineCarriesSpringsWithARigidRotation) {
  test::ThreadCount one_thread(1);
  const RotatingPair pair;
  const Material material;
  EngineSettings settings;
  settings.damping = 0;
  Simulation sim(
      test::two_spheres(pair.r_a, pair.x_a0(), pair.r_b, pair.x_b0(), material.density_kg_m3),
      cubic_box(0.1), material, settings);
  const double dt = sim.time_step_s();
  const PairStiffness k = sim.law().pair(pair.r_a, pair.r_b);
  const double fn = k.kn * pair.overlap;
  const double lb = pair.r_b - 0.5 * pair.overlap;

  Particles& p = sim.particles();
  for (int s = 0; s < kLoadSteps; ++s) {
    p.position[0] = pair.x_a0();
    p.position[1] = pair.x_b0();
    p.velocity[0].setZero();
    p.angular_velocity[0].setZero();
    p.angular_velocity[1] = pair.rolling * pair.t2;
    // Contact-point velocity of B = v_B - l_B w_B x n: compensate the rolling so B slides at u.
    p.velocity[1] = pair.u * pair.t1 + lb * p.angular_velocity[1].cross(pair.n0);
    sim.step();
  }
  ASSERT_EQ(sim.pairs().size(), 1u);
  const Vec3 fs0 = sim.pairs().history[0].shear_force;
  const Vec3 m0 = sim.pairs().history[0].rolling_moment;
  // Both springs loaded but elastic, so that no cap rescaling can hide a wrong carry.
  ASSERT_GT(fs0.norm(), 0.3 * fn * k.tan_mu);
  ASSERT_LT(fs0.norm(), 0.9 * fn * k.tan_mu);
  ASSERT_GT(m0.norm(), 0.3 * fn * k.roll_cap_arm);
  ASSERT_LT(m0.norm(), 0.9 * fn * k.roll_cap_arm);

  SpringDrift drift;
  const std::int64_t builds_before = sim.list_builds();
  for (int s = 0; s < kRotationSteps; ++s) {
    const Eigen::Matrix3d R = pair.rotation(s * dt);
    const Vec3 x[2] = {pair.c + R * (pair.x_a0() - pair.c), pair.c + R * (pair.x_b0() - pair.c)};
    for (int i = 0; i < 2; ++i) {
      p.position[i] = x[i];
      p.velocity[i] = pair.omega.cross(x[i] - pair.c);
      p.angular_velocity[i] = pair.omega;
    }
    sim.step();
    const Vec3 n = R * pair.n0;
    const ContactHistory& h = sim.pairs().history[0];
    record(drift, h.shear_force, h.rolling_moment, fs0, m0, R, n);
    const Vec3 f_b = sim.particles().force[1];
    drift.normal_force = std::max(drift.normal_force, std::abs(f_b.dot(n) / fn - 1));
    ASSERT_LT((f_b - fn * n - h.shear_force).norm(), 1e-9 * fn) << "step " << s;
    ASSERT_LT((sim.particles().force[0] + f_b).norm(), 1e-12 * fn) << "step " << s;
  }
  EXPECT_GT(sim.list_builds(), builds_before) << "the rotation should force list rebuilds";
  EXPECT_LT(drift.shear_magnitude, 1e-9) << "|F_s| changed under a rigid rotation";
  EXPECT_LT(drift.moment_magnitude, 1e-9) << "|M| changed under a rigid rotation";
  EXPECT_LT(drift.shear_normal, 1e-9) << "F_s left the tangent plane";
  EXPECT_LT(drift.moment_normal, 1e-9) << "M left the tangent plane";
  EXPECT_LT(drift.normal_force, 1e-9) << "|F_n| changed under a rigid rotation";
  // The springs turn with the pair (first-order carry: O(N (Omega dt)^2) drift in direction).
  EXPECT_LT(drift.shear_corotation, 5e-4) << "F_s does not turn with the pair";
  EXPECT_LT(drift.moment_corotation, 5e-4) << "M does not turn with the pair";
}

// The same rotation through ContactLaw::evaluate on hand-made kinematics, and two contrasts that
// show the checks bite: without the carry (history normal forgotten every step) the springs leave
// the tangent plane; without the spin term they do not turn with the pair.
enum class Carry { full, none, no_spin };

SpringDrift rotate_with_law(Carry carry) {
  const RotatingPair pair;
  const ContactLaw law{Material{}};
  const PairStiffness k = law.pair(pair.r_a, pair.r_b);
  const double dt = 1e-6;
  ContactHistory h;
  ContactKinematics load;
  load.normal = pair.n0;
  load.overlap_m = pair.overlap;
  load.tangential_velocity = pair.u * pair.t1;
  load.rolling_velocity = pair.rolling * pair.t2;
  for (int s = 0; s < kLoadSteps; ++s) law.evaluate(k, load, dt, h);
  const Vec3 fs0 = h.shear_force, m0 = h.rolling_moment;
  SpringDrift drift;
  for (int s = 1; s <= kRotationSteps; ++s) {
    const Eigen::Matrix3d R = pair.rotation(s * dt);
    ContactKinematics kin;
    kin.normal = R * pair.n0;
    kin.overlap_m = pair.overlap;
    kin.tangential_velocity.setZero();  // rigid motion: no relative motion at the contact
    kin.rolling_velocity.setZero();
    kin.spin_rad_s = carry == Carry::no_spin ? 0.0 : pair.omega.dot(kin.normal);
    if (carry == Carry::none) h.normal.setZero();
    const ContactResult r = law.evaluate(k, kin, dt, h);
    const Vec3 fs = r.force_on_b - r.normal_force * kin.normal;
    record(drift, fs, r.rolling_moment_on_b, fs0, m0, R, kin.normal);
  }
  return drift;
}

TEST(Objectivity, LawCarriesSpringsWithARigidRotation) {
  const SpringDrift d = rotate_with_law(Carry::full);
  EXPECT_LT(d.shear_magnitude, 1e-9);
  EXPECT_LT(d.moment_magnitude, 1e-9);
  EXPECT_LT(d.shear_normal, 1e-9);
  EXPECT_LT(d.moment_normal, 1e-9);
  EXPECT_LT(d.shear_corotation, 5e-4);
  EXPECT_LT(d.moment_corotation, 5e-4);

  const SpringDrift frozen = rotate_with_law(Carry::none);
  EXPECT_GT(frozen.shear_normal, 0.1) << "contrast: a spring not carried leaves the tangent plane";
  EXPECT_GT(frozen.moment_normal, 0.1);

  const SpringDrift no_spin = rotate_with_law(Carry::no_spin);
  EXPECT_LT(no_spin.shear_normal, 1e-9);
  EXPECT_GT(no_spin.shear_corotation, 0.1) << "contrast: without the spin the spring lags";
}

// Newton's third law and the moment balance in a step of a many-particle Simulation: a
// compacted sample whose walls are then moved out of reach.
struct BalanceResult {
  double force_residual = 0, moment_residual = 0;
  std::int64_t contacts = 0;
  std::vector<Vec3> positions;
};

BalanceResult balance(int threads) {
  test::SampleSpec spec;
  spec.particles = 150;
  spec.solid_fraction = 0.3;
  spec.servo_max_speed_m_s = 1.0;
  Simulation sim = test::servo_sample(spec, Material{});
  {
    test::ThreadCount one(1);  // preparation; the checked steps below run at `threads`
    sim.run(3000);
  }
  test::ThreadCount scope(threads);
  const double side = sim.walls().length_m(0);
  for (Wall& w : sim.walls().walls) {
    w.control = WallControl::fixed;
    w.velocity_m_s = 0;
    w.position_m = w.side == 0 ? -side : 2 * side;
  }
  sim.invalidate_lists();
  BalanceResult out;
  for (int s = 0; s < 20; ++s) {
    const std::vector<Vec3> x = sim.particles().position;  // where this step's forces act
    sim.step();
    const Particles& p = sim.particles();
    int wall_contacts = 0;
    for (const Wall& w : sim.walls().walls) wall_contacts += w.contacts;
    EXPECT_EQ(wall_contacts, 0) << "the walls were moved out of reach";
    // Scales: sum of contact force magnitudes, and of their moments about the origin.
    double force_scale = 0, moment_scale = 0;
    for (std::size_t q = 0; q < sim.pairs().size(); ++q) {
      const std::int32_t a = sim.pairs().a[q], b = sim.pairs().b[q];
      const double gap = (x[b] - x[a]).norm() - p.radius[a] - p.radius[b];
      if (gap >= 0) continue;
      const double f = sim.law().pair(p.radius[a], p.radius[b]).kn * -gap;
      force_scale += f;
      moment_scale += f * (x[a].norm() + x[b].norm() + p.radius[a] + p.radius[b]);
    }
    Vec3 sum_f = Vec3::Zero(), sum_m = Vec3::Zero();
    for (std::size_t i = 0; i < p.size(); ++i) {
      sum_f += p.force[i];
      sum_m += x[i].cross(p.force[i]) + p.torque[i];
    }
    out.force_residual = std::max(out.force_residual, sum_f.norm() / force_scale);
    out.moment_residual = std::max(out.moment_residual, sum_m.norm() / moment_scale);
    out.contacts = std::max(out.contacts, contact_count(sim));
  }
  out.positions = sim.particles().position;
  return out;
}

TEST(BalanceLaws, ContactForcesAndMomentsSumToZero) {
  const BalanceResult one = balance(1);
  const BalanceResult two = balance(2);
  for (const BalanceResult* r : {&one, &two}) {
    EXPECT_GT(r->contacts, 150) << "the sample must be in contact for the test to mean anything";
    EXPECT_LT(r->force_residual, 1e-13)
        << "sum of forces, relative to the sum of contact forces: expected 0";
    EXPECT_LT(r->moment_residual, 1e-13)
        << "sum of x x F + T, relative to the sum of contact moments: expected 0";
  }
  EXPECT_EQ(one.positions, two.positions) << "1 and 2 threads differ";
}

}  // namespace
}  // namespace dem
