#pragma once
// The bare kernel of the engine's step, for benchmarks: the law of the engine's base pass
// (ContactLaw::evaluate_base, rolling moment included, through the same batch code) on a FIXED
// list of contacts, each sphere's contributions summed in the engine's order and the spheres
// advanced as Simulation::step() advances them (leapfrog, Cundall damping). No neighbour search,
// no walls, no servo, no stability checks: what the engine's step costs beyond this kernel is
// its overhead.
//
// The kernel works on its own copy of the spheres; its contacts are the pairs of the simulation
// that touch when it is built, with their springs. A contact that opens later stays listed (and
// evaluated, contributing nothing), as a listed pair does in the engine.
#include <array>
#include <cstdint>
#include <vector>

#include "dem/simulation.hpp"

namespace dem {

class FixedContactKernel {
 public:
  // Throws std::invalid_argument if the law has extensions (the kernel runs the base law).
  explicit FixedContactKernel(const Simulation& sim);

  // One step at omp_get_max_threads() threads: contacts split evenly, then spheres.
  void step();
  void run(std::int64_t steps) {
    for (std::int64_t s = 0; s < steps; ++s) step();
  }

  std::size_t contacts() const { return a_.size(); }
  // The kernel's spheres; force and torque are the contacts' resultants of the last step.
  const Particles& particles() const { return particles_; }

 private:
  Particles particles_;
  ContactLaw law_;
  double dt_ = 0;
  double damping_ = 0;
  std::vector<std::int32_t> a_, b_;  // per contact, sorted by a then b
  std::vector<ContactHistory> history_;
  std::vector<std::int64_t> slot_begin_;                  // per sphere + 1: its slots
  std::vector<std::array<std::int32_t, 2>> slots_;        // per contact: the slots of a and b
  std::vector<ContactContribution> contributions_;        // 2 per contact
  std::vector<double> inv_mass_, inv_inertia_;
};

}  // namespace dem
