#pragma once
// The engine state (spheres, contact lists, walls) and the time step that advances it.
//
// Integrator: leapfrog (second order; velocities live at half steps), with Cundall's local
// non-viscous damping F_k <- F_k (1 - lambda sign(F_k v_k)) per component.
// Time step: dt = safety * sqrt(m_min / k_max), k_max the stiffest translational or rotational
// spring a sphere can see (see critical_time_step()). A stiffness that grows with the overlap
// takes k_max at the overlaps present, not at the bound (adaptive step, dem/README.md).
#include <array>
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "dem/contact_law.hpp"
#include "dem/neighbour.hpp"
#include "dem/particles.hpp"
#include "dem/walls.hpp"

// The contact loop is flattened (every call in it inlined): without it the law and the gathers
// stay calls and the loop runs at half speed. Sanitizer builds (DEMCAL_NO_FLATTEN, set for the
// engine's sources by DEMCAL_SANITIZE) leave it out: GCC instrumenting the flattened loop ran for over 25 minutes.
#if defined(DEMCAL_NO_FLATTEN)
#define DEMCAL_FLATTEN
#else
#define DEMCAL_FLATTEN [[gnu::flatten]]
#endif

namespace dem {

struct EngineSettings {
  double damping = 0.2;            // Cundall local damping lambda, in [0, 1)
  double time_step_safety = 0.3;   // dt = safety * sqrt(m_min/k_max), in (0, 1]
  double time_step_s = 0;          // > 0: use this step (must not exceed the critical one)
  double skin_factor = 0.15;       // Verlet skin as a fraction of the smallest radius, > 0
  double max_overlap_ratio = 0.1;  // overlap / smaller radius beyond which the run is unstable
};

// Thrown when the state goes non-physical (non-finite values, runaway overlap).
struct InstabilityError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

// What one contact adds to one of its spheres. The force pass writes one per sphere of each
// listed contact; the integration sums each sphere's in a fixed order (its pairs as `a`, then its
// pairs as `b`, then its walls), so the result does not depend on the thread count and needs no
// atomics. One cache line, moved as two packs of four doubles.
struct alignas(64) ContactContribution {
  std::array<double, 8> value{};  // force [N] x y z, dissipated [J], torque [N m] x y z, 0
  Vec3 force() const { return {value[0], value[1], value[2]}; }
  double dissipated_J() const { return value[3]; }
  Vec3 torque() const { return {value[4], value[5], value[6]}; }
};

// Where the time of step() goes [s], for benchmarks.
struct StepTimings {
  double lists_s = 0;
  double contacts_and_motion_s = 0;  // contact forces and integration: one fused pass
  double walls_s = 0;
};

// How a step's pass over the spheres is shared among threads, and where each contact's
// contributions are kept until its spheres are integrated.
//
// The pass goes through blocks of spheres in index order: it evaluates the pairs (a, b) with a in
// the block, then integrates the block's spheres at once, while their contributions are still in
// cache (every pair that reaches sphere i has a <= i, so i is complete by then, and no later pair
// reads it). A thread owns the spheres [begin[t], begin[t+1]) and their pairs; the first of them,
// up to shared_end[t], are also reached by earlier threads' pairs and are integrated after a
// barrier. Their contributions stay in a region of their own; every other sphere's go to its
// thread's ring, reused from block to block, large enough for the contributions that are written
// and not yet read. The arithmetic and its order are those of a pass without blocks, so results
// do not change with the block size or the thread count.
//
// Slots: sphere i's contributions are global slots [S_i, S_{i+1}), S_i = first[i] + b_first[i]
// (its pairs as a, then as b); slot s of a sphere of thread t is kept at offset[t] + (s & mask[t])
// of the ring, or at shared_offset[t] + s if the sphere is shared.
struct SpherePassPlan {
  // 256: at 100 000 spheres 9 % faster than 64, the same at 1000 (median of 5 runs each).
  static constexpr std::int64_t kBlockSpheres = 256;
  int threads = 0;
  std::vector<std::int64_t> begin;          // size threads + 1
  std::vector<std::int64_t> shared_end;     // per thread, in [begin[t], begin[t+1]]
  std::vector<std::int64_t> ring_offset;    // per thread
  std::vector<std::int64_t> ring_mask;      // per thread: ring size - 1 (a power of two)
  std::vector<std::int64_t> shared_offset;  // per thread
  std::int64_t records = 0;                 // contribution records in all
  std::vector<std::array<std::int32_t, 2>> pair_slots;  // per pair, the records of a and b
};

// The plan for `threads` threads over this pair list: pairs shared evenly by count.
SpherePassPlan plan_sphere_pass(const PairList& pairs, int threads);

// Bytes the engine's arrays hold (their capacity: what is allocated, not what is in use), for
// benchmarks. Not counted: the list build's per-thread buffers (about 4 bytes per pair).
struct EngineMemory {
  std::size_t particles_bytes = 0;      // particle arrays and per-particle caches
  std::size_t pair_lists_bytes = 0;     // pair list with its springs, and the spare list
  std::size_t wall_list_bytes = 0;      // sphere-wall entries with their springs
  std::size_t contributions_bytes = 0;  // per-contact results gathered per particle
  std::size_t cell_grid_bytes = 0;      // linked cells of a list build (transient)
  std::size_t total_bytes() const {
    return particles_bytes + pair_lists_bytes + wall_list_bytes + contributions_bytes +
           cell_grid_bytes;
  }
};

class Simulation {
 public:
  Simulation(Particles particles, WallBox walls, const Material& material,
             EngineSettings settings = {});

  void step();
  void run(std::int64_t steps) {
    for (std::int64_t s = 0; s < steps; ++s) step();
  }

  double time_step_s() const { return dt_; }
  // The critical step with every spring at its stiffness at the overlap bound.
  double critical_time_step_s() const { return critical_time_step_s(settings_.max_overlap_ratio); }
  // The same with the springs' stiffness taken at `overlap_ratio` (overlap / smaller radius).
  double critical_time_step_s(double overlap_ratio) const;
  // Overlap ratio whose stiffness sets the step: the bound, or for the adaptive step the
  // headroom over the largest overlap present. Saved in checkpoints (restore()).
  double time_step_overlap_ratio() const { return step_overlap_ratio_; }
  bool adaptive_time_step() const { return adaptive_step_; }
  // Overlaps re-measured every this many steps; the step grows back when they shrink.
  static constexpr std::int64_t kAdaptEverySteps = 100;
  // The step's stiffness is taken at this many times the largest overlap measured.
  static constexpr double kOverlapHeadroom = 2.0;
  std::int64_t steps_done() const { return steps_; }
  double time_s() const { return time_s_; }

  const Particles& particles() const { return particles_; }
  Particles& particles() { return particles_; }
  const WallBox& walls() const { return walls_; }
  WallBox& walls() { return walls_; }
  const ContactLaw& law() const { return law_; }
  const EngineSettings& settings() const { return settings_; }
  const PairList& pairs() const { return pairs_; }
  const WallContactList& wall_contacts() const { return wall_list_; }
  PairList& pairs() { return pairs_; }
  WallContactList& wall_contacts() { return wall_list_; }

  // Changes the inter-particle friction (sample preparation -> test). Existing shear springs
  // are capped at the next step.
  void set_friction_deg(double mu_deg) { law_.set_friction_deg(mu_deg); }
  // Friction of the two walls normal to axis 2 (platen_friction; the preparation runs without).
  void set_platen_friction(const PlatenFriction& p) { law_.set_platen_friction(p); }
  // contact_cohesion: cements every pair touching now (the others lose any bond); returns the
  // number of bonds. A bonded pair must stay in the pair list: it is, as long as its opening is
  // below the Verlet skin, far beyond what the bond strengths allow for realistic values.
  std::int64_t bond_current_contacts();
  void set_damping(double lambda);
  // Work done on the sample by moving walls since the start [J].
  double wall_work_J() const { return wall_work_J_; }
  // Forces the neighbour lists to be rebuilt at the next step (after moving particles by hand).
  void invalidate_lists() { need_rebuild_ = true; }
  std::int64_t list_builds() const { return builds_; }
  const StepTimings& timings() const { return timings_; }
  EngineMemory memory() const;
  // Renumbers the spheres in cell order of their current positions (dem::spatial_order), with
  // every spring kept: spheres near in space are then near in memory, which the contact pass
  // needs once the packing has moved far from the order it was generated in (a compaction). Ids
  // (Particles::id) go with the spheres. Results change at round-off only (sums in a new order).
  void sort_spatially();
  // The same from kSortFromParticles spheres on, where it pays; smaller samples are left as they
  // are. Returns whether it renumbered.
  bool sort_spatially_if_large();
  // Below this many spheres the engine's arrays sit in the caches in any order, and a sort would
  // only change the trajectory at round-off (dem/README.md, cost against size).
  static constexpr std::size_t kSortFromParticles = 20'000;
  // Restores contact springs saved from an earlier state (pairs sorted by a, then b), the clock
  // and the adaptive step (its overlap ratio, <= 0 for the bound's, and the last step taken,
  // <= 0 for the step's own); pairs no longer within reach are dropped.
  void restore(const PairList& pairs, const WallContactList& walls, std::int64_t steps,
               double time_s, double step_overlap_ratio = 0, double last_step_s = 0);
  // The step the last step() took [s] (the next kick is over its mean with the next one).
  double last_step_s() const { return last_step_s_; }

 private:
  void rebuild_lists();
  // Contact forces and integration, in one pass (SpherePassPlan). Returns the largest overlap
  // ratio if one outgrew the adaptive step's headroom (within the bound), else 0.
  double advance_spheres();
  // Flattened (everything inlined into the SIMD loops); the attribute must be on the declaration
  // to reach the template's instantiations.
  template <bool Extended> DEMCAL_FLATTEN double advance_spheres_of();
  void update_walls();
  void check_time_step() const;
  // Largest overlap / smaller radius among the listed pairs and wall entries, at the positions
  // x - back_s v (back_s = dt: where the last force evaluation saw them; 0: now).
  double largest_overlap_ratio(double back_s = 0) const;
  // Sets the adaptive step from the stiffness at `overlap_ratio` (kept within
  // [min(xi, bound), bound], xi the law's reference overlap, where the stiffness is k_n0).
  void set_step_overlap_ratio(double overlap_ratio);

  Particles particles_;
  WallBox walls_;
  ContactLaw law_;
  EngineSettings settings_;
  double dt_ = 0;
  double last_step_s_ = 0;           // the step the last step() took (the leapfrog's kick)
  bool adaptive_step_ = false;       // automatic step and a stiffness that grows with overlap
  double step_overlap_ratio_ = 0;    // see time_step_overlap_ratio()
  double skin_m_ = 0;
  std::int64_t steps_ = 0;
  double time_s_ = 0;
  double wall_work_J_ = 0;

  PairList pairs_;
  PairList spare_pairs_;  // the previous list, whose memory the next build reuses
  WallContactList wall_list_;
  SpherePassPlan plan_;  // for the current lists and thread count
  std::vector<ContactContribution> contributions_;  // plan_.records, rings and shared region
  std::vector<ContactContribution> wall_contributions_;  // per wall entry, to its sphere
  std::vector<double> wall_entry_kn_;  // per wall entry, k_n if in contact, else 0
  std::vector<Vec3> position_at_build_;
  std::vector<double> inv_mass_, inv_inertia_;  // refreshed at every list build
  std::array<double, 6> wall_position_at_build_{};
  bool need_rebuild_ = true;
  std::int64_t builds_ = 0;
  StepTimings timings_;
  double max_move_since_build_m_ = 0;
};

// Measurements: free functions of the state.
double kinetic_energy_J(const Simulation& sim);
double elastic_energy_J(const Simulation& sim);
double dissipated_energy_J(const Simulation& sim);
double solid_volume_m3(const Particles& p);
double porosity(const Simulation& sim);
// Porosity of the box shrunk by `margin_m` on every side, with the part of each sphere inside it
// (sphere_in_box_m3): the packing away from the walls, which order the first layers.
double core_porosity(const Simulation& sim, double margin_m);
// Porosity of successive shells `shell_m` thick, from the walls inwards, the last the central
// box left (two to four shells wide): a density gradient shows as a trend.
std::vector<double> porosity_by_depth(const Simulation& sim, double shell_m);
// Mean number of sphere-sphere contacts per sphere, 2 N_c / N.
double coordination_number(const Simulation& sim);
// Force-weighted mean overlap over sphere-sphere contacts, sum(F_n delta / r) / sum(F_n), with r
// the pair's mean radius: the overlap ratio that carries the load (0 with no contact).
double loaded_overlap_ratio(const Simulation& sim);
std::int64_t contact_count(const Simulation& sim);
// Mean |resultant force| over mean |contact force|; small in equilibrium.
double unbalanced_force_ratio(const Simulation& sim);
// Love-Weber average stress over the box, (1/V) sum_c f_c (x) l_c, compression positive [Pa].
Eigen::Matrix3d love_weber_stress_Pa(const Simulation& sim);

// Kinematics of a sphere pair as the engine measures it (shared with the diagnostics).
struct PairGeometry {
  Vec3 normal;
  double distance_m;
  double overlap_m;
};
inline PairGeometry pair_geometry(const Particles& p, std::int32_t a, std::int32_t b) {
  const Vec3 d = p.position[b] - p.position[a];
  const double dist = d.norm();
  return {d / dist, dist, p.radius[a] + p.radius[b] - dist};
}

}  // namespace dem
