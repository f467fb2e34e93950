#pragma once
// The local moment law of Plassiard, Belheine & Donzé (see
// ../shared/reference/plassiard-belheine-donze-moment-law.txt):
//
//   k_n = r K_A^n K_B^n / (K_A^n + K_B^n),  k_s = r K_A^s K_B^s / (K_A^s + K_B^s),  K^s = alpha K^n
//   F_n = k_n u_n n            (u_n = overlap, no tension)
//   dF_s = -k_s du_s,          |F_s| <= |F_n| tan(mu)                    (Coulomb cap)
//   dM_r = -k_r dtheta_r,      k_r = beta_r k_s r^2,  |M_r| <= eta_r r |F_n|   (rolling cap)
//
// with r the mean radius of the pair. No twisting moment. At either cap the history is rescaled
// onto the cap, so that unloading is elastic. Shear force and rolling moment are incremental and
// are carried with the pair's rigid motion (objectivity), see carry_with_pair().
//
// The law is data plus a pure function: ContactLaw holds the run's parameters, PairStiffness
// the per-pair coefficients, ContactKinematics what the engine measured this step, ContactHistory
// the springs; evaluate() returns forces and updates only the history.
#include <cmath>
#include <numbers>

#include "dem/vec.hpp"

namespace dem {

// Local parameters of one material, as in the paper's Table B.
struct Material {
  double kn_Pa = 9.6e8;          // K^n, normal stiffness per unit radius [Pa]
  double alpha = 0.04;           // K^s / K^n [-]
  double mu_deg = 30.0;          // inter-particle friction angle [deg], in [0, 90)
  double beta_r = 0.12;          // k_r / (k_s r^2) [-]
  double eta_r = 1.0;            // rolling cap: |M| <= eta_r r |F_n| [-]
  double density_kg_m3 = 2650.0; // grain density [kg/m^3]
};

// Per-pair coefficients, computed once from the two spheres.
struct PairStiffness {
  double kn = 0;           // [N/m]
  double ks = 0;           // [N/m]
  double kr = 0;           // [N m/rad]
  double tan_mu = 0;       // Coulomb coefficient [-]
  double roll_cap_arm = 0; // eta_r * r [m]: the rolling cap is roll_cap_arm * |F_n|
};

// What the engine measured for a pair this step. n points from A to B.
struct ContactKinematics {
  Vec3 normal;                 // unit, A -> B
  double overlap_m = 0;        // rA + rB - distance, > 0 when in contact
  Vec3 tangential_velocity;    // (v_B - v_A) at the contact point, tangential part [m/s]
  Vec3 rolling_velocity;       // (w_B - w_A), tangential part [rad/s]
  double spin_rad_s = 0;       // mean spin of the pair about the normal, (w_A + w_B)/2 . n
};

// The springs of one pair, carried from step to step.
struct ContactHistory {
  Vec3 shear_force = Vec3::Zero();     // on B [N]
  Vec3 rolling_moment = Vec3::Zero();  // on B [N m]
  Vec3 normal = Vec3::Zero();          // contact normal at the last step; zero = new contact
};

struct ContactResult {
  Vec3 force_on_b;            // normal + shear, on B; A gets the opposite [N]
  Vec3 rolling_moment_on_b;   // on B; A gets the opposite [N m]
  double normal_force = 0;    // |F_n| [N]
  double dissipated_J = 0;    // sliding + rolling plastic work this step [J]
  bool sliding = false;
  bool rolling_plastic = false;
};

// Harmonic combination of the paper: r * K_A K_B / (K_A + K_B), r the mean radius.
inline double combine_stiffness(double mean_radius_m, double K_a, double K_b) {
  return mean_radius_m * K_a * K_b / (K_a + K_b);
}

class ContactLaw {
 public:
  explicit ContactLaw(const Material& m)
      : material_(m),
        tan_mu_(std::tan(m.mu_deg * std::numbers::pi / 180.0)),
        kn_same_material_Pa_(combine_stiffness(1.0, m.kn_Pa, m.kn_Pa)) {}

  const Material& material() const { return material_; }
  void set_friction_deg(double mu_deg) {
    material_.mu_deg = mu_deg;
    tan_mu_ = std::tan(mu_deg * std::numbers::pi / 180.0);
  }

  // Sphere-sphere pair of one material.
  PairStiffness pair(double radius_a_m, double radius_b_m) const {
    const double r = 0.5 * (radius_a_m + radius_b_m);
    return with_radius(r, r * kn_same_material_Pa_);
  }

  // Sphere-wall: the wall acts as a sphere of the same material and radius (the paper does not
  // define it), so k_n = r K^n / 2 with the geometric overlap r - distance.
  PairStiffness wall(double radius_m, double wall_friction_tan) const {
    PairStiffness s = with_radius(radius_m, radius_m * kn_same_material_Pa_);
    s.tan_mu = wall_friction_tan;
    s.kr = 0;  // walls carry no rolling moment
    s.roll_cap_arm = 0;
    return s;
  }

  // Advances the springs by one step dt_s and returns the forces. Pure but for `history`.
  inline ContactResult evaluate(const PairStiffness& k, const ContactKinematics& kin, double dt_s,
                                ContactHistory& history) const;

 private:
  PairStiffness with_radius(double r, double kn) const {
    PairStiffness s;
    s.kn = kn;
    s.ks = material_.alpha * kn;
    s.kr = material_.beta_r * s.ks * r * r;
    s.tan_mu = tan_mu_;
    s.roll_cap_arm = material_.eta_r * r;
    return s;
  }

  Material material_;
  double tan_mu_;
  double kn_same_material_Pa_;  // K K / (K + K): one material, so computed once
};

// Carries a tangential history vector with the pair's rigid motion: rotate it by the small
// rotation vector (n_old x n_new + mean spin about the normal * dt), then put it back in the new
// tangent plane at its old magnitude, so that a rigid rotation changes no force magnitude.
inline Vec3 carry_with_pair(const Vec3& v, const Vec3& rotation, const Vec3& n_new) {
  const double magnitude2 = v.squaredNorm();
  if (magnitude2 == 0.0) return v;
  Vec3 w = v + rotation.cross(v);
  w -= w.dot(n_new) * n_new;
  const double w2 = w.squaredNorm();
  return w2 > 0 ? Vec3(w * std::sqrt(magnitude2 / w2)) : Vec3(Vec3::Zero());
}

// Caps a spring vector at `cap`, returning the plastic work done; the history is rescaled onto
// the cap so that the next reversal unloads elastically.
inline double cap_spring(Vec3& spring, double cap, double stiffness, bool& at_cap) {
  const double trial2 = spring.squaredNorm();
  at_cap = trial2 > cap * cap;
  if (!at_cap) return 0.0;
  const double trial = std::sqrt(trial2);
  spring *= cap / trial;
  return stiffness > 0 ? cap * (trial - cap) / stiffness : 0.0;
}

// The two springs of a contact carried together: the same arithmetic as carry_with_pair() on
// each, with the two rescales sharing one packed division and square root.
inline void carry_with_pair(Vec3& shear, Vec3& moment, const Vec3& rotation, const Vec3& n_new) {
  Vec3 ws = shear + rotation.cross(shear);
  Vec3 wm = moment + rotation.cross(moment);
  ws -= ws.dot(n_new) * n_new;
  wm -= wm.dot(n_new) * n_new;
  const Eigen::Array2d magnitude2(shear.squaredNorm(), moment.squaredNorm());
  const Eigen::Array2d w2(ws.squaredNorm(), wm.squaredNorm());
  // A zero spring stays zero (w2 = 0 then too); the ratio is only taken where w2 > 0.
  const Eigen::Array2d scale = (w2 > 0).select((magnitude2 / w2).sqrt(), 0.0);
  shear = ws * scale[0];
  moment = wm * scale[1];
}

// The two caps of a contact together, branch-free: the same arithmetic as cap_spring() on each,
// sharing one packed square root and division. Returns the plastic work of both.
inline double cap_springs(Vec3& shear, Vec3& moment, double shear_cap, double moment_cap,
                          double ks, double kr, bool& sliding, bool& rolling_plastic) {
  const Eigen::Array2d trial2(shear.squaredNorm(), moment.squaredNorm());
  const Eigen::Array2d cap(shear_cap, moment_cap);
  const Eigen::Array2d stiffness(ks, kr);
  const auto at_cap = trial2 > cap * cap;
  sliding = at_cap[0];
  rolling_plastic = at_cap[1];
  const Eigen::Array2d trial = trial2.sqrt();
  const Eigen::Array2d scale = at_cap.select(cap / trial, 1.0);
  const Eigen::Array2d work =
      (at_cap && stiffness > 0).select(cap * (trial - cap) / stiffness, 0.0);
  shear *= scale[0];
  moment *= scale[1];
  return work[0] + work[1];
}

inline ContactResult ContactLaw::evaluate(const PairStiffness& k, const ContactKinematics& kin,
                                          double dt_s, ContactHistory& h) const {
  ContactResult out;
  const double fn = k.kn * kin.overlap_m;
  out.normal_force = fn;
  if (h.normal.squaredNorm() > 0) {
    const Vec3 rotation = h.normal.cross(kin.normal) + (kin.spin_rad_s * dt_s) * kin.normal;
    carry_with_pair(h.shear_force, h.rolling_moment, rotation, kin.normal);
  }
  h.shear_force -= k.ks * dt_s * kin.tangential_velocity;
  if (k.kr > 0) {
    h.rolling_moment -= k.kr * dt_s * kin.rolling_velocity;
  } else {
    h.rolling_moment.setZero();
  }
  out.dissipated_J = cap_springs(h.shear_force, h.rolling_moment, fn * k.tan_mu,
                                 fn * k.roll_cap_arm, k.ks, k.kr, out.sliding, out.rolling_plastic);
  h.normal = kin.normal;
  out.force_on_b = fn * kin.normal + h.shear_force;
  out.rolling_moment_on_b = h.rolling_moment;
  return out;
}

// Elastic energy stored in a contact [J].
inline double elastic_energy_J(const PairStiffness& k, double overlap_m, const ContactHistory& h) {
  double e = 0.5 * k.kn * overlap_m * overlap_m;
  if (k.ks > 0) e += 0.5 * h.shear_force.squaredNorm() / k.ks;
  if (k.kr > 0) e += 0.5 * h.rolling_moment.squaredNorm() / k.kr;
  return e;
}

}  // namespace dem
