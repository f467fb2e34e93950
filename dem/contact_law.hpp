#pragma once
// The local moment law of J.-P. Plassiard, N. Belheine & F.-V. Donzé, "Calibration procedure for
// spherical discrete elements using a local moment law" (Laboratoire 3S-R, Grenoble):
//
//   k_n = r K_A^n K_B^n / (K_A^n + K_B^n),  k_s = r K_A^s K_B^s / (K_A^s + K_B^s),  K^s = alpha K^n
//   F_n = k_n u_n n            (u_n = overlap, no tension)
//   dF_s = -k_s du_s,          |F_s| <= |F_n| tan(mu)                    (Coulomb cap)
//   dM_r = -k_r dtheta_r,      k_r = beta_r k_s r^2,  |M_r| <= eta_r r |F_n|   (rolling cap)
//
// with r the mean radius of the pair. At either cap the history is rescaled onto the cap, so that
// unloading is elastic. Shear force and rolling moment are incremental and are carried with the
// pair's rigid motion (objectivity), see carry_with_pair().
//
// Optional extensions (LawExtensions, each off by default; off = the law above, bit for bit):
//   pressure_dependent_stiffness: k_n(delta) = k_n0 (delta / (xi r))^e (e = 1/2: Hertz),
//     F_n = k_n0 (xi r)^-e delta^(1+e) / (1+e); k_s = alpha k_n(delta), k_r = beta_r k_s r^2.
//     The springs are incremental, so their energy |F|^2 / 2k changes when k does with no work
//     done: that change is booked in the dissipated energy (signed), so the balance closes.
//   platen_friction: the two walls normal to the loading axis (2) get their own friction angle
//     (end restraint); the lateral walls keep the box's (ContactLaw::wall_friction_tan).
//   twisting_resistance: dM_t = -k_t dtheta_t about n, theta_t the relative spin (w_B - w_A).n,
//     k_t = beta_t k_s r^2, |M_t| <= eta_t r |F_n| (rescaled at the cap); pairs only, not walls.
//   contact_cohesion: pairs bonded by Simulation::bond_current_contacts() hold a tension
//     F_n = k_n0 delta (delta < 0) up to normal_strength r^2 and a shear force up to
//     shear_strength r^2 + tan(mu) max(F_n, 0), with the linear stiffness; past either the bond
//     breaks for good (history flag) and the contact follows the base law (a break in tension
//     books the normal spring's energy as dissipated). The caps of moments use |F_n|.
//
// The law is data plus a pure function: ContactLaw holds the run's parameters, PairStiffness
// the per-pair coefficients, ContactKinematics what the engine measured this step, ContactHistory
// the springs; evaluate() returns forces and updates only the history.
//
// The law is written once for a scalar type T: `double` for one contact (PairStiffness, ... are
// the T = double structs), or `Pack`, a SIMD pack of doubles holding several contacts side by
// side, for the engine's pair loop. Its conditions are selects, not branches, so that every lane
// runs the same arithmetic: a contact's result does not depend on the lane or batch it is in.
#include <cmath>
#include <experimental/simd>
#include <numbers>
#include <stdexcept>
#include <algorithm>

#include "dem/vec.hpp"

namespace dem {

// ---- Scalars: one contact (double) or a pack of contacts ------------------------------------

// Four doubles (one AVX2 register on x86-64-v3); lane k holds contact k of a batch.
using Pack = std::experimental::simd<double, std::experimental::simd_abi::deduce_t<double, 4>>;

// A 3-vector of packs: component c of every contact in the batch.
struct PackVec3 {
  Pack x, y, z;
};
inline PackVec3 operator+(const PackVec3& a, const PackVec3& b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline PackVec3 operator-(const PackVec3& a, const PackVec3& b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline PackVec3 operator-(const PackVec3& a) { return {-a.x, -a.y, -a.z}; }
inline PackVec3 operator*(const Pack& s, const PackVec3& a) { return {s * a.x, s * a.y, s * a.z}; }
inline PackVec3& operator+=(PackVec3& a, const PackVec3& b) { return a = a + b; }
inline PackVec3& operator-=(PackVec3& a, const PackVec3& b) { return a = a - b; }

template <class T> struct ScalarTraits;
template <> struct ScalarTraits<double> {
  using Vector = Vec3;
  using Mask = bool;
};
template <> struct ScalarTraits<Pack> {
  using Vector = PackVec3;
  using Mask = Pack::mask_type;
};
template <class T> using VectorOf = typename ScalarTraits<T>::Vector;
template <class T> using MaskOf = typename ScalarTraits<T>::Mask;

inline double dot(const Vec3& a, const Vec3& b) { return a.dot(b); }
inline Vec3 cross(const Vec3& a, const Vec3& b) { return a.cross(b); }
inline Pack dot(const PackVec3& a, const PackVec3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline PackVec3 cross(const PackVec3& a, const PackVec3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
template <class V> auto squared_norm(const V& a) { return dot(a, a); }

// c ? a : b, lane by lane for packs.
inline double select(bool c, double a, double b) { return c ? a : b; }
inline Vec3 select(bool c, const Vec3& a, const Vec3& b) { return c ? a : b; }
inline Pack select(const Pack::mask_type& c, const Pack& a, Pack b) {
  std::experimental::where(c, b) = a;
  return b;
}
inline PackVec3 select(const Pack::mask_type& c, const PackVec3& a, const PackVec3& b) {
  return {select(c, a.x, b.x), select(c, a.y, b.y), select(c, a.z, b.z)};
}
inline bool none_of(bool c) { return !c; }
using std::experimental::none_of;
template <class T> VectorOf<T> zero_vector() { return VectorOf<T>{T(0), T(0), T(0)}; }

// ---- The law's data ---------------------------------------------------------------------------

// Candidate effects beyond the paper's law; each is off by default.
struct PressureDependentStiffness {
  bool enabled = false;
  double exponent = 0.5;                  // e in k_n = k_n0 (delta / (xi r))^e; 0.5 = Hertz
  double reference_overlap_ratio = 1e-3;  // xi: overlap / r at which k_n = k_n0 [-]
};
struct PlatenFriction {
  bool enabled = false;
  double mu_deg = 30.0;  // friction angle of the two walls normal to the loading axis [deg]
};
struct TwistingResistance {
  bool enabled = false;
  double beta_t = 0.1;  // k_t / (k_s r^2) [-]
  double eta_t = 0.5;   // twisting cap: |M_t| <= eta_t r |F_n| [-]
};
struct ContactCohesion {
  bool enabled = false;
  double normal_strength_Pa = 1e6;  // a bond holds a tension up to this * r^2 [Pa]
  double shear_strength_Pa = 1e6;   // and a shear force up to this * r^2 + tan(mu) F_n [Pa]
};
struct LawExtensions {
  PressureDependentStiffness pressure_dependent_stiffness;
  PlatenFriction platen_friction;
  TwistingResistance twisting_resistance;
  ContactCohesion contact_cohesion;
  bool any() const {
    return pressure_dependent_stiffness.enabled || platen_friction.enabled ||
           twisting_resistance.enabled || contact_cohesion.enabled;
  }
};

// Local parameters of one material, as in the paper's Table B.
struct Material {
  double kn_Pa = 9.6e8;          // K^n, normal stiffness per unit radius [Pa]
  double alpha = 0.04;           // K^s / K^n [-]
  double mu_deg = 30.0;          // inter-particle friction angle [deg], in [0, 90)
  double beta_r = 0.12;          // k_r / (k_s r^2) [-]
  double eta_r = 1.0;            // rolling cap: |M| <= eta_r r |F_n| [-]
  double density_kg_m3 = 2650.0; // grain density [kg/m^3]
  LawExtensions extensions;      // all off: the paper's law
};

// Per-pair coefficients, computed once from the two spheres.
template <class T> struct PairStiffnessOf {
  T kn = T(0);           // [N/m]
  T ks = T(0);           // [N/m]
  T kr = T(0);           // [N m/rad]
  T tan_mu = T(0);       // Coulomb coefficient [-]
  T roll_cap_arm = T(0); // eta_r * r [m]: the rolling cap is roll_cap_arm * |F_n|
  T radius_m = T(0);     // r: mean radius (pair) or sphere radius (wall) [m]
  T kt = T(0);           // twisting stiffness [N m/rad] (twisting_resistance, else 0)
  T twist_cap_arm = T(0);  // eta_t * r [m]
};
using PairStiffness = PairStiffnessOf<double>;

// What the engine measured for a pair this step. n points from A to B.
template <class T> struct ContactKinematicsOf {
  VectorOf<T> normal;               // unit, A -> B
  T overlap_m = T(0);               // rA + rB - distance, > 0 when in contact
  VectorOf<T> tangential_velocity;  // (v_B - v_A) at the contact point, tangential part [m/s]
  VectorOf<T> rolling_velocity;     // (w_B - w_A), tangential part [rad/s]
  T spin_rad_s = T(0);              // mean spin of the pair about the normal, (w_A + w_B)/2 . n
  T twist_velocity_rad_s = T(0);    // relative spin about the normal, (w_B - w_A) . n [rad/s]
};
using ContactKinematics = ContactKinematicsOf<double>;

// The springs of one pair, carried from step to step.
template <class T> struct ContactHistoryOf {
  VectorOf<T> shear_force = zero_vector<T>();     // on B [N]
  VectorOf<T> rolling_moment = zero_vector<T>();  // on B [N m]
  VectorOf<T> normal = zero_vector<T>();          // contact normal at the last step; zero = new
  // Used by the extensions only (the engine's base path neither reads nor writes them):
  T twist_moment = T(0);     // about the normal, on B [N m] (twisting_resistance)
  T stiffness_scale = T(0);  // k / k_0 the springs had at the last step; 0 = new
  T bond = T(0);             // 1: cemented bond intact (contact_cohesion); 0: none or broken
};
using ContactHistory = ContactHistoryOf<double>;

template <class T> struct ContactResultOf {
  VectorOf<T> force_on_b;           // normal + shear, on B; A gets the opposite [N]
  VectorOf<T> rolling_moment_on_b;  // on B; A gets the opposite [N m]
  T normal_force = T(0);            // |F_n| [N]
  T dissipated_J = T(0);            // sliding + rolling plastic work this step [J]
  MaskOf<T> sliding = MaskOf<T>(false);
  MaskOf<T> rolling_plastic = MaskOf<T>(false);
  T twist_moment_on_b = T(0);       // about n, on B; A gets the opposite [N m]
  MaskOf<T> twisting_plastic = MaskOf<T>(false);
  MaskOf<T> bond_broken = MaskOf<T>(false);  // the bond broke at this step
};
using ContactResult = ContactResultOf<double>;

// Harmonic combination of the paper: r * K_A K_B / (K_A + K_B), r the mean radius.
inline double combine_stiffness(double mean_radius_m, double K_a, double K_b) {
  return mean_radius_m * K_a * K_b / (K_a + K_b);
}

class ContactLaw {
 public:
  explicit ContactLaw(const Material& m)
      : material_(m),
        tan_mu_(std::tan(m.mu_deg * std::numbers::pi / 180.0)),
        kn_same_material_Pa_(combine_stiffness(1.0, m.kn_Pa, m.kn_Pa)) {
    check(m.extensions);
  }

  const Material& material() const { return material_; }
  const LawExtensions& extensions() const { return material_.extensions; }
  void set_friction_deg(double mu_deg) {
    material_.mu_deg = mu_deg;
    tan_mu_ = std::tan(mu_deg * std::numbers::pi / 180.0);
  }
  void set_platen_friction(const PlatenFriction& p) {
    LawExtensions x = material_.extensions;
    x.platen_friction = p;
    check(x);
    material_.extensions = x;
  }
  // The loading axis, whose two walls are the platens.
  static constexpr int kPlatenAxis = 2;
  // tan of the friction of wall `axis`, given the box's wall friction for the others.
  double wall_friction_tan(int axis, double box_friction_tan) const {
    const PlatenFriction& p = material_.extensions.platen_friction;
    return p.enabled && axis == kPlatenAxis ? std::tan(p.mu_deg * std::numbers::pi / 180.0)
                                            : box_friction_tan;
  }

  // Sphere-sphere pair of one material (one pair, or a batch lane by lane).
  PairStiffness pair(double radius_a_m, double radius_b_m) const {
    return pair_of<double>(radius_a_m, radius_b_m);
  }
  PairStiffnessOf<Pack> pair(const Pack& radius_a_m, const Pack& radius_b_m) const {
    return pair_of<Pack>(radius_a_m, radius_b_m);
  }

  // Sphere-wall: the wall acts as a sphere of the same material and radius (the paper does not
  // define it), so k_n = r K^n / 2 with the geometric overlap r - distance.
  PairStiffness wall(double radius_m, double wall_friction_tan) const {
    return wall_of<double>(radius_m, wall_friction_tan);
  }
  PairStiffnessOf<Pack> wall(const Pack& radius_m, const Pack& wall_friction_tan) const {
    return wall_of<Pack>(radius_m, wall_friction_tan);
  }

  // Advances the springs by one step dt_s and returns the forces. Pure but for `history`.
  ContactResult evaluate(const PairStiffness& k, const ContactKinematics& kin, double dt_s,
                         ContactHistory& history) const {
    return evaluate_of<double, true>(k, kin, dt_s, history);
  }
  // The same for a batch of contacts, one per lane.
  ContactResultOf<Pack> evaluate(const PairStiffnessOf<Pack>& k,
                                 const ContactKinematicsOf<Pack>& kin, double dt_s,
                                 ContactHistoryOf<Pack>& history) const {
    return evaluate_of<Pack, true>(k, kin, dt_s, history);
  }
  // The paper's law alone, with no code for the extensions compiled in: the engine's hot path
  // when none is enabled (the same numbers as evaluate() then, bit for bit).
  ContactResultOf<Pack> evaluate_base(const PairStiffnessOf<Pack>& k,
                                      const ContactKinematicsOf<Pack>& kin, double dt_s,
                                      ContactHistoryOf<Pack>& history) const {
    return evaluate_of<Pack, false>(k, kin, dt_s, history);
  }

  // k(delta) / k_0 of the springs at this overlap: 1 for the linear law.
  template <class T> T stiffness_scale(const PairStiffnessOf<T>& k, const T& overlap_m) const;
  // |F_n| (signed: < 0 only for a bonded contact in tension) [N].
  template <class T>
  T normal_force_N(const PairStiffnessOf<T>& k, const T& overlap_m,
                   const ContactHistoryOf<T>& h) const;
  // Elastic energy stored in a contact [J], extensions included.
  template <class T>
  T elastic_energy_J(const PairStiffnessOf<T>& k, const T& overlap_m,
                     const ContactHistoryOf<T>& h) const;
  double elastic_energy_J(const PairStiffness& k, double overlap_m, const ContactHistory& h) const {
    return elastic_energy_J<double>(k, overlap_m, h);
  }
  // Largest k / k_0 a contact can reach with overlaps up to `max_overlap_ratio` r, for the
  // critical time step.
  double max_stiffness_scale(double max_overlap_ratio) const;

 private:
  static void check(const LawExtensions& x);
  template <class T> PairStiffnessOf<T> pair_of(const T& radius_a_m, const T& radius_b_m) const {
    const T r = 0.5 * (radius_a_m + radius_b_m);
    return with_radius<T>(r, r * kn_same_material_Pa_);
  }
  template <class T>
  PairStiffnessOf<T> wall_of(const T& radius_m, const T& wall_friction_tan) const {
    PairStiffnessOf<T> s = with_radius<T>(radius_m, radius_m * kn_same_material_Pa_);
    s.tan_mu = wall_friction_tan;
    s.kr = T(0);  // walls carry no rolling (or twisting) moment
    s.roll_cap_arm = T(0);
    s.kt = T(0);
    s.twist_cap_arm = T(0);
    return s;
  }
  template <class T> PairStiffnessOf<T> with_radius(const T& r, const T& kn) const {
    PairStiffnessOf<T> s;
    s.kn = kn;
    s.ks = material_.alpha * kn;
    s.kr = material_.beta_r * s.ks * r * r;
    s.tan_mu = T(tan_mu_);
    s.roll_cap_arm = material_.eta_r * r;
    s.radius_m = r;
    const TwistingResistance& t = material_.extensions.twisting_resistance;
    if (t.enabled) {
      s.kt = t.beta_t * s.ks * r * r;
      s.twist_cap_arm = t.eta_t * r;
    }
    return s;
  }
  template <class T, bool Extended>
  ContactResultOf<T> evaluate_of(const PairStiffnessOf<T>& k, const ContactKinematicsOf<T>& kin,
                                 double dt_s, ContactHistoryOf<T>& history) const;

  Material material_;
  double tan_mu_;
  double kn_same_material_Pa_;  // K K / (K + K): one material, so computed once
};

// ---- The law's steps --------------------------------------------------------------------------

// Carries a tangential history vector with the pair's rigid motion: rotate it by the small
// rotation vector (n_old x n_new + mean spin about the normal * dt), then put it back in the new
// tangent plane at its old magnitude, so that a rigid rotation changes no force magnitude.
template <class T>
VectorOf<T> carry_with_pair(const VectorOf<T>& v, const VectorOf<T>& rotation,
                            const VectorOf<T>& n_new) {
  using std::sqrt;
  VectorOf<T> w = v + cross(rotation, v);
  w -= dot(w, n_new) * n_new;
  const T w2 = squared_norm(w);
  // A zero spring stays zero (then w2 = 0 too); the ratio is only used where w2 > 0.
  return select(w2 > T(0), sqrt(squared_norm(v) / w2), T(0)) * w;
}
inline Vec3 carry_with_pair(const Vec3& v, const Vec3& rotation, const Vec3& n_new) {
  return carry_with_pair<double>(v, rotation, n_new);
}

// Caps a spring vector at `cap`, returning the plastic work done; the history is rescaled onto
// the cap so that the next reversal unloads elastically. `before2` is the squared magnitude
// before this step's increment: the work is (1/2)(max(before, cap) + cap)(trial - cap)/k, which
// is cap * slip in steady sliding and the released (before^2 - cap^2)/2k when the cap shrinks
// (F_n dropping) with nothing moving.
template <class T>
T cap_spring(VectorOf<T>& spring, const T& before2, const T& cap, const T& stiffness,
             MaskOf<T>& at_cap) {
  using std::max;
  using std::sqrt;
  const T trial2 = squared_norm(spring);
  at_cap = trial2 > cap * cap;
  if (none_of(at_cap)) return T(0);  // the common case, for one contact or a whole batch
  const T trial = sqrt(trial2);
  spring = select(at_cap, cap / trial, T(1)) * spring;
  const T before = max(sqrt(before2), cap);
  return select(at_cap && stiffness > T(0), T(0.5) * (before + cap) * (trial - cap) / stiffness,
                T(0));
}

// The springs' energy at the reference stiffness k_0, to be divided by the stiffness scale.
template <class T> T spring_energy_at_reference_J(const PairStiffnessOf<T>& k, const ContactHistoryOf<T>& h) {
  const T safe_ks = select(k.ks > T(0), k.ks, T(1)), safe_kr = select(k.kr > T(0), k.kr, T(1));
  const T safe_kt = select(k.kt > T(0), k.kt, T(1));
  return select(k.ks > T(0), T(0.5) * squared_norm(h.shear_force) / safe_ks, T(0)) +
         select(k.kr > T(0), T(0.5) * squared_norm(h.rolling_moment) / safe_kr, T(0)) +
         select(k.kt > T(0), T(0.5) * h.twist_moment * h.twist_moment / safe_kt, T(0));
}

template <class T>
T ContactLaw::stiffness_scale(const PairStiffnessOf<T>& k, const T& overlap_m) const {
  using std::max;
  using std::pow;
  const PressureDependentStiffness& p = material_.extensions.pressure_dependent_stiffness;
  if (!p.enabled) return T(1);
  return pow(max(overlap_m, T(0)) / (p.reference_overlap_ratio * k.radius_m), T(p.exponent));
}

template <class T>
T ContactLaw::normal_force_N(const PairStiffnessOf<T>& k, const T& overlap_m,
                             const ContactHistoryOf<T>& h) const {
  const PressureDependentStiffness& p = material_.extensions.pressure_dependent_stiffness;
  if (!p.enabled) return k.kn * overlap_m;
  // F_n = integral of k_n(delta) = k_n(delta) delta / (1 + e); bonds are linear.
  return select(h.bond > T(0), k.kn * overlap_m,
                (k.kn * stiffness_scale<T>(k, overlap_m)) * overlap_m / (1.0 + p.exponent));
}

template <class T, bool Extended>
ContactResultOf<T> ContactLaw::evaluate_of(const PairStiffnessOf<T>& k_ref,
                                           const ContactKinematicsOf<T>& kin, double dt_s,
                                           ContactHistoryOf<T>& h) const {
  const LawExtensions& x = material_.extensions;
  ContactResultOf<T> out;
  // The extensions change the stiffnesses of this step; k_ref stays the linear law's.
  PairStiffnessOf<T> k = k_ref;
  T stiffness_change_J = T(0);
  // Extended = false folds every extension branch away at compile time.
  const bool cohesion = Extended && x.contact_cohesion.enabled;
  const bool pressure_dependent = Extended && x.pressure_dependent_stiffness.enabled;
  const MaskOf<T> bonded = cohesion ? h.bond > T(0) : MaskOf<T>(false);
  if (pressure_dependent) {
    // Bonds keep the reference (linear) stiffness.
    const T scale = select(bonded, T(1), stiffness_scale<T>(k_ref, kin.overlap_m));
    k.kn = k_ref.kn * scale;
    k.ks = k_ref.ks * scale;
    k.kr = k_ref.kr * scale;
    k.kt = k_ref.kt * scale;
    // The springs keep their forces while k changes: their energy |F|^2/2k changes by this,
    // with no work done, and the change is booked as dissipated (see the header).
    const T old_scale = h.stiffness_scale;
    const MaskOf<T> both = old_scale > T(0) && scale > T(0);
    const T safe_old = select(both, old_scale, T(1)), safe_new = select(both, scale, T(1));
    stiffness_change_J = select(both, spring_energy_at_reference_J<T>(k_ref, h) *
                                          (T(1) / safe_old - T(1) / safe_new),
                                T(0));
    h.stiffness_scale = scale;
  }
  T fn = pressure_dependent
             ? k.kn * kin.overlap_m / (1.0 + x.pressure_dependent_stiffness.exponent)
             : k.kn * kin.overlap_m;
  if (cohesion) fn = select(bonded, k_ref.kn * kin.overlap_m, fn);
  // The springs of an existing contact turn with the pair; a new one (zero normal) has none.
  const MaskOf<T> existing = squared_norm(h.normal) > T(0);
  const VectorOf<T> rotation = cross(h.normal, kin.normal) + (kin.spin_rad_s * dt_s) * kin.normal;
  h.shear_force =
      select(existing, carry_with_pair<T>(h.shear_force, rotation, kin.normal), h.shear_force);
  h.rolling_moment = select(
      existing, carry_with_pair<T>(h.rolling_moment, rotation, kin.normal), h.rolling_moment);
  // Carrying keeps the magnitudes, so the stiffness change can be booked before or after it.
  out.dissipated_J += stiffness_change_J;

  const T shear_before2 = squared_norm(h.shear_force);
  h.shear_force -= (k.ks * dt_s) * kin.tangential_velocity;
  T shear_cap = fn * k.tan_mu;
  T moment_fn = fn;  // the normal force the moment caps scale with
  if (cohesion) {
    using std::abs;
    using std::max;
    const ContactCohesion& c = x.contact_cohesion;
    const T area = k.radius_m * k.radius_m;
    const T bond_shear_N = c.shear_strength_Pa * area + k.tan_mu * max(fn, T(0));
    out.bond_broken = bonded && (-fn > c.normal_strength_Pa * area ||
                                 squared_norm(h.shear_force) > bond_shear_N * bond_shear_N);
    const MaskOf<T> intact = bonded && !out.bond_broken;
    h.bond = select(out.bond_broken, T(0), h.bond);
    // Broken in tension, the contact opens: the normal spring's energy is lost.
    out.dissipated_J += select(out.bond_broken && fn < T(0), T(0.5) * fn * fn / k_ref.kn, T(0));
    fn = select(out.bond_broken, max(fn, T(0)), fn);
    shear_cap = select(intact, bond_shear_N, fn * k.tan_mu);
    moment_fn = abs(fn);
  }
  out.normal_force = fn;
  out.dissipated_J += cap_spring<T>(h.shear_force, shear_before2, shear_cap, k.ks, out.sliding);

  const T moment_before2 = squared_norm(h.rolling_moment);
  h.rolling_moment = select(k.kr > T(0), h.rolling_moment - (k.kr * dt_s) * kin.rolling_velocity,
                            zero_vector<T>());
  out.dissipated_J += cap_spring<T>(h.rolling_moment, moment_before2, moment_fn * k.roll_cap_arm,
                                    k.kr, out.rolling_plastic);
  if (Extended && x.twisting_resistance.enabled) {
    // A scalar about n: the pair's rigid motion does not change it, so nothing to carry.
    using std::abs;
    using std::max;
    const T before = abs(h.twist_moment);
    const T trial_moment =
        select(k.kt > T(0), h.twist_moment - (k.kt * dt_s) * kin.twist_velocity_rad_s, T(0));
    const T trial = abs(trial_moment), cap = abs(fn) * k.twist_cap_arm;
    out.twisting_plastic = trial > cap;
    const T safe_kt = select(k.kt > T(0), k.kt, T(1));
    // Plastic work as for the other caps (cap_spring).
    out.dissipated_J += select(out.twisting_plastic && k.kt > T(0),
                               T(0.5) * (max(before, cap) + cap) * (trial - cap) / safe_kt, T(0));
    h.twist_moment =
        select(out.twisting_plastic, select(trial_moment < T(0), -cap, cap), trial_moment);
    out.twist_moment_on_b = h.twist_moment;
  }
  h.normal = kin.normal;
  out.force_on_b = fn * kin.normal + h.shear_force;
  out.rolling_moment_on_b = h.rolling_moment;
  return out;
}

// Elastic energy stored in a contact [J] (one contact, or a batch lane by lane).
template <class T>
T elastic_energy_J(const PairStiffnessOf<T>& k, const T& overlap_m, const ContactHistoryOf<T>& h) {
  const T safe_ks = select(k.ks > T(0), k.ks, T(1)), safe_kr = select(k.kr > T(0), k.kr, T(1));
  return T(0.5) * k.kn * overlap_m * overlap_m +
         select(k.ks > T(0), T(0.5) * squared_norm(h.shear_force) / safe_ks, T(0)) +
         select(k.kr > T(0), T(0.5) * squared_norm(h.rolling_moment) / safe_kr, T(0));
}
inline double elastic_energy_J(const PairStiffness& k, double overlap_m, const ContactHistory& h) {
  return elastic_energy_J<double>(k, overlap_m, h);
}

template <class T>
T ContactLaw::elastic_energy_J(const PairStiffnessOf<T>& k, const T& overlap_m,
                               const ContactHistoryOf<T>& h) const {
  const LawExtensions& x = material_.extensions;
  if (!x.any()) return dem::elastic_energy_J<T>(k, overlap_m, h);
  T normal = T(0.5) * k.kn * overlap_m * overlap_m;
  T springs = spring_energy_at_reference_J<T>(k, h);
  if (x.pressure_dependent_stiffness.enabled) {
    // Normal: integral of F_n = F_n delta / (2 + e). Springs: |F|^2 / 2k with the k they had.
    normal = select(h.bond > T(0), normal,
                    normal_force_N<T>(k, overlap_m, h) * overlap_m /
                        (2.0 + x.pressure_dependent_stiffness.exponent));
    springs = springs / select(h.stiffness_scale > T(0), h.stiffness_scale, T(1));
  }
  return normal + springs;
}

inline void ContactLaw::check(const LawExtensions& x) {
  const ContactCohesion& c = x.contact_cohesion;
  if (c.enabled && !(c.normal_strength_Pa >= 0 && c.shear_strength_Pa >= 0 &&
                     std::isfinite(c.normal_strength_Pa) && std::isfinite(c.shear_strength_Pa)))
    throw std::invalid_argument("contact_cohesion: strengths must be finite and >= 0");
  const TwistingResistance& t = x.twisting_resistance;
  if (t.enabled && !(t.beta_t >= 0 && t.eta_t >= 0 && std::isfinite(t.beta_t) && std::isfinite(t.eta_t)))
    throw std::invalid_argument("twisting_resistance: beta_t and eta_t must be finite and >= 0");
  if (x.platen_friction.enabled && !(x.platen_friction.mu_deg >= 0 && x.platen_friction.mu_deg < 90))
    throw std::invalid_argument("platen_friction.mu_deg must be in [0, 90)");
  const PressureDependentStiffness& p = x.pressure_dependent_stiffness;
  if (p.enabled && !(p.exponent >= 0 && p.exponent <= 2 && p.reference_overlap_ratio > 0 &&
                     p.reference_overlap_ratio <= 1))
    throw std::invalid_argument(
        "pressure_dependent_stiffness: exponent must be in [0, 2] and reference_overlap_ratio "
        "in (0, 1]");
}

inline double ContactLaw::max_stiffness_scale(double max_overlap_ratio) const {
  const PressureDependentStiffness& p = material_.extensions.pressure_dependent_stiffness;
  if (!p.enabled) return 1.0;
  // k_n grows with the overlap (e >= 0): its largest value is at the overlap bound. Pairs of
  // unequal spheres reach less (the bound is on the smaller radius, xi on the mean one).
  return std::max(1.0, std::pow(max_overlap_ratio / p.reference_overlap_ratio, p.exponent));
}

}  // namespace dem
