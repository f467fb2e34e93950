#include "dem/simulation.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>

namespace dem {
namespace {

std::string describe(double v) {
  std::ostringstream s;
  s << v;
  return s.str();
}

// Kinematics of a contact between sphere a (lever arm la along n) and b (arm lb along -n).
inline ContactKinematics contact_kinematics(const Vec3& n, double overlap, const Vec3& va,
                                            const Vec3& wa, double la, const Vec3& vb,
                                            const Vec3& wb, double lb) {
  ContactKinematics k;
  k.normal = n;
  k.overlap_m = overlap;
  const Vec3 v_rel = (vb - lb * wb.cross(n)) - (va + la * wa.cross(n));
  k.tangential_velocity = v_rel - v_rel.dot(n) * n;
  const Vec3 w_rel = wb - wa;
  k.rolling_velocity = w_rel - w_rel.dot(n) * n;
  k.spin_rad_s = 0.5 * (wa + wb).dot(n);
  return k;
}

}  // namespace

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
  if (particles_.size() == 0) throw std::invalid_argument("simulation has no particles");
  double r_min = 1e300;
  for (double r : particles_.radius) r_min = std::min(r_min, r);
  skin_m_ = settings_.skin_factor * r_min;
  const double critical = critical_time_step_s();
  dt_ = settings_.time_step_s > 0 ? settings_.time_step_s : settings_.time_step_safety * critical;
  check_time_step();
}

double Simulation::critical_time_step_s() const {
  // The stiffest spring acts on the lightest sphere: k_n of the two largest spheres, or the
  // shear/rolling springs through the sphere's rotational inertia (I = 2/5 m r^2, so a shear
  // spring acting at the surface is 2.5 times stiffer in rotation than in translation).
  double r_max = 0, m_min = 1e300;
  for (std::size_t i = 0; i < particles_.size(); ++i) {
    r_max = std::max(r_max, particles_.radius[i]);
    m_min = std::min(m_min, particles_.mass[i]);
  }
  const PairStiffness k = law_.pair(r_max, r_max);
  const double k_rot = 2.5 * (k.ks + k.kr / (r_max * r_max));
  const double k_max = std::max({k.kn, k.ks + k_rot, k_rot});
  return std::sqrt(m_min / k_max);
}

void Simulation::check_time_step() const {
  const double critical = critical_time_step_s();
  if (!(dt_ > 0) || !std::isfinite(dt_) || dt_ > critical)
    throw InstabilityError("time step " + describe(dt_) + " s is unstable: it must be in (0, " +
                           describe(critical) + "] s, the critical step sqrt(m_min/k_max)");
}

void Simulation::set_damping(double lambda) {
  if (!(lambda >= 0 && lambda < 1))
    throw std::invalid_argument("engine.damping = " + describe(lambda) + " is outside [0, 1)");
  settings_.damping = lambda;
}

void Simulation::rebuild_lists() {
  pairs_ = build_pair_list(particles_, skin_m_, pairs_);
  wall_list_ = build_wall_list(particles_, walls_, skin_m_, wall_list_);
  contributions_.resize(2 * pairs_.size());
  contribution_slots_.resize(pairs_.size());
  for (std::size_t i = 0; i < particles_.size(); ++i) {
    const std::int32_t begin = pairs_.first[i] + pairs_.b_first[i];
    for (std::int32_t q = pairs_.first[i]; q < pairs_.first[i + 1]; ++q)
      contribution_slots_[q][0] = begin + (q - pairs_.first[i]);
    const std::int32_t b_begin = pairs_.first[i + 1] + pairs_.b_first[i];
    for (std::int32_t k = pairs_.b_first[i]; k < pairs_.b_first[i + 1]; ++k)
      contribution_slots_[pairs_.b_pairs[k]][1] = b_begin + (k - pairs_.b_first[i]);
  }
  wall_force_on_particle_.resize(wall_list_.size());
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

void Simulation::restore(const PairList& pairs, const WallContactList& walls, std::int64_t steps,
                         double time_s) {
  pairs_ = pairs;
  wall_list_ = walls;
  rebuild_lists();  // carries the restored springs over to the lists of the current positions
  steps_ = steps;
  time_s_ = time_s;
}

void Simulation::step() {
  using clock = std::chrono::steady_clock;
  const auto t0 = clock::now();
  if (need_rebuild_) rebuild_lists();
  const auto t1 = clock::now();
  compute_pair_forces();
  const auto t2 = clock::now();
  integrate_particles();
  const auto t3 = clock::now();
  update_walls();
  timings_.lists_s += std::chrono::duration<double>(t1 - t0).count();
  timings_.forces_s += std::chrono::duration<double>(t2 - t1).count();
  timings_.integrate_s += std::chrono::duration<double>(t3 - t2).count();
  timings_.walls_s += std::chrono::duration<double>(clock::now() - t3).count();
  double max_wall_move = 0;
  for (int k = 0; k < 6; ++k)
    max_wall_move = std::max(max_wall_move,
                             std::abs(walls_.walls[k].position_m - wall_position_at_build_[k]));
  const double move = max_move_since_build_m_;
  if (2 * move > skin_m_ || move + max_wall_move > skin_m_) need_rebuild_ = true;
  ++steps_;
  time_s_ += dt_;
}

void Simulation::compute_pair_forces() {
  const std::int64_t n_pairs = static_cast<std::int64_t>(pairs_.size());
  const Vec3* x = particles_.position.data();
  const Vec3* v = particles_.velocity.data();
  const Vec3* w = particles_.angular_velocity.data();
  const double* r = particles_.radius.data();
  const std::int32_t* pa = pairs_.a.data();
  const std::int32_t* pb = pairs_.b.data();
  ContactHistory* hist = pairs_.history.data();
  ContactContribution* to = contributions_.data();
  const std::array<std::int32_t, 2>* slot = contribution_slots_.data();
  const double dt = dt_;
  const ContactLaw& law = law_;
  const double max_ratio = settings_.max_overlap_ratio;
  double worst = -1e300;

#pragma omp parallel for schedule(static) reduction(max : worst)
  for (std::int64_t q = 0; q < n_pairs; ++q) {
    const std::int32_t a = pa[q], b = pb[q];
    ContactContribution& to_a = to[slot[q][0]];
    ContactContribution& to_b = to[slot[q][1]];
    const Vec3 d = x[b] - x[a];
    const double reach = r[a] + r[b];
    const double dist2 = d.squaredNorm();
    if (dist2 >= reach * reach) {
      hist[q] = ContactHistory{};
      to_a = to_b = ContactContribution{Vec3::Zero(), Vec3::Zero(), 0.0};
      continue;
    }
    const double dist = std::sqrt(dist2);
    const Vec3 n = d / dist;
    const double overlap = reach - dist;
    // Bound check without a division: overlap - bound * r_min > 0 flags an unstable step.
    worst = std::max(worst, overlap - max_ratio * std::min(r[a], r[b]));
    const double la = r[a] - 0.5 * overlap, lb = r[b] - 0.5 * overlap;
    const ContactKinematics kin = contact_kinematics(n, overlap, v[a], w[a], la, v[b], w[b], lb);
    const PairStiffness k = law.pair(r[a], r[b]);
    const ContactResult res = law.evaluate(k, kin, dt, hist[q]);
    // Torques: the shear force acts at the contact point; the rolling moment directly.
    const Vec3 shear = res.force_on_b - res.normal_force * n;
    to_a = {-res.force_on_b, la * n.cross(-shear) - res.rolling_moment_on_b,
            0.5 * res.dissipated_J};
    to_b = {res.force_on_b, -lb * n.cross(shear) + res.rolling_moment_on_b,
            0.5 * res.dissipated_J};
  }
  if (worst > 0) {
    double ratio = 0;
    for (std::size_t q = 0; q < pairs_.size(); ++q) {
      const PairGeometry g = pair_geometry(particles_, pa[q], pb[q]);
      ratio = std::max(ratio, g.overlap_m / std::min(r[pa[q]], r[pb[q]]));
    }
    throw InstabilityError("step " + std::to_string(steps_) + ": an overlap reached " +
                           describe(ratio) + " of the smaller radius (bound engine.max_overlap_ratio = " +
                           describe(settings_.max_overlap_ratio) +
                           "): the time step is unstable or the stiffness too low for the load");
  }
}

void Simulation::integrate_particles() {
  const std::int64_t n = static_cast<std::int64_t>(particles_.size());
  Particles& p = particles_;
  const PairList& pl = pairs_;
  WallContactList& wl = wall_list_;
  const ContactContribution* from = contributions_.data();
  const double dt = dt_;
  const double lambda = settings_.damping;
  const double wall_tan = walls_.friction_tan;
  const WallBox& box = walls_;
  const ContactLaw& law = law_;
  double max_move2 = 0, max_speed2 = 0;

#pragma omp parallel for schedule(static) reduction(max : max_move2, max_speed2)
  for (std::int64_t i = 0; i < n; ++i) {
    Vec3 f = Vec3::Zero(), t = Vec3::Zero();
    double dissipated = 0;
    const std::int32_t end = pl.first[i + 1] + pl.b_first[i + 1];
    for (std::int32_t s = pl.first[i] + pl.b_first[i]; s < end; ++s) {
      f += from[s].force;
      t += from[s].torque;
      dissipated += from[s].dissipated_J;
    }
    // Wall contacts: the wall is body "b", its normal from the sphere to the wall is -inward.
    for (std::int32_t e = wl.first[i]; e < wl.first[i + 1]; ++e) {
      const Wall& wall = box.walls[wl.wall[e]];
      const double gap = wall.inward_sign() * (p.position[i][wall.axis] - wall.position_m);
      ContactHistory& h = wl.history[e];
      if (gap >= p.radius[i]) {
        h = ContactHistory{};
        wall_force_on_particle_[e].setZero();
        wall_entry_kn_[e] = 0;
        continue;
      }
      Vec3 n = Vec3::Zero();
      n[wall.axis] = -wall.inward_sign();
      const double overlap = p.radius[i] - gap;
      const double la = p.radius[i] - 0.5 * overlap;
      Vec3 v_wall = Vec3::Zero();
      v_wall[wall.axis] = wall.velocity_m_s;
      const ContactKinematics kin = contact_kinematics(
          n, overlap, p.velocity[i], p.angular_velocity[i], la, v_wall, Vec3::Zero(), 0.0);
      const PairStiffness k = law.wall(p.radius[i], wall_tan);
      const ContactResult res = law.evaluate(k, kin, dt, h);
      const Vec3 shear = res.force_on_b - res.normal_force * n;
      f -= res.force_on_b;
      t += la * n.cross(-shear);
      dissipated += res.dissipated_J;
      wall_force_on_particle_[e] = res.force_on_b;
      wall_entry_kn_[e] = k.kn;
    }

    // Cundall damping, per component, against the sign of the mid-step velocity.
    const double inv_m = inv_mass_[i], inv_inertia = inv_inertia_[i];
    Vec3& v = p.velocity[i];
    Vec3& w = p.angular_velocity[i];
    p.force[i] = f;
    p.torque[i] = t;
    if (lambda > 0) {
      for (int c = 0; c < 3; ++c) {
        const double vc = v[c] + 0.5 * dt * f[c] * inv_m;
        const double wc = w[c] + 0.5 * dt * t[c] * inv_inertia;
        const double df = -lambda * f[c] * (f[c] * vc > 0 ? 1.0 : -1.0);
        const double dtq = -lambda * t[c] * (t[c] * wc > 0 ? 1.0 : -1.0);
        f[c] += df;
        t[c] += dtq;
        dissipated += -(df * vc + dtq * wc) * dt;
      }
    }
    v += (dt * inv_m) * f;
    w += (dt * inv_inertia) * t;
    p.position[i] += dt * v;
    p.rotation[i] += dt * w;
    p.dissipated_J[i] += dissipated;
    max_move2 = std::max(max_move2, (p.position[i] - position_at_build_[i]).squaredNorm());
    max_speed2 = std::max(max_speed2, v.squaredNorm() + w.squaredNorm());
  }

  if (!std::isfinite(max_speed2) || !std::isfinite(max_move2)) {
    throw InstabilityError("step " + std::to_string(steps_) +
                           ": a non-finite velocity or position appeared (time step " +
                           describe(dt_) + " s); the run is unstable");
  }
  max_move_since_build_m_ = std::sqrt(max_move2);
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
    w.force_N += wall_force_on_particle_[e];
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
    if (g.overlap_m <= 0) continue;
    e += elastic_energy_J(sim.law().pair(p.radius[pl.a[q]], p.radius[pl.b[q]]), g.overlap_m,
                          pl.history[q]);
  }
  const WallContactList& wl = sim.wall_contacts();
  for (std::size_t k = 0; k < wl.size(); ++k) {
    const std::int32_t i = wl.particle[k];
    const Wall& w = sim.walls().walls[wl.wall[k]];
    const double overlap =
        p.radius[i] - w.inward_sign() * (p.position[i][w.axis] - w.position_m);
    if (overlap <= 0) continue;
    e += elastic_energy_J(sim.law().wall(p.radius[i], sim.walls().friction_tan), overlap,
                          wl.history[k]);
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
  for (double r : p.radius) v += 4.0 / 3.0 * std::numbers::pi * r * r * r;
  return v;
}

double porosity(const Simulation& sim) {
  return 1.0 - solid_volume_m3(sim.particles()) / sim.walls().volume_m3();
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

double unbalanced_force_ratio(const Simulation& sim) {
  const Particles& p = sim.particles();
  const PairList& pl = sim.pairs();
  double resultant = 0, contact = 0;
  std::int64_t contacts = 0;
  for (std::size_t i = 0; i < p.size(); ++i) resultant += p.force[i].norm();
  for (std::size_t q = 0; q < pl.size(); ++q) {
    const PairGeometry g = pair_geometry(p, pl.a[q], pl.b[q]);
    if (g.overlap_m <= 0) continue;
    const PairStiffness k = sim.law().pair(p.radius[pl.a[q]], p.radius[pl.b[q]]);
    contact += (k.kn * g.overlap_m * g.normal + pl.history[q].shear_force).norm();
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
    if (g.overlap_m <= 0) continue;
    const PairStiffness k = sim.law().pair(p.radius[pl.a[q]], p.radius[pl.b[q]]);
    const Vec3 f = k.kn * g.overlap_m * g.normal + pl.history[q].shear_force;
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
    const Vec3 f = k.kn * overlap * n + wl.history[e].shear_force;
    s += f * ((p.radius[i] - 0.5 * overlap) * n).transpose();
  }
  return s / sim.walls().volume_m3();
}

}  // namespace dem
