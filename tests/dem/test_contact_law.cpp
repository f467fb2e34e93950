// The pure moment law (ContactLaw::evaluate on hand-made kinematics, no Simulation): shear
// spring and Coulomb slider, rolling spring and its cap, elastic unloading after either cap, and
// the per-pair stiffness combination checked by hand.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <string>

#include "dem/contact_law.hpp"

namespace dem {
namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// A pair of 1 mm spheres along an oblique normal, pressed to a constant overlap, with the
// tangent direction t (unit, normal to n) along which the motion is imposed.
struct ShearSetup {
  Vec3 n = Vec3(2.0, -1.0, 2.0) / 3.0;
  Vec3 t = Vec3(1.0, 2.0, 0.0) / std::sqrt(5.0);
  double radius_m = 1e-3;
  double overlap_m = 1e-5;
  double dt_s = 1e-5;

  ContactKinematics kinematics(const Vec3& tangential_velocity,
                               const Vec3& rolling_velocity) const {
    ContactKinematics k;
    k.normal = n;
    k.overlap_m = overlap_m;
    k.tangential_velocity = tangential_velocity;
    k.rolling_velocity = rolling_velocity;
    return k;
  }
};

TEST(ContactLawShear, SpringThenCoulombSlidingThenElasticUnloading) {
  for (double mu_deg : {30.0, 20.0}) {
    SCOPED_TRACE("mu = " + std::to_string(mu_deg) + " deg");
    Material material;
    material.mu_deg = mu_deg;
    const ContactLaw law(material);
    ShearSetup s;
    ASSERT_NEAR(s.n.dot(s.t), 0.0, 1e-15);
    const PairStiffness k = law.pair(s.radius_m, s.radius_m);
    const double fn = k.kn * s.overlap_m;
    const double cap = fn * std::tan(mu_deg * kDeg);
    const double u = 0.01;  // imposed tangential speed of B relative to A [m/s]
    const double du = u * s.dt_s;
    const double slip_onset = cap / k.ks;               // displacement at which the slider starts
    const int load_steps = int(2.0 * slip_onset / du);  // half elastic, half sliding

    ContactHistory h;
    int elastic_steps = 0, sliding_steps = 0;
    double dissipated = 0, work_in = 0;
    Vec3 f_prev = Vec3::Zero();
    const ContactKinematics forward = s.kinematics(u * s.t, Vec3::Zero());
    for (int step = 1; step <= load_steps; ++step) {
      const ContactResult r = law.evaluate(k, forward, s.dt_s, h);
      const Vec3 shear = r.force_on_b - r.normal_force * s.n;
      ASSERT_NEAR(r.normal_force, fn, 1e-12 * fn) << "F_n = k_n delta";
      ASSERT_LT(shear.dot(s.n), 1e-12 * cap) << "shear force must stay tangential";
      ASSERT_LT((shear - h.shear_force).norm(), 1e-12 * cap) << "history holds the shear force";
      ASSERT_EQ(r.rolling_moment_on_b, Vec3::Zero()) << "no rolling imposed, no moment";
      const double displacement = step * du;
      dissipated += r.dissipated_J;
      work_in += -0.5 * (shear + f_prev).dot(forward.tangential_velocity) * s.dt_s;
      f_prev = shear;
      if (k.ks * displacement < cap * (1 - 1e-12)) {
        const Vec3 expected = -k.ks * displacement * s.t;
        ASSERT_LT((shear - expected).norm(), 1e-9 * expected.norm())
            << "step " << step << ": elastic shear expected -k_s du = " << expected.transpose()
            << ", got " << shear.transpose();
        ASSERT_FALSE(r.sliding) << "step " << step;
        ASSERT_EQ(r.dissipated_J, 0.0) << "step " << step << ": elastic, no dissipation";
        ++elastic_steps;
      } else if (k.ks * displacement > cap * (1 + 1e-9)) {
        ASSERT_NEAR(shear.norm(), cap, 1e-12 * cap)
            << "step " << step << ": sliding force expected |F_n| tan(mu) = " << cap << " N";
        ASSERT_LT((shear + cap * s.t).norm(), 1e-9 * cap) << "sliding force opposes the slip";
        ASSERT_TRUE(r.sliding) << "step " << step;
        const double expected_dissipation = cap * (displacement - slip_onset);
        ASSERT_NEAR(dissipated, expected_dissipation, 1e-9 * expected_dissipation)
            << "step " << step << ": dissipation expected cap x slip";
        ++sliding_steps;
      }
    }
    ASSERT_GT(elastic_steps, 100);
    ASSERT_GT(sliding_steps, 100);
    // Energy put in by the imposed motion = stored + dissipated (trapezoid rule on the work).
    const double stored =
        elastic_energy_J(k, s.overlap_m, h) - 0.5 * k.kn * s.overlap_m * s.overlap_m;
    EXPECT_NEAR(stored, 0.5 * cap * cap / k.ks, 1e-9 * stored) << "stored shear energy at the cap";
    EXPECT_NEAR(work_in, stored + dissipated, 1e-3 * work_in)
        << "work in " << work_in << " J vs stored + dissipated " << stored + dissipated << " J";

    // Reversal: the very first step unloads with slope k_s; sliding resumes only after a travel
    // of 2 cap / k_s, at the opposite cap.
    const double dissipated_at_reversal = dissipated;
    const ContactKinematics backward = s.kinematics(-u * s.t, Vec3::Zero());
    const int unload_steps = int(2.0 * slip_onset / du * (1 - 1e-6));
    for (int step = 1; step <= unload_steps; ++step) {
      const ContactResult r = law.evaluate(k, backward, s.dt_s, h);
      const Vec3 shear = r.force_on_b - r.normal_force * s.n;
      const Vec3 expected = (-cap + k.ks * step * du) * s.t;
      ASSERT_LT((shear - expected).norm(), 1e-9 * cap)
          << "unloading step " << step << ": expected " << expected.transpose() << ", got "
          << shear.transpose();
      ASSERT_FALSE(r.sliding) << "unloading step " << step << " must be elastic";
      dissipated += r.dissipated_J;
    }
    EXPECT_EQ(dissipated, dissipated_at_reversal) << "no dissipation while unloading elastically";
    for (int step = 0; step < 10; ++step) {
      const ContactResult r = law.evaluate(k, backward, s.dt_s, h);
      if (step >= 1) {
        EXPECT_TRUE(r.sliding) << "sliding at the opposite cap";
      }
    }
    const Vec3 shear = h.shear_force;
    EXPECT_LT((shear - cap * s.t).norm(), 1e-9 * cap)
        << "opposite cap expected " << (cap * s.t).transpose() << ", got " << shear.transpose();
  }
}

// A normal force that drops (partial unloading of the overlap) rescales the springs onto the
// new, smaller caps at once. With no tangential or rolling motion nothing works on the springs,
// so whatever stored energy they lose is dissipated: D = E_spring,before - E_spring,after.
TEST(ContactLawCaps, NormalUnloadingAtRestDissipatesTheReleasedSpringEnergy) {
  const ContactLaw law{Material{}};
  ShearSetup s;
  s.dt_s = 1e-4;
  const PairStiffness k = law.pair(s.radius_m, s.radius_m);
  ContactHistory h;
  // Load both springs onto their caps.
  const ContactKinematics load = s.kinematics(1e-3 * s.t, 20.0 * s.t.cross(s.n));
  for (int i = 0; i < 20000; ++i) law.evaluate(k, load, s.dt_s, h);
  const double fn0 = k.kn * s.overlap_m;
  ASSERT_NEAR(h.shear_force.norm(), fn0 * k.tan_mu, 1e-12 * fn0) << "shear not at its cap";
  ASSERT_NEAR(h.rolling_moment.norm(), fn0 * k.roll_cap_arm, 1e-12 * fn0 * k.roll_cap_arm)
      << "rolling moment not at its cap";
  auto spring_energy = [&](const ContactHistory& hh) {
    return 0.5 * hh.shear_force.squaredNorm() / k.ks + 0.5 * hh.rolling_moment.squaredNorm() / k.kr;
  };
  const double stored_before = spring_energy(h);
  // Unload the overlap to a quarter in 50 steps, nothing else moving.
  double dissipated = 0;
  for (int step = 1; step <= 50; ++step) {
    ContactKinematics rest = s.kinematics(Vec3::Zero(), Vec3::Zero());
    rest.overlap_m = s.overlap_m * (1.0 - 0.75 * step / 50.0);
    const ContactResult r = law.evaluate(k, rest, s.dt_s, h);
    ASSERT_TRUE(r.sliding && r.rolling_plastic) << "step " << step << ": both caps shrink";
    const double fn = k.kn * rest.overlap_m;
    ASSERT_NEAR(h.shear_force.norm(), fn * k.tan_mu, 1e-12 * fn) << "step " << step;
    ASSERT_NEAR(h.rolling_moment.norm(), fn * k.roll_cap_arm, 1e-12 * fn * k.roll_cap_arm);
    dissipated += r.dissipated_J;
  }
  const double released = stored_before - spring_energy(h);
  EXPECT_NEAR(dissipated, released, 1e-9 * released)
      << "springs released " << released << " J with no work done on them, booked as dissipated "
      << dissipated << " J";
}

TEST(ContactLawRolling, SpringThenCapThenElasticUnloading) {
  for (double overlap : {1e-5, 2e-5}) {
    for (double eta_r : {1.0, 0.3}) {
      SCOPED_TRACE("overlap " + std::to_string(overlap) + " m, eta_r " + std::to_string(eta_r));
      Material material;
      material.eta_r = eta_r;
      const ContactLaw law(material);
      ShearSetup s;
      s.overlap_m = overlap;
      s.dt_s = 1e-4;
      const PairStiffness k = law.pair(s.radius_m, s.radius_m);
      const double rbar = s.radius_m;
      ASSERT_NEAR(k.kr, material.beta_r * k.ks * rbar * rbar, 1e-15 * k.kr);
      const double fn = k.kn * s.overlap_m;
      const double cap = eta_r * rbar * fn;
      const double w = 10.0;  // imposed relative rolling speed [rad/s]
      const double dtheta = w * s.dt_s;
      const double roll_onset = cap / k.kr;
      const int load_steps = int(2.0 * roll_onset / dtheta);

      ContactHistory h;
      int elastic_steps = 0, plastic_steps = 0;
      double dissipated = 0;
      const ContactKinematics forward = s.kinematics(Vec3::Zero(), w * s.t);
      for (int step = 1; step <= load_steps; ++step) {
        const ContactResult r = law.evaluate(k, forward, s.dt_s, h);
        const Vec3 m = r.rolling_moment_on_b;
        ASSERT_LT((r.force_on_b - fn * s.n).norm(), 1e-12 * fn) << "rolling makes no shear force";
        const double theta = step * dtheta;
        dissipated += r.dissipated_J;
        if (k.kr * theta < cap * (1 - 1e-12)) {
          const Vec3 expected = -k.kr * theta * s.t;
          ASSERT_LT((m - expected).norm(), 1e-9 * expected.norm())
              << "step " << step
              << ": elastic moment expected -k_r theta = " << expected.transpose() << ", got "
              << m.transpose();
          ASSERT_FALSE(r.rolling_plastic);
          ASSERT_EQ(r.dissipated_J, 0.0);
          ++elastic_steps;
        } else if (k.kr * theta > cap * (1 + 1e-9)) {
          ASSERT_NEAR(m.norm(), cap, 1e-12 * cap)
              << "step " << step << ": moment expected at the cap eta_r rbar |F_n| = " << cap;
          ASSERT_LT((m + cap * s.t).norm(), 1e-9 * cap) << "the moment opposes the rolling";
          ASSERT_TRUE(r.rolling_plastic);
          const double expected_dissipation = cap * (theta - roll_onset);
          ASSERT_NEAR(dissipated, expected_dissipation, 1e-9 * expected_dissipation)
              << "rolling dissipation expected cap x plastic rotation";
          ++plastic_steps;
        }
      }
      ASSERT_GT(elastic_steps, 10);
      ASSERT_GT(plastic_steps, 10);
      const double stored = elastic_energy_J(k, s.overlap_m, h) - 0.5 * fn * s.overlap_m;
      EXPECT_NEAR(stored, 0.5 * cap * cap / k.kr, 1e-9 * stored) << "stored rolling energy";

      const ContactKinematics backward = s.kinematics(Vec3::Zero(), -w * s.t);
      const ContactResult first = law.evaluate(k, backward, s.dt_s, h);
      const Vec3 expected = (-cap + k.kr * dtheta) * s.t;
      EXPECT_LT((first.rolling_moment_on_b - expected).norm(), 1e-9 * cap)
          << "first reversed step: expected elastic unloading to " << expected.transpose()
          << ", got " << first.rolling_moment_on_b.transpose();
      EXPECT_FALSE(first.rolling_plastic);
      EXPECT_EQ(first.dissipated_J, 0.0);
    }
  }
}

TEST(ContactLawRolling, EtaZeroOrBetaZeroGiveNoMoment) {
  for (const char* which : {"eta_r", "beta_r"}) {
    SCOPED_TRACE(which);
    Material material;
    if (std::string(which) == "eta_r") {
      material.eta_r = 0;
    } else {
      material.beta_r = 0;
    }
    const ContactLaw law(material);
    ShearSetup s;
    const PairStiffness k = law.pair(s.radius_m, s.radius_m);
    ContactHistory h;
    const ContactKinematics kin = s.kinematics(0.01 * s.t, 50.0 * s.t.cross(s.n));
    double dissipated = 0;
    for (int step = 1; step <= 100; ++step) {
      const ContactResult r = law.evaluate(k, kin, s.dt_s, h);
      ASSERT_EQ(r.rolling_moment_on_b, Vec3::Zero()) << which << " = 0, step " << step;
      ASSERT_EQ(h.rolling_moment, Vec3::Zero()) << which << " = 0 keeps no rolling spring";
      dissipated += r.dissipated_J;
      // The shear spring is unaffected (elastic here: 100 steps of 1e-7 m is below the cap).
      const Vec3 expected = -k.ks * step * 0.01 * s.dt_s * s.t;
      ASSERT_LT((r.force_on_b - r.normal_force * s.n - expected).norm(), 1e-9 * expected.norm());
    }
    EXPECT_EQ(dissipated, 0.0) << "no rolling spring, nothing to dissipate";
    EXPECT_EQ(elastic_energy_J(k, s.overlap_m, h),
              0.5 * k.kn * s.overlap_m * s.overlap_m + 0.5 * h.shear_force.squaredNorm() / k.ks);
  }
}

// Stiffness combination for unequal radii, with numbers worked by hand:
// r_A = 1 mm, r_B = 0.5 mm -> rbar = 0.75 mm; K = 9.6e8 Pa on both sides;
// k_n = rbar K K/(K+K) = 0.75e-3 * 4.8e8 = 3.6e5 N/m; k_s = 0.04 k_n = 1.44e4 N/m;
// k_r = 0.12 * 1.44e4 * (0.75e-3)^2 = 9.72e-4 N m/rad; cap arm eta_r rbar.
TEST(ContactLawStiffness, UnequalRadiiByHand) {
  Material material;
  material.eta_r = 0.5;
  const ContactLaw law(material);
  const PairStiffness k = law.pair(1.0e-3, 0.5e-3);
  EXPECT_NEAR(k.kn, 3.6e5, 1e-12 * 3.6e5) << "k_n";
  EXPECT_NEAR(k.ks, 1.44e4, 1e-12 * 1.44e4) << "k_s = alpha k_n";
  EXPECT_NEAR(k.kr, 9.72e-4, 1e-12 * 9.72e-4) << "k_r = beta_r k_s rbar^2";
  EXPECT_NEAR(k.roll_cap_arm, 3.75e-4, 1e-15) << "cap arm eta_r rbar";
  EXPECT_NEAR(k.tan_mu, 0.57735026918962576, 1e-15) << "tan 30 deg";
  const PairStiffness swapped = law.pair(0.5e-3, 1.0e-3);
  EXPECT_EQ(k.kn, swapped.kn);
  EXPECT_EQ(k.kr, swapped.kr);

  // The paper's harmonic combination of two different materials: 2 mm * 1e9*3e9/(4e9) = 1.5e6.
  EXPECT_NEAR(combine_stiffness(2e-3, 1e9, 3e9), 1.5e6, 1e-9) << "r K_A K_B / (K_A + K_B)";
  EXPECT_NEAR(combine_stiffness(2e-3, 3e9, 1e9), 1.5e6, 1e-9) << "symmetric in A, B";

  // Sphere-wall: k_n = r K/2, own wall friction, no rolling.
  const PairStiffness w = law.wall(1.0e-3, 0.2);
  EXPECT_NEAR(w.kn, 4.8e5, 1e-9) << "wall k_n = r K/2";
  EXPECT_NEAR(w.ks, 0.04 * 4.8e5, 1e-9);
  EXPECT_EQ(w.tan_mu, 0.2);
  EXPECT_EQ(w.kr, 0.0);
  EXPECT_EQ(w.roll_cap_arm, 0.0);

  // set_friction_deg changes only the Coulomb coefficient.
  ContactLaw changed(material);
  changed.set_friction_deg(45.0);
  EXPECT_NEAR(changed.pair(1.0e-3, 0.5e-3).tan_mu, 1.0, 1e-15);
  EXPECT_EQ(changed.pair(1.0e-3, 0.5e-3).kn, k.kn);
}

// F_n = k_n delta n, linear in the overlap (the engine calls the law only for overlap > 0).
TEST(ContactLawNormal, ForceIsLinearInOverlapAlongTheNormal) {
  const ContactLaw law{Material{}};
  ShearSetup s;
  const PairStiffness k = law.pair(s.radius_m, s.radius_m);
  for (double overlap : {1e-7, 1e-6, 1e-5}) {
    ContactHistory h;
    ContactKinematics kin = s.kinematics(Vec3::Zero(), Vec3::Zero());
    kin.overlap_m = overlap;
    const ContactResult r = law.evaluate(k, kin, s.dt_s, h);
    const Vec3 expected = 4.8e5 * overlap * s.n;  // k_n = 1e-3 * 9.6e8 / 2
    EXPECT_LT((r.force_on_b - expected).norm(), 1e-12 * expected.norm())
        << "overlap " << overlap << ": expected " << expected.transpose() << " N, got "
        << r.force_on_b.transpose();
    EXPECT_EQ(h.normal, s.n) << "history records the normal";
  }
}

}  // namespace
}  // namespace dem
