// Bad input and runaway states: the Simulation constructor rejects settings outside their ranges
// with a message naming the key; a non-finite state or an overlap beyond
// engine.max_overlap_ratio throws InstabilityError naming the step.
#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <stdexcept>
#include <string>

#include "dem/packing.hpp"
#include "dem/simulation.hpp"
#include "dem_test_support.hpp"

namespace dem {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// Two separated 1 mm spheres in a 1 cm box.
Particles two_apart() {
  return test::two_spheres(1e-3, Vec3(3e-3, 5e-3, 5e-3), 1e-3, Vec3(7e-3, 5e-3, 5e-3), 2650.0);
}

// Runs `f`, expects an exception of type E whose message contains `needle`.
template <class E>
void expect_throw_naming(const std::function<void()>& f, const std::string& needle,
                         const std::string& what) {
  try {
    f();
    ADD_FAILURE() << what << ": expected an exception naming '" << needle << "', none thrown";
  } catch (const std::exception& e) {
    EXPECT_NE(dynamic_cast<const E*>(&e), nullptr)
        << what << ": wrong exception type, message: " << e.what();
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos)
        << what << ": message should name '" << needle << "', got: " << e.what();
  }
}

void construct(const EngineSettings& s) {
  Simulation sim(two_apart(), cubic_box(0.01), Material{}, s);
}

TEST(BadInput, DampingOutsideZeroOne) {
  test::ThreadCount one_thread(1);
  for (double damping : {-0.1, 1.0, 1.5, kNaN}) {
    EngineSettings s;
    s.damping = damping;
    expect_throw_naming<std::invalid_argument>([&] { construct(s); }, "engine.damping",
                                               "damping " + std::to_string(damping));
  }
  for (double damping : {0.0, 0.7, 0.999}) {
    EngineSettings s;
    s.damping = damping;
    EXPECT_NO_THROW(construct(s)) << "damping " << damping << " is valid";
  }
  Simulation sim(two_apart(), cubic_box(0.01), Material{}, EngineSettings{});
  expect_throw_naming<std::invalid_argument>([&] { sim.set_damping(1.0); }, "engine.damping",
                                             "set_damping(1)");
  EXPECT_EQ(sim.settings().damping, EngineSettings{}.damping) << "a rejected value is not kept";
}

TEST(BadInput, TimeStepSafetyAndSkin) {
  test::ThreadCount one_thread(1);
  for (double safety : {0.0, -0.3, 1.01, kNaN}) {
    EngineSettings s;
    s.time_step_safety = safety;
    expect_throw_naming<std::invalid_argument>([&] { construct(s); }, "engine.time_step_safety",
                                               "safety " + std::to_string(safety));
  }
  for (double skin : {0.0, -0.1, 2.5, kNaN}) {
    EngineSettings s;
    s.skin_factor = skin;
    expect_throw_naming<std::invalid_argument>([&] { construct(s); }, "engine.skin_factor",
                                               "skin " + std::to_string(skin));
  }
}

TEST(BadInput, TimeStepAboveTheCriticalStep) {
  test::ThreadCount one_thread(1);
  const Simulation reference(two_apart(), cubic_box(0.01), Material{}, EngineSettings{});
  const double critical = reference.critical_time_step_s();
  // Hand check of the critical step for 1 mm spheres: sqrt(m / k_n), k_n = 1e-3 * 9.6e8 / 2.
  const double m = test::sphere_mass(1e-3, 2650.0);
  EXPECT_NEAR(critical, std::sqrt(m / 4.8e5), 1e-12 * critical);
  EXPECT_NEAR(reference.time_step_s(), 0.3 * critical, 1e-15) << "default: safety 0.3";

  EngineSettings ok;
  ok.time_step_s = critical;
  EXPECT_EQ(Simulation(two_apart(), cubic_box(0.01), Material{}, ok).time_step_s(), critical)
      << "an explicit step at the critical value is accepted as is";

  EngineSettings too_big;
  too_big.time_step_s = 1.01 * critical;
  expect_throw_naming<std::exception>([&] { construct(too_big); }, "engine.time_step_s",
                                      "time step 1.01 x critical");
  for (double dt : {-1e-7, kNaN, std::numeric_limits<double>::infinity()}) {
    EngineSettings bad;
    bad.time_step_s = dt;
    expect_throw_naming<std::exception>([&] { construct(bad); }, "engine.time_step_s",
                                        "time step " + std::to_string(dt));
  }
}

TEST(BadInput, MaxOverlapRatio) {
  test::ThreadCount one_thread(1);
  for (double ratio : {0.0, -0.1, kNaN}) {
    EngineSettings s;
    s.max_overlap_ratio = ratio;
    expect_throw_naming<std::invalid_argument>([&] { construct(s); }, "engine.max_overlap_ratio",
                                               "max_overlap_ratio " + std::to_string(ratio));
  }
}

TEST(BadInput, EmptySampleAndServoWithoutSpeed) {
  test::ThreadCount one_thread(1);
  EXPECT_THROW(Simulation(Particles{}, cubic_box(0.01), Material{}, EngineSettings{}),
               std::invalid_argument);
  WallBox box = cubic_box(0.01);
  box.high(2).control = WallControl::servo;
  box.high(2).target_stress_Pa = 1e5;
  Simulation sim(two_apart(), box, Material{}, EngineSettings{});
  expect_throw_naming<std::invalid_argument>([&] { sim.step(); }, "speed",
                                             "servo with max_speed_m_s = 0");
}

// A velocity set to NaN (or infinity) by hand must be caught at the next step.
TEST(Instability, NonFiniteStateThrowsNamingTheStep) {
  test::ThreadCount one_thread(1);
  for (double bad : {kNaN, std::numeric_limits<double>::infinity()}) {
    for (int which : {0, 1}) {
      SCOPED_TRACE("value " + std::to_string(bad) + " on particle " + std::to_string(which));
      Simulation sim(two_apart(), cubic_box(0.01), Material{}, EngineSettings{});
      sim.run(10);
      sim.particles().velocity[which].y() = bad;
      expect_throw_naming<InstabilityError>([&] { sim.step(); }, "step 10", "non-finite velocity");
    }
  }
}

TEST(Instability, NonFiniteStateInAManyParticleRunThrows) {
  for (int threads : {1, 2}) {
    SCOPED_TRACE("threads " + std::to_string(threads));
    test::ThreadCount scope(threads);
    test::SampleSpec spec;
    spec.particles = 100;
    Simulation sim = test::servo_sample(spec, Material{});
    sim.run(20);
    sim.particles().angular_velocity[37].x() = kNaN;
    expect_throw_naming<InstabilityError>([&] { sim.run(3); }, "step 20", "NaN spin");
  }
}

TEST(Instability, OverlapBeyondTheBoundThrows) {
  test::ThreadCount one_thread(1);
  const double r = 1e-3;
  auto pair_with_overlap = [&](double ratio) {
    return test::two_spheres(r, Vec3(4e-3, 5e-3, 5e-3), r, Vec3(4e-3 + (2 - ratio) * r, 5e-3, 5e-3),
                             2650.0);
  };
  for (const char* ratio : {"0.2", "0.5"}) {
    SCOPED_TRACE(std::string("overlap ratio ") + ratio);
    Simulation sim(pair_with_overlap(std::stod(ratio)), cubic_box(0.01), Material{},
                   EngineSettings{});
    try {
      sim.step();
      ADD_FAILURE() << "an overlap of " << ratio << " r must throw InstabilityError";
    } catch (const InstabilityError& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find("step 0"), std::string::npos) << "message should name the step: " << m;
      EXPECT_NE(m.find(std::string("reached ") + ratio), std::string::npos)
          << "message should give the overlap ratio reached: " << m;
      EXPECT_NE(m.find("max_overlap_ratio"), std::string::npos)
          << "message should name the bound's key: " << m;
    }
  }
  // Just inside the bound: no throw.
  Simulation ok(pair_with_overlap(0.09), cubic_box(0.01), Material{}, EngineSettings{});
  EXPECT_NO_THROW(ok.step()) << "overlap 0.09 r is within engine.max_overlap_ratio = 0.1";
}

}  // namespace
}  // namespace dem
