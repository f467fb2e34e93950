#include "dem/simulation.hpp"

#include <algorithm>
#include <array>
#include <bit>
#include <chrono>
#include <cmath>
#include <limits>
#include <omp.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif
#include <sstream>
#include <stdexcept>
#include <vector>

#include "dem/contact_batch.hpp"
#include "dem/sphere_box.hpp"

namespace dem {
using namespace detail;
namespace {

std::string describe(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

template <class T> std::size_t capacity_bytes(const std::vector<T>& v) {
  return v.capacity() * sizeof(T);
}

std::size_t capacity_bytes(const Particles& p) {
  return capacity_bytes(p.position) + capacity_bytes(p.velocity) +
         capacity_bytes(p.angular_velocity) + capacity_bytes(p.force) + capacity_bytes(p.torque) +
         capacity_bytes(p.rotation) + capacity_bytes(p.radius) + capacity_bytes(p.mass) +
         capacity_bytes(p.inertia) + capacity_bytes(p.dissipated_J) + capacity_bytes(p.id);
}

std::size_t capacity_bytes(const PairList& l) {
  return capacity_bytes(l.first) + capacity_bytes(l.a) + capacity_bytes(l.b) +
         capacity_bytes(l.history) + capacity_bytes(l.b_first) + capacity_bytes(l.b_pairs);
}

std::size_t capacity_bytes(const WallContactList& l) {
  return capacity_bytes(l.first) + capacity_bytes(l.particle) + capacity_bytes(l.wall) +
         capacity_bytes(l.history);
}

// A listed pair carries force when its spheres overlap, or when a bond holds them in tension.
bool carries_force(const PairGeometry& g, const ContactHistory& h) {
  return g.overlap_m > 0 || h.bond != 0;
}

}  // namespace

SpherePassPlan plan_sphere_pass(const PairList& pairs, int threads) {
  if (threads < 1) throw std::invalid_argument("plan_sphere_pass: threads must be >= 1");
  SpherePassPlan plan;
  plan.threads = threads;
  const std::int64_t n = std::int64_t(pairs.first.size()) - 1, n_pairs = std::int64_t(pairs.size());
  const std::vector<std::int32_t>& first = pairs.first;
  // reach[i]: the highest sphere a pair with a < i reaches (-1: none). Pairs of a sphere are
  // sorted by b, so its last pair reaches furthest.
  std::vector<std::int64_t> reach(n + 1, -1);
  for (std::int64_t i = 0; i < n; ++i)
    reach[i + 1] = std::max(reach[i], first[i + 1] > first[i] ? std::int64_t(pairs.b[first[i + 1] - 1])
                                                             : std::int64_t(-1));
  // Threads split the pairs evenly; a thread's spheres are those whose pairs it evaluates.
  plan.begin.resize(threads + 1);
  for (int t = 0; t <= threads; ++t) {
    const std::int64_t target = n_pairs * t / threads;
    plan.begin[t] = t == threads ? n
                                 : std::lower_bound(first.begin(), first.end() - 1, target) - first.begin();
  }
  plan.shared_end.resize(threads);
  plan.ring_offset.resize(threads);
  plan.ring_mask.resize(threads);
  plan.shared_offset.resize(threads);
  std::int64_t records = 0;
  for (int t = 0; t < threads; ++t) {
    const std::int64_t lo = plan.begin[t], hi = plan.begin[t + 1];
    plan.shared_end[t] = std::clamp(reach[lo] + 1, lo, hi);
    plan.shared_offset[t] = records - pairs.slot_begin(lo);
    records += pairs.slot_begin(plan.shared_end[t]) - pairs.slot_begin(lo);
  }
  for (int t = 0; t < threads; ++t) {
    // The ring holds what a block writes before the pass has read it: the contributions of the
    // unshared spheres from the block's first to the furthest a pair of the block reaches.
    const std::int64_t hi = plan.begin[t + 1];
    std::int64_t span = 1;
    for (std::int64_t s0 = plan.begin[t]; s0 < hi; s0 += SpherePassPlan::kBlockSpheres) {
      const std::int64_t s1 = std::min(hi, s0 + SpherePassPlan::kBlockSpheres);
      const std::int64_t live_lo = std::max(s0, plan.shared_end[t]);
      const std::int64_t live_hi = std::min(std::max(reach[s1], s1 - 1), hi - 1);
      if (live_hi >= live_lo)
        span = std::max(span, pairs.slot_begin(live_hi + 1) - pairs.slot_begin(live_lo));
    }
    std::int64_t size = 1;
    while (size < span) size *= 2;
    plan.ring_offset[t] = records;
    plan.ring_mask[t] = size - 1;
    records += size;
  }
  plan.records = records;
  if (records > std::numeric_limits<std::int32_t>::max())
    throw std::length_error("sphere pass: " + std::to_string(records) +
                            " contribution records do not fit 32-bit indices");
  // Each pair's two records, by its spheres' thread and kind.
  plan.pair_slots.resize(n_pairs);
  auto record = [&](int t, std::int64_t i, std::int64_t s) {
    return std::int32_t(i < plan.shared_end[t] ? plan.shared_offset[t] + s
                                               : plan.ring_offset[t] + (s & plan.ring_mask[t]));
  };
  for (int t = 0; t < threads; ++t)
    for (std::int64_t i = plan.begin[t]; i < plan.begin[t + 1]; ++i) {
      const std::int64_t as_a = pairs.slot_begin(i), as_b = as_a + (first[i + 1] - first[i]);
      for (std::int32_t q = first[i]; q < first[i + 1]; ++q)
        plan.pair_slots[q][0] = record(t, i, as_a + (q - first[i]));
      for (std::int32_t k = pairs.b_first[i]; k < pairs.b_first[i + 1]; ++k)
        plan.pair_slots[pairs.b_pairs[k]][1] = record(t, i, as_b + (k - pairs.b_first[i]));
    }
  return plan;
}

Simulation::Simulation(Particles particles, WallBox walls, const Material& material,
                       EngineSettings settings)
    : particles_(std::move(particles)),
      walls_(walls),
      law_(material),
      settings_(settings) {
  if (!(settings_.damping >= 0 && settings_.damping < 1))
    throw std::invalid_argument("engine.damping = " + describe(settings_.damping) +
                                " is outside [0, 1)");
  if (!(settings_.time_step_safety > 0 && settings_.time_step_safety <= 1))
    throw std::invalid_argument("engine.time_step_safety = " +
                                describe(settings_.time_step_safety) + " is outside (0, 1]");
  if (!(settings_.skin_factor > 0 && settings_.skin_factor <= 2))
    throw std::invalid_argument("engine.skin_factor = " + describe(settings_.skin_factor) +
                                " is outside (0, 2]");
  if (!(settings_.time_step_s >= 0) || !std::isfinite(settings_.time_step_s))
    throw std::invalid_argument("engine.time_step_s = " + describe(settings_.time_step_s) +
                                " must be >= 0 (0: automatic) and finite");
  if (!(settings_.max_overlap_ratio > 0))
    throw std::invalid_argument("engine.max_overlap_ratio = " +
                                describe(settings_.max_overlap_ratio) + " must be > 0");
  if (particles_.size() == 0) throw std::invalid_argument("simulation has no particles");
  double r_min = 1e300;
  for (double r : particles_.radius) r_min = std::min(r_min, r);
  skin_m_ = settings_.skin_factor * r_min;
  const double critical = critical_time_step_s();
  dt_ = settings_.time_step_s > 0 ? settings_.time_step_s : settings_.time_step_safety * critical;
  check_time_step();
  last_step_s_ = dt_;
  // Until the first step measures the overlaps, the step is the bound's (the safe one).
  step_overlap_ratio_ = settings_.max_overlap_ratio;
  adaptive_step_ = settings_.time_step_s == 0 && law_.max_stiffness_scale(step_overlap_ratio_) > 1;
}

double Simulation::critical_time_step_s(double overlap_ratio) const {
  // The stiffest spring acts on the lightest sphere: k_n of the two largest spheres, or the
  // shear/rolling springs through the sphere's rotational inertia (I = 2/5 m r^2, so a shear
  // spring acting at the surface is 2.5 times stiffer in rotation than in translation).
  const double r_max = particles_.max_radius_m();
  const double m_min = *std::min_element(particles_.mass.begin(), particles_.mass.end());
  PairStiffness k = law_.pair(r_max, r_max);
  // With a stiffness growing with the overlap, the stiffest it gets up to that overlap.
  const double scale = law_.max_stiffness_scale(overlap_ratio);
  k.kn *= scale;
  k.ks *= scale;
  k.kr *= scale;
  k.kt *= scale;
  double k_rot = 2.5 * (k.ks + k.kr / (r_max * r_max));
  if (law_.extensions().twisting_resistance.enabled) k_rot += 2.5 * k.kt / (r_max * r_max);
  const double k_max = std::max({k.kn, k.ks + k_rot, k_rot});
  return std::sqrt(m_min / k_max);
}

void Simulation::check_time_step() const {
  const double critical = critical_time_step_s();
  if (!(dt_ > 0) || !std::isfinite(dt_) || dt_ > critical)
    throw InstabilityError("engine.time_step_s: time step " + describe(dt_) +
                           " s is unstable: it must be in (0, " +
                           describe(critical) + "] s, the critical step sqrt(m_min/k_max)");
}

double Simulation::largest_overlap_ratio(double back_s) const {
  const std::vector<Vec3>& x = particles_.position;
  const std::vector<Vec3>& v = particles_.velocity;
  const std::vector<double>& r = particles_.radius;
  double ratio = 0;
  for (std::size_t q = 0; q < pairs_.size(); ++q) {
    const std::int32_t a = pairs_.a[q], b = pairs_.b[q];
    const Vec3 xa = x[a] - back_s * v[a], xb = x[b] - back_s * v[b];
    ratio = std::max(ratio, (r[a] + r[b] - (xb - xa).norm()) / std::min(r[a], r[b]));
  }
  for (std::size_t e = 0; e < wall_list_.size(); ++e) {
    const Wall& wall = walls_.walls[wall_list_.wall[e]];
    const std::int32_t i = wall_list_.particle[e];
    const double gap = wall.inward_sign() * (x[i][wall.axis] - back_s * v[i][wall.axis] - wall.position_m);
    ratio = std::max(ratio, (r[i] - gap) / r[i]);
  }
  return ratio;
}

void Simulation::set_step_overlap_ratio(double overlap_ratio) {
  const double bound = settings_.max_overlap_ratio;
  const double xi = law_.material().extensions.pressure_dependent_stiffness.reference_overlap_ratio;
  step_overlap_ratio_ = std::clamp(overlap_ratio, std::min(xi, bound), bound);
  dt_ = settings_.time_step_safety * critical_time_step_s(step_overlap_ratio_);
}

void Simulation::set_damping(double lambda) {
  if (!(lambda >= 0 && lambda < 1))
    throw std::invalid_argument("engine.damping = " + describe(lambda) + " is outside [0, 1)");
  settings_.damping = lambda;
}

void Simulation::rebuild_lists() {
  build_pair_list(particles_, skin_m_, pairs_, spare_pairs_);
  std::swap(pairs_, spare_pairs_);
  wall_list_ = build_wall_list(particles_, walls_, skin_m_, wall_list_);
  plan_ = {};  // planned at the next step, for its thread count
  wall_contributions_.resize(wall_list_.size());
  wall_entry_kn_.resize(wall_list_.size());
  position_at_build_ = particles_.position;
  inv_mass_.resize(particles_.size());
  inv_inertia_.resize(particles_.size());
  for (std::size_t i = 0; i < particles_.size(); ++i) {
    inv_mass_[i] = 1.0 / particles_.mass[i];
    inv_inertia_[i] = 1.0 / particles_.inertia[i];
  }
  for (int w = 0; w < 6; ++w) wall_position_at_build_[w] = walls_.walls[w].position_m;
  need_rebuild_ = false;
  ++builds_;
}

EngineMemory Simulation::memory() const {
  EngineMemory m;
  m.particles_bytes = capacity_bytes(particles_) + capacity_bytes(position_at_build_) +
                      capacity_bytes(inv_mass_) + capacity_bytes(inv_inertia_);
  m.pair_lists_bytes = capacity_bytes(pairs_) + capacity_bytes(spare_pairs_);
  m.wall_list_bytes = capacity_bytes(wall_list_) + capacity_bytes(wall_entry_kn_);
  m.contributions_bytes = capacity_bytes(contributions_) + capacity_bytes(plan_.pair_slots) +
                          capacity_bytes(wall_contributions_);
  m.cell_grid_bytes = cell_grid_bytes(particles_, skin_m_);
  return m;
}

std::int64_t Simulation::bond_current_contacts() {
  if (!law_.extensions().contact_cohesion.enabled)
    throw std::logic_error("bond_current_contacts: contact_cohesion is not enabled");
  if (need_rebuild_) rebuild_lists();
  std::int64_t bonds = 0;
  for (std::size_t q = 0; q < pairs_.size(); ++q) {
    const bool touching = pair_geometry(particles_, pairs_.a[q], pairs_.b[q]).overlap_m > 0;
    pairs_.history[q].bond = touching ? 1.0 : 0.0;
    bonds += touching;
  }
  return bonds;
}

bool Simulation::sort_spatially_if_large() {
  if (particles_.size() < kSortFromParticles) return false;
  sort_spatially();
  return true;
}

void Simulation::sort_spatially() {
  const std::size_t n = particles_.size();
  const std::vector<std::size_t> order = spatial_order(particles_, 2 * particles_.max_radius_m());
  std::vector<std::int32_t> renumbered(n);
  for (std::size_t k = 0; k < n; ++k) renumbered[order[k]] = std::int32_t(k);
  particles_.permute(order);

  // The springs under the new numbers, as restore() takes them: sorted by a, then b. A pair whose
  // spheres swap roles (a > b now) turns its springs' sign: they are kept as acting on b, along
  // the normal from a to b; the twist moment, a scalar about that normal, keeps its sign.
  struct Entry {
    std::int32_t a, b;
    ContactHistory h;
  };
  std::vector<Entry> entries(pairs_.size());
  for (std::size_t q = 0; q < pairs_.size(); ++q) {
    Entry e{renumbered[pairs_.a[q]], renumbered[pairs_.b[q]], pairs_.history[q]};
    if (e.a > e.b) {
      std::swap(e.a, e.b);
      e.h.shear_force = -e.h.shear_force;
      e.h.rolling_moment = -e.h.rolling_moment;
      e.h.normal = -e.h.normal;
    }
    entries[q] = e;
  }
  std::sort(entries.begin(), entries.end(),
            [](const Entry& x, const Entry& y) { return x.a != y.a ? x.a < y.a : x.b < y.b; });
  PairList pairs;
  pairs.first.assign(n + 1, 0);
  pairs.a.reserve(entries.size());
  pairs.b.reserve(entries.size());
  pairs.history.reserve(entries.size());
  for (const Entry& e : entries) {
    ++pairs.first[e.a + 1];
    pairs.a.push_back(e.a);
    pairs.b.push_back(e.b);
    pairs.history.push_back(e.h);
  }
  for (std::size_t i = 0; i < n; ++i) pairs.first[i + 1] += pairs.first[i];

  WallContactList walls;
  walls.first.assign(n + 1, 0);
  const bool listed = wall_list_.first.size() == n + 1;  // not before the first step
  for (std::size_t k = 0; k < n && listed; ++k) {
    const std::size_t old = order[k];
    for (std::int32_t e = wall_list_.first[old]; e < wall_list_.first[old + 1]; ++e) {
      walls.particle.push_back(std::int32_t(k));
      walls.wall.push_back(wall_list_.wall[e]);
      walls.history.push_back(wall_list_.history[e]);
    }
    walls.first[k + 1] = std::int32_t(walls.particle.size());
  }
  entries = {};
  pairs_ = std::move(pairs);  // as restore(), without its copy
  wall_list_ = std::move(walls);
  rebuild_lists();
}

void Simulation::restore(const PairList& pairs, const WallContactList& walls, std::int64_t steps,
                         double time_s, double step_overlap_ratio, double last_step_s) {
  pairs_ = pairs;
  wall_list_ = walls;
  rebuild_lists();  // carries the restored springs over to the lists of the current positions
  steps_ = steps;
  time_s_ = time_s;
  if (adaptive_step_)
    set_step_overlap_ratio(step_overlap_ratio > 0 ? step_overlap_ratio : settings_.max_overlap_ratio);
  last_step_s_ = adaptive_step_ && last_step_s > 0 ? last_step_s : dt_;
}

void Simulation::step() {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  if (need_rebuild_) rebuild_lists();
  // The step follows the overlaps: down before the next step when one outgrows the headroom,
  // now or as that step will see it (the check in advance_spheres), back up at the next measure
  // when they shrink.
  if (adaptive_step_ && steps_ % kAdaptEverySteps == 0)
    set_step_overlap_ratio(kOverlapHeadroom * largest_overlap_ratio());
  const auto t1 = clock::now();
  const double outgrown_ratio = advance_spheres();
  const auto t2 = clock::now();
  update_walls();
  timings_.lists_s += std::chrono::duration<double>(t1 - t0).count();
  timings_.contacts_and_motion_s += std::chrono::duration<double>(t2 - t1).count();
  timings_.walls_s += std::chrono::duration<double>(clock::now() - t2).count();
  double max_wall_move = 0;
  for (int k = 0; k < 6; ++k)
    max_wall_move = std::max(max_wall_move,
                             std::abs(walls_.walls[k].position_m - wall_position_at_build_[k]));
  const double move = max_move_since_build_m_;
  if (2 * move > skin_m_ || move + max_wall_move > skin_m_) need_rebuild_ = true;
  ++steps_;
  time_s_ += dt_;
  last_step_s_ = dt_;
  if (outgrown_ratio > 0)
    set_step_overlap_ratio(std::max(step_overlap_ratio_, kOverlapHeadroom * outgrown_ratio));
}

double Simulation::advance_spheres() {
  const int threads = omp_get_max_threads();
  if (plan_.threads != threads) {
    plan_ = plan_sphere_pass(pairs_, threads);
    contributions_.resize(std::size_t(plan_.records));
  }
  // One uniform branch per step: the base law's loop carries none of the extensions' work.
  return law_.extensions().any() ? advance_spheres_of<true>() : advance_spheres_of<false>();
}

template <bool Extended> DEMCAL_FLATTEN double Simulation::advance_spheres_of() {
  const Vec3* x = particles_.position.data();
  const Vec3* v = particles_.velocity.data();
  const Vec3* w = particles_.angular_velocity.data();
  const double* r = particles_.radius.data();
  const std::int32_t* pa = pairs_.a.data();
  const std::int32_t* pb = pairs_.b.data();
  ContactHistory* hist = pairs_.history.data();
  ContactContribution* to = contributions_.data();
  const std::array<std::int32_t, 2>* slot = plan_.pair_slots.data();
  const std::int32_t* wall_particle = wall_list_.particle.data();
  const std::int8_t* wall_index = wall_list_.wall.data();
  ContactHistory* wall_hist = wall_list_.history.data();
  ContactContribution* to_wall_particle = wall_contributions_.data();
  double* wall_kn = wall_entry_kn_.data();
  const std::int64_t n_wall_entries = std::int64_t(wall_list_.size());
  const double dt = dt_;
  const double kick_dt = 0.5 * (last_step_s_ + dt);  // = dt, bit for bit, for a fixed step
  const ContactLaw& law = law_;
  const WallBox& box = walls_;
  const double wall_tan = walls_.friction_tan;
  // The adaptive step checks against the overlap its stiffness was taken at.
  const bool adaptive = adaptive_step_;
  const double max_ratio = adaptive ? step_overlap_ratio_ : settings_.max_overlap_ratio;
  // Each wall as the body "b" of its contacts: normal from the sphere to the wall (-inward), and
  // velocity.
  std::array<Vec3, 6> wall_normal, wall_velocity;
  std::array<double, 6> wall_friction;  // tan of each wall's friction angle
  for (int k = 0; k < 6; ++k) {
    wall_friction[k] = law.wall_friction_tan(box.walls[k].axis, wall_tan);
    wall_normal[k] = wall_velocity[k] = Vec3::Zero();
    wall_normal[k][box.walls[k].axis] = -box.walls[k].inward_sign();
    wall_velocity[k][box.walls[k].axis] = box.walls[k].velocity_m_s;
  }
  auto wall_gap = [&](std::int64_t e) {
    const Wall& wall = box.walls[wall_index[e]];
    return wall.inward_sign() * (x[wall_particle[e]][wall.axis] - wall.position_m);
  };
  Particles& p = particles_;
  const PairList& pl = pairs_;
  const WallContactList& wl = wall_list_;
  const ContactContribution* from = contributions_.data();
  const ContactContribution* from_wall = wall_contributions_.data();
  const double lambda = settings_.damping;
  const SpherePassPlan& plan = plan_;
  double worst = -1e300, max_move2 = 0, max_speed2 = 0;

#pragma omp parallel reduction(max : worst, max_move2, max_speed2)
  {
    Pack worst_lane(-1e300);
    // Sphere-wall contacts first, for all spheres: the wall is body "b", with no lever arm and no
    // spin. Each thread takes a fixed slice, kLanes consecutive entries at a time (the last batch
    // padded with its last entry).
    const auto [e_begin, e_end] = thread_slice(n_wall_entries);
    for (std::int64_t k = e_begin; k < e_end; k += kLanes) {
      LaneIndex e, i, wall;
      for (int l = 0; l < kLanes; ++l) {
        e[l] = std::int32_t(std::min<std::int64_t>(k + l, e_end - 1));
        i[l] = wall_particle[e[l]];
        wall[l] = wall_index[e[l]];
      }
      const PackVec3 n = gather(wall_normal.data(), wall);
      const Pack radius = gather(r, i);
      const Pack gap = Pack([&](auto l) { return wall_gap(e[l]); });
      const Pack::mask_type touching = gap < radius;
      const Pack overlap = select(touching, radius - gap, Pack(0.0));
      // The adaptive step's stiffness holds for the walls' contacts too, now and at the next
      // step (the bound checks pairs only).
      if constexpr (Extended)
        if (adaptive) {
          const Pack gap_next = Pack([&](auto l) {
            const Wall& at = box.walls[wall[l]];
            return gap[l] + at.inward_sign() * dt * (v[i[l]][at.axis] - at.velocity_m_s);
          });
          const Pack deepest = std::experimental::max(overlap, radius - gap_next);
          worst_lane = std::experimental::max(worst_lane, deepest - max_ratio * radius);
        }
      const Pack la = radius - 0.5 * overlap;
      ContactKinematicsOf<Pack> kin = contact_kinematics<Pack>(
          n, overlap, gather(v, i), gather(w, i), la, gather(wall_velocity.data(), wall),
          zero_vector<Pack>(), 0.0);
      kin.tangential_velocity = select(touching, kin.tangential_velocity, zero_vector<Pack>());
      ContactHistoryOf<Pack> h = gather<Extended>(wall_hist, e);
      const PairStiffnessOf<Pack> stiffness =
          law.wall(radius, Extended ? gather(wall_friction.data(), wall) : Pack(wall_tan));
      Pack released;
      const ContactResultOf<Pack> res = evaluate_batch<Extended>(law, stiffness, kin, dt, h, released);
      keep_springs<Extended>(touching, h);  // walls are never cemented: their bond stays 0
      const PackVec3 force = select(touching, res.force_on_b, zero_vector<Pack>());
      const PackVec3 torque = -(la * cross(n, h.shear_force));
      scatter<Extended>(h, wall_hist, e);
      scatter(-force, torque, select(touching, res.dissipated_J, released), to_wall_particle, e);
      // The servo's stiffness: the tangent k_n of this step.
      const Pack kn_tangent =
          Extended ? stiffness.kn * law.stiffness_scale(stiffness, overlap) : stiffness.kn;
      const Pack kn = select(touching, kn_tangent, Pack(0.0));
      for (int l = 0; l < kLanes; ++l) wall_kn[e[l]] = kn[l];
    }
#pragma omp barrier

    // The base law leaves out the listed pairs that neither touch nor touched at the last step
    // (springs all +0, bit for bit): the law would give them zero contributions and write their
    // zero springs back. Their records are set to zero instead, which sums to the same bits (a sum
    // that starts at +0 is not changed by adding zeros of either sign). The distance test is
    // looser than the law's, so a pair at the limit goes through the law, which decides.
    auto needs_law = [&](std::int64_t q) {
      const Vec3 d = x[pb[q]] - x[pa[q]];
      const double reach = r[pa[q]] + r[pb[q]];
      const double* h = reinterpret_cast<const double*>(&hist[q]);
      std::uint64_t spring_bits = 0;
      for (int f = 0; f < kBaseHistoryFields; ++f) spring_bits |= std::bit_cast<std::uint64_t>(h[f]);
      return !(d.squaredNorm() > reach * reach * (1 + 1e-9)) || spring_bits != 0;
    };
    // Kept from step to step: no allocation in the pass.
    static thread_local std::vector<std::int32_t> active;
    // Pairs [k, end) of one block, kLanes at a time (the last batch padded with its last pair).
    auto evaluate_pairs = [&](const std::int64_t k, const std::int64_t end) {
      std::int64_t count = end - k;
      if constexpr (!Extended) {
        if (active.size() < std::size_t(count)) active.resize(2 * std::size_t(count));
        count = 0;
        for (std::int64_t q = k; q < end; ++q) {
          to[slot[q][0]] = ContactContribution{};
          to[slot[q][1]] = ContactContribution{};
          active[count] = std::int32_t(q);
          count += needs_law(q);
        }
      }
      for (std::int64_t j = 0; j < count; j += kLanes) {
        LaneIndex q, a, b, slot_a, slot_b;
        for (int l = 0; l < kLanes; ++l) {
          const std::int64_t at = std::min<std::int64_t>(j + l, count - 1);
          q[l] = Extended ? std::int32_t(k + at) : active[at];
          a[l] = pa[q[l]];
          b[l] = pb[q[l]];
          slot_a[l] = slot[q[l]][0];
          slot_b[l] = slot[q[l]][1];
        }
        const PairBatch res = evaluate_pair_batch<Extended>(law, dt, x, v, w, r, hist, q, a, b);
        // Bound check without a division: overlap - bound * r_min > 0 flags an unstable step.
        // The adaptive step checks the next step's overlap too.
        const Pack checked = Extended && adaptive ? std::experimental::max(res.overlap, res.overlap_next)
                                                  : res.overlap;
        worst_lane = std::experimental::max(worst_lane, checked - max_ratio * res.r_min);
        scatter(-res.force_b, res.torque_a, res.half_dissipated, to, slot_a);
        scatter(res.force_b, res.torque_b, res.half_dissipated, to, slot_b);
      }
    };
    // Sums sphere i's contributions (slot s kept at offset + (s & mask)) and advances it.
    auto integrate = [&](const std::int64_t i, const std::int64_t offset, const std::int64_t mask) {
      // The sphere's contributions, summed component by component in their fixed order. A record
      // is two packs, (force, dissipated energy) and (torque, 0); so are the sums, and the
      // integration below works on (x, y, z, -) packs.
      Pack force(0.0), torque(0.0);
      auto add = [&](const ContactContribution& c) {
        force += Pack(c.value.data(), std::experimental::vector_aligned);
        torque += Pack(c.value.data() + 4, std::experimental::vector_aligned);
      };
      const std::int64_t end = pl.slot_begin(i + 1);
      for (std::int64_t s = pl.slot_begin(i); s < end; ++s)
        add(from[offset + (s & mask)]);
      for (std::int32_t e = wl.first[i]; e < wl.first[i + 1]; ++e) add(from_wall[e]);
      const AdvancedSphere moved_to =
          advance_sphere(p, i, force, torque, inv_mass_[i], inv_inertia_[i], kick_dt, dt, lambda);
      const Pack &x = moved_to.x, &v = moved_to.v, &w = moved_to.w;
      const Pack moved = x - load_vector(position_at_build_[i]);
      const Pack moved2 = moved * moved, speed2_xyz = v * v + w * w;
      const double move2 = (moved2[0] + moved2[1]) + moved2[2];
      const double speed2 = (speed2_xyz[0] + speed2_xyz[1]) + speed2_xyz[2];
      // NaN compares false, so std::max alone would drop it: map it to infinity.
      max_move2 = std::isnan(move2) ? HUGE_VAL : std::max(max_move2, move2);
      max_speed2 = std::isnan(speed2) ? HUGE_VAL : std::max(max_speed2, speed2);
    };

    // The plan's threads are this team's, one each (or taken in turn by a smaller team).
    const int team = omp_get_num_threads();
    for (int t = omp_get_thread_num(); t < plan.threads; t += team) {
      const std::int64_t end = plan.begin[t + 1], unshared = plan.shared_end[t];
      for (std::int64_t s0 = plan.begin[t]; s0 < end; s0 += SpherePassPlan::kBlockSpheres) {
        const std::int64_t s1 = std::min(end, s0 + SpherePassPlan::kBlockSpheres);
        evaluate_pairs(pl.first[s0], pl.first[s1]);
        for (std::int64_t i = std::max(s0, unshared); i < s1; ++i)
          integrate(i, plan.ring_offset[t], plan.ring_mask[t]);
      }
    }
#pragma omp barrier
    for (int t = omp_get_thread_num(); t < plan.threads; t += team)
      for (std::int64_t i = plan.begin[t]; i < plan.shared_end[t]; ++i)
        integrate(i, plan.shared_offset[t], ~std::int64_t(0));
    worst = std::experimental::hmax(worst_lane);
  }
  // The step is complete (every sphere advanced) before an instability is reported; the overlap
  // reported is that of the force evaluation, at the positions x - dt v the pass started from.
  double outgrown_ratio = 0;
  if (worst > 0) {
    const double ratio = largest_overlap_ratio(dt);
    if (!adaptive || ratio > settings_.max_overlap_ratio)
      throw InstabilityError("step " + std::to_string(steps_) + ": an overlap reached " +
                             describe(ratio) + " of the smaller radius (bound engine.max_overlap_ratio = " +
                             describe(settings_.max_overlap_ratio) +
                             "): the time step is unstable or the stiffness too low for the load");
    // Within the bound, an overlap past the adaptive step's headroom, now or at the positions
    // the next step starts from, shortens the next steps.
    if (adaptive) outgrown_ratio = std::max(ratio, largest_overlap_ratio());
  }
  if (!std::isfinite(max_speed2) || !std::isfinite(max_move2)) {
    throw InstabilityError("step " + std::to_string(steps_) +
                           ": a non-finite velocity or position appeared (time step " +
                           describe(dt_) + " s); the run is unstable");
  }
  max_move_since_build_m_ = std::sqrt(max_move2);
  return outgrown_ratio;
}

void Simulation::update_walls() {
  for (Wall& w : walls_.walls) {
    w.normal_force_N = 0;
    w.force_N.setZero();
    w.contact_stiffness_N_m = 0;
    w.contacts = 0;
  }
  for (std::size_t e = 0; e < wall_list_.size(); ++e) {
    if (wall_entry_kn_[e] == 0) continue;
    Wall& w = walls_.walls[wall_list_.wall[e]];
    w.force_N -= wall_contributions_[e].force();
    w.contact_stiffness_N_m += wall_entry_kn_[e];
    ++w.contacts;
  }
  for (int k = 0; k < 6; ++k) {
    Wall& w = walls_.walls[k];
    // Force on the wall along its outward normal (-inward): compressive positive.
    w.normal_force_N = -w.inward_sign() * w.force_N[w.axis];
    double velocity = 0;
    if (w.control == WallControl::velocity) {
      velocity = w.velocity_m_s;
    } else if (w.control == WallControl::servo) {
      if (!(walls_.servo.max_speed_m_s > 0))
        throw std::invalid_argument("servo wall needs a positive maximum speed");
      const double error_N = w.normal_force_N - w.target_stress_Pa * walls_.area_m2(w.axis);
      const double outward = servo_outward_speed(error_N, w.contact_stiffness_N_m, dt_,
                                                 walls_.servo, w.servo_integral_m_s);
      velocity = -w.inward_sign() * outward;
      w.velocity_m_s = velocity;
    }
    // Work done on the sample: the wall pushes with -normal_force along its outward direction.
    wall_work_J_ += w.normal_force_N * w.inward_sign() * velocity * dt_;
    w.position_m += velocity * dt_;
  }
}

// ---- measurements ----------------------------------------------------------------------------

double kinetic_energy_J(const Simulation& sim) {
  const Particles& p = sim.particles();
  double e = 0;
  for (std::size_t i = 0; i < p.size(); ++i)
    e += 0.5 * p.mass[i] * p.velocity[i].squaredNorm() +
         0.5 * p.inertia[i] * p.angular_velocity[i].squaredNorm();
  return e;
}

double elastic_energy_J(const Simulation& sim) {
  const Particles& p = sim.particles();
  const PairList& pl = sim.pairs();
  double e = 0;
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const PairGeometry g = pair_geometry(p, pl.a[q], pl.b[q]);
    if (!carries_force(g, pl.history[q])) continue;
    e += sim.law().elastic_energy_J(sim.law().pair(p.radius[pl.a[q]], p.radius[pl.b[q]]),
                                    g.overlap_m, pl.history[q]);
  }
  const WallContactList& wl = sim.wall_contacts();
  for (std::size_t k = 0; k < wl.size(); ++k) {
    const std::int32_t i = wl.particle[k];
    const Wall& w = sim.walls().walls[wl.wall[k]];
    const double overlap =
        p.radius[i] - w.inward_sign() * (p.position[i][w.axis] - w.position_m);
    if (overlap <= 0) continue;
    e += sim.law().elastic_energy_J(sim.law().wall(p.radius[i], sim.walls().friction_tan),
                                    overlap, wl.history[k]);
  }
  return e;
}

double dissipated_energy_J(const Simulation& sim) {
  double e = 0;
  for (double d : sim.particles().dissipated_J) e += d;
  return e;
}

double solid_volume_m3(const Particles& p) {
  double v = 0;
  for (double r : p.radius) v += sphere_volume_m3(r);
  return v;
}

double porosity(const Simulation& sim) {
  return 1.0 - solid_volume_m3(sim.particles()) / sim.walls().volume_m3();
}

double core_porosity(const Simulation& sim, double margin_m) {
  const WallBox& w = sim.walls();
  Vec3 low, high;
  double volume_m3 = 1;
  for (int k = 0; k < 3; ++k) {
    low[k] = w.low(k).position_m + margin_m;
    high[k] = w.high(k).position_m - margin_m;
    volume_m3 *= std::max(0.0, high[k] - low[k]);
  }
  if (volume_m3 <= 0) return std::numeric_limits<double>::quiet_NaN();
  const Particles& p = sim.particles();
  double solid_m3 = 0;
  for (std::size_t i = 0; i < p.size(); ++i) solid_m3 += sphere_in_box_m3(p.position[i], p.radius[i], low, high);
  return 1.0 - solid_m3 / volume_m3;
}

std::vector<double> porosity_by_depth(const Simulation& sim, double shell_m) {
  const WallBox& w = sim.walls();
  const double side_m = std::min({w.length_m(0), w.length_m(1), w.length_m(2)});
  auto box_m3 = [&](double margin_m) {
    return (w.length_m(0) - 2 * margin_m) * (w.length_m(1) - 2 * margin_m) * (w.length_m(2) - 2 * margin_m);
  };
  std::vector<double> shells;
  double margin_m = 0, outer_m3 = box_m3(0), outer_solid_m3 = outer_m3 * (1 - core_porosity(sim, 0));
  // Shells while the box inside is at least two shells wide; then that centre as a whole.
  while (side_m - 2 * (margin_m + shell_m) >= 2 * shell_m) {
    margin_m += shell_m;
    const double inner_m3 = box_m3(margin_m), inner_solid_m3 = inner_m3 * (1 - core_porosity(sim, margin_m));
    shells.push_back(1 - (outer_solid_m3 - inner_solid_m3) / (outer_m3 - inner_m3));
    outer_m3 = inner_m3, outer_solid_m3 = inner_solid_m3;
  }
  shells.push_back(1 - outer_solid_m3 / outer_m3);
  return shells;
}

std::int64_t contact_count(const Simulation& sim) {
  const Particles& p = sim.particles();
  const PairList& pl = sim.pairs();
  std::int64_t c = 0;
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const double reach = p.radius[pl.a[q]] + p.radius[pl.b[q]];
    if ((p.position[pl.b[q]] - p.position[pl.a[q]]).squaredNorm() < reach * reach) ++c;
  }
  return c;
}

double coordination_number(const Simulation& sim) {
  return 2.0 * double(contact_count(sim)) / double(sim.particles().size());
}

double loaded_overlap_ratio(const Simulation& sim) {
  const Particles& p = sim.particles();
  const PairList& pl = sim.pairs();
  double weighted = 0, total = 0;
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const PairGeometry g = pair_geometry(p, pl.a[q], pl.b[q]);
    if (g.overlap_m <= 0) continue;
    const double ra = p.radius[pl.a[q]], rb = p.radius[pl.b[q]];
    const double fn = sim.law().normal_force_N(sim.law().pair(ra, rb), g.overlap_m, pl.history[q]);
    weighted += fn * g.overlap_m / (0.5 * (ra + rb));
    total += fn;
  }
  return total > 0 ? weighted / total : 0.0;
}

double unbalanced_force_ratio(const Simulation& sim) {
  const Particles& p = sim.particles();
  const PairList& pl = sim.pairs();
  double resultant = 0, contact = 0;
  std::int64_t contacts = 0;
  for (std::size_t i = 0; i < p.size(); ++i) resultant += p.force[i].norm();
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const PairGeometry g = pair_geometry(p, pl.a[q], pl.b[q]);
    if (!carries_force(g, pl.history[q])) continue;
    const PairStiffness k = sim.law().pair(p.radius[pl.a[q]], p.radius[pl.b[q]]);
    const double fn = sim.law().normal_force_N(k, g.overlap_m, pl.history[q]);
    contact += (fn * g.normal + pl.history[q].shear_force).norm();
    ++contacts;
  }
  if (contacts == 0 || contact == 0) return 1.0;
  return (resultant / double(p.size())) / (contact / double(contacts));
}

Eigen::Matrix3d love_weber_stress_Pa(const Simulation& sim) {
  const Particles& p = sim.particles();
  const PairList& pl = sim.pairs();
  Eigen::Matrix3d s = Eigen::Matrix3d::Zero();
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const PairGeometry g = pair_geometry(p, pl.a[q], pl.b[q]);
    if (!carries_force(g, pl.history[q])) continue;
    const PairStiffness k = sim.law().pair(p.radius[pl.a[q]], p.radius[pl.b[q]]);
    const Vec3 f = sim.law().normal_force_N(k, g.overlap_m, pl.history[q]) * g.normal +
                   pl.history[q].shear_force;
    s += f * (g.distance_m * g.normal).transpose();
  }
  // Wall contacts: force on the wall times the branch from the sphere centre to the contact.
  const WallContactList& wl = sim.wall_contacts();
  for (std::size_t e = 0; e < wl.size(); ++e) {
    const std::int32_t i = wl.particle[e];
    const Wall& w = sim.walls().walls[wl.wall[e]];
    const double overlap = p.radius[i] - w.inward_sign() * (p.position[i][w.axis] - w.position_m);
    if (overlap <= 0) continue;
    Vec3 n = Vec3::Zero();
    n[w.axis] = -w.inward_sign();
    const PairStiffness k = sim.law().wall(p.radius[i], sim.walls().friction_tan);
    const Vec3 f = sim.law().normal_force_N(k, overlap, wl.history[e]) * n + wl.history[e].shear_force;
    s += f * ((p.radius[i] - 0.5 * overlap) * n).transpose();
  }
  return s / sim.walls().volume_m3();
}

}  // namespace dem
