#pragma once
// The engine's contact batches: kLanes contacts evaluated together, one per SIMD lane, with the
// moves of whole records (a sphere's Vec3, a contact's history, a contribution) between memory
// and packs. Shared by the engine's pass (simulation.cpp) and the bare kernel (kernel.cpp), so
// both run the same law with the same arithmetic. Internal to dem/.
#include <algorithm>
#include <array>
#include <cstdint>
#include <omp.h>
#if defined(__AVX2__)
#include <immintrin.h>
#endif

#include "dem/contact_law.hpp"
#include "dem/simulation.hpp"

namespace dem::detail {

// Kinematics of a contact between sphere a (lever arm la along n) and b (arm lb along -n), for
// one contact (T = double) or a batch of them (T = Pack).
template <class T>
ContactKinematicsOf<T> contact_kinematics(const VectorOf<T>& n, const T& overlap,
                                          const VectorOf<T>& va, const VectorOf<T>& wa,
                                          const T& la, const VectorOf<T>& vb,
                                          const VectorOf<T>& wb, const T& lb) {
  ContactKinematicsOf<T> k;
  k.normal = n;
  k.overlap_m = overlap;
  const VectorOf<T> v_rel = (vb - lb * cross(wb, n)) - (va + la * cross(wa, n));
  k.tangential_velocity = v_rel - dot(v_rel, n) * n;
  const VectorOf<T> w_rel = wb - wa;
  const T twist = dot(w_rel, n);
  k.rolling_velocity = w_rel - twist * n;
  k.twist_velocity_rad_s = twist;
  k.spin_rad_s = 0.5 * dot(wa + wb, n);
  return k;
}

// kLanes contacts are evaluated together, one per lane. The last batch of a list is padded
// with its last contact: the padding lanes compute the same values, and write them again.
inline constexpr int kLanes = int(Pack::size());
using LaneIndex = std::array<std::int32_t, kLanes>;

// ---- Records in memory <-> packs --------------------------------------------------------------
// A batch moves whole records per lane (a sphere's Vec3, a contact's history, a contribution):
// lane l's record is the row l of a block of fields, and a block of 4 x 4 doubles is transposed in
// registers rather than moved one double at a time.
template <int N> using Fields = std::array<Pack, N>;
using RecordPointers = std::array<double*, kLanes>;

#if defined(__AVX2__)
static_assert(kLanes == 4, "the AVX2 record transposes are 4 x 4");
inline void transpose(__m256d& r0, __m256d& r1, __m256d& r2, __m256d& r3) {
  const __m256d t0 = _mm256_unpacklo_pd(r0, r1), t1 = _mm256_unpackhi_pd(r0, r1);
  const __m256d t2 = _mm256_unpacklo_pd(r2, r3), t3 = _mm256_unpackhi_pd(r2, r3);
  r0 = _mm256_permute2f128_pd(t0, t2, 0x20);
  r1 = _mm256_permute2f128_pd(t1, t3, 0x20);
  r2 = _mm256_permute2f128_pd(t0, t2, 0x31);
  r3 = _mm256_permute2f128_pd(t1, t3, 0x31);
}
// The first n (1 to 4) doubles at p; no read beyond them.
template <int n> __m256d load_first(const double* p) {
  if constexpr (n == 4) {
    return _mm256_loadu_pd(p);
  } else {
    return _mm256_maskload_pd(p, _mm256_setr_epi64x(-1, n > 1 ? -1 : 0, n > 2 ? -1 : 0, 0));
  }
}
// Fields [F, N) of each lane's record, four at a time.
template <int N, int F = 0>
inline void load_records(const RecordPointers& record, Fields<N>& out) {
  if constexpr (F < N) {
    constexpr int n = std::min(4, N - F);
    __m256d r[4] = {load_first<n>(record[0] + F), load_first<n>(record[1] + F),
                    load_first<n>(record[2] + F), load_first<n>(record[3] + F)};
    transpose(r[0], r[1], r[2], r[3]);
    for (int k = 0; k < n; ++k) out[F + k] = Pack(r[k]);
    load_records<N, F + 4>(record, out);
  }
}
template <int N>
Fields<N> load_records(const RecordPointers& record) {
  Fields<N> out;
  load_records<N, 0>(record, out);
  return out;
}
template <int N, int F = 0>
inline void store_records(const Fields<N>& in, const RecordPointers& record) {
  if constexpr (F < N) {
    constexpr int n = std::min(4, N - F);
    __m256d r[4];
    for (int k = 0; k < 4; ++k) r[k] = k < n ? static_cast<__m256d>(in[F + k]) : _mm256_setzero_pd();
    transpose(r[0], r[1], r[2], r[3]);
    for (int l = 0; l < 4; ++l) {
      const __m128d low = _mm256_castpd256_pd128(r[l]);
      if constexpr (n == 4) {
        _mm256_storeu_pd(record[l] + F, r[l]);
      } else if constexpr (n == 1) {
        _mm_store_sd(record[l] + F, low);
      } else {
        _mm_storeu_pd(record[l] + F, low);
        if constexpr (n == 3) _mm_store_sd(record[l] + F + 2, _mm256_extractf128_pd(r[l], 1));
      }
    }
    store_records<N, F + 4>(in, record);
  }
}
#else
template <int N>
Fields<N> load_records(const RecordPointers& record) {
  Fields<N> out;
  for (int f = 0; f < N; ++f) out[f] = Pack([&](auto l) { return record[l][f]; });
  return out;
}
template <int N>
inline void store_records(const Fields<N>& in, const RecordPointers& record) {
  for (int l = 0; l < kLanes; ++l)
    for (int f = 0; f < N; ++f) record[l][f] = in[f][l];
}
#endif

// One Vec3 in lanes 0-2 of a pack (lane 3 is 0), and back.
#if defined(__AVX2__)
inline Pack load_vector(const Vec3& v) { return Pack(load_first<3>(v.data())); }
inline void store_vector(Vec3& v, const Pack& p) {
  const __m256d m = static_cast<__m256d>(p);
  _mm_storeu_pd(v.data(), _mm256_castpd256_pd128(m));
  _mm_store_sd(v.data() + 2, _mm256_extractf128_pd(m, 1));
}
#else
inline Pack load_vector(const Vec3& v) { return Pack([&](auto l) { return l < 3 ? v[l] : 0.0; }); }
inline void store_vector(Vec3& v, const Pack& p) {
  for (int c = 0; c < 3; ++c) v[c] = p[c];
}
#endif

// The Vec3 of each lane's particle, as packs.
inline PackVec3 gather(const Vec3* v, const LaneIndex& index) {
  RecordPointers record;
  for (int l = 0; l < kLanes; ++l) record[l] = const_cast<double*>(v[index[l]].data());
  const Fields<3> f = load_records<3>(record);
  return {f[0], f[1], f[2]};
}
inline Pack gather(const double* v, const LaneIndex& index) {
  return Pack([&](auto lane) { return v[index[lane]]; });
}

// A contact's history is 12 doubles: shear force, rolling moment, normal (the base law's 9),
// then twist moment, stiffness scale and bond (the extensions'). The base law moves only the
// first 9, so the extensions cost it no bandwidth but the larger stride.
static_assert(sizeof(ContactHistory) == 12 * sizeof(double));
inline constexpr int kBaseHistoryFields = 9, kHistoryFields = 12;
inline RecordPointers history_records(ContactHistory* h, const LaneIndex& index) {
  RecordPointers record;
  for (int l = 0; l < kLanes; ++l) record[l] = reinterpret_cast<double*>(&h[index[l]]);
  return record;
}
template <bool Extended>
ContactHistoryOf<Pack> gather(ContactHistory* h, const LaneIndex& index) {
  constexpr int N = Extended ? kHistoryFields : kBaseHistoryFields;
  const Fields<N> f = load_records<N>(history_records(h, index));
  ContactHistoryOf<Pack> out{{f[0], f[1], f[2]}, {f[3], f[4], f[5]}, {f[6], f[7], f[8]}};
  if constexpr (Extended) {
    out.twist_moment = f[9];
    out.stiffness_scale = f[10];
    out.bond = f[11];
  }
  return out;
}
template <bool Extended>
inline void scatter(const ContactHistoryOf<Pack>& in, ContactHistory* h, const LaneIndex& index) {
  if constexpr (Extended) {
    const Fields<kHistoryFields> f = {
        in.shear_force.x,    in.shear_force.y,    in.shear_force.z, in.rolling_moment.x,
        in.rolling_moment.y, in.rolling_moment.z, in.normal.x,      in.normal.y,
        in.normal.z,         in.twist_moment,     in.stiffness_scale, in.bond};
    store_records<kHistoryFields>(f, history_records(h, index));
  } else {
    const Fields<kBaseHistoryFields> f = {in.shear_force.x,    in.shear_force.y,    in.shear_force.z,
                                          in.rolling_moment.x, in.rolling_moment.y, in.rolling_moment.z,
                                          in.normal.x,         in.normal.y,         in.normal.z};
    store_records<kBaseHistoryFields>(f, history_records(h, index));
  }
}
// Writes force, torque and dissipated energy to each lane's contribution.
inline void scatter(const PackVec3& force, const PackVec3& torque, const Pack& dissipated_J,
             ContactContribution* to, const LaneIndex& slot) {
  RecordPointers record;
  for (int l = 0; l < kLanes; ++l) record[l] = to[slot[l]].value.data();
  store_records<8>({force.x, force.y, force.z, dissipated_J, torque.x, torque.y, torque.z, Pack(0.0)},
                   record);
}

// This thread's fixed share [begin, end) of n items.
inline std::array<std::int64_t, 2> thread_slice(std::int64_t n) {
  const std::int64_t threads = omp_get_num_threads(), thread = omp_get_thread_num();
  return {n * thread / threads, n * (thread + 1) / threads};
}
// The law on a batch of contacts, as the pair and wall passes share it: `released` is the energy
// left in the springs of each lane's last step (booked as dissipated where the contact opens).
template <bool Extended>
ContactResultOf<Pack> evaluate_batch(const ContactLaw& law, const PairStiffnessOf<Pack>& stiffness,
                                     const ContactKinematicsOf<Pack>& kin, double dt,
                                     ContactHistoryOf<Pack>& h, Pack& released) {
  if constexpr (Extended) {
    released = select(squared_norm(h.normal) > 0.0, law.elastic_energy_J(stiffness, Pack(0.0), h),
                      Pack(0.0));
    return law.evaluate(stiffness, kin, dt, h);
  } else {
    released = select(squared_norm(h.normal) > 0.0, elastic_energy_J(stiffness, Pack(0.0), h),
                      Pack(0.0));
    return law.evaluate_base(stiffness, kin, dt, h);
  }
}

// Clears the springs of the lanes not `kept` (a contact that opened starts anew).
template <bool Extended>
void keep_springs(const Pack::mask_type& kept, ContactHistoryOf<Pack>& h) {
  h.shear_force = select(kept, h.shear_force, zero_vector<Pack>());
  h.rolling_moment = select(kept, h.rolling_moment, zero_vector<Pack>());
  h.normal = select(kept, h.normal, zero_vector<Pack>());
  if constexpr (Extended) {
    h.twist_moment = select(kept, h.twist_moment, Pack(0.0));
    h.stiffness_scale = select(kept, h.stiffness_scale, Pack(0.0));
    h.bond = select(kept, h.bond, Pack(0.0));
  }
}

// ---- One batch of sphere pairs ---------------------------------------------------------------
// What a batch of pairs gives its spheres: a gets -force_b and torque_a, b force_b and torque_b,
// each half the dissipated energy.
struct PairBatch {
  PackVec3 force_b, torque_a, torque_b;
  Pack half_dissipated;
  Pack overlap, r_min;  // for the engine's stability bound
  // Extended: the overlap the next step will see if the spheres keep their velocities (for the
  // adaptive step, which must shorten before a closing contact outgrows it); else = overlap.
  Pack overlap_next;
};
// The law on the pairs q (spheres a, b), kLanes at a time: their kinematics from the spheres'
// state, the law (base or extended), their springs written back. Every pair is evaluated; those
// not in contact have their springs cleared and contribute nothing, but the energy left in the
// springs of a contact that opens, which is booked as dissipated.
template <bool Extended>
PairBatch evaluate_pair_batch(const ContactLaw& law, double dt, const Vec3* x, const Vec3* v,
                              const Vec3* w, const double* r, ContactHistory* hist,
                              const LaneIndex& q, const LaneIndex& a, const LaneIndex& b) {
  const PackVec3 d = gather(x, b) - gather(x, a);
  const Pack r_a = gather(r, a), r_b = gather(r, b);
  const Pack dist2 = squared_norm(d), reach = r_a + r_b;
  ContactHistoryOf<Pack> h = gather<Extended>(hist, q);
  const Pack::mask_type geometric = dist2 < reach * reach;
  // A bonded pair stays in contact (in tension) until its bond breaks.
  const Pack::mask_type touching = Extended ? geometric || h.bond > 0.0 : geometric;
  const Pack dist = std::experimental::sqrt(dist2);
  const PackVec3 n = (1.0 / dist) * d;
  const Pack overlap = select(touching, reach - dist, Pack(0.0));
  const Pack la = r_a - 0.5 * overlap, lb = r_b - 0.5 * overlap;
  ContactKinematicsOf<Pack> kin = contact_kinematics<Pack>(
      n, overlap, gather(v, a), gather(w, a), la, gather(v, b), gather(w, b), lb);
  kin.tangential_velocity = select(touching, kin.tangential_velocity, zero_vector<Pack>());
  kin.rolling_velocity = select(touching, kin.rolling_velocity, zero_vector<Pack>());
  if constexpr (Extended) kin.twist_velocity_rad_s = select(touching, kin.twist_velocity_rad_s, Pack(0.0));
  const PairStiffnessOf<Pack> stiffness = law.pair(r_a, r_b);
  Pack released;
  const ContactResultOf<Pack> res =
      evaluate_batch<Extended>(law, stiffness, kin, dt, h, released);
  // Springs survive while the pair touches (or, bonded, holds together).
  keep_springs<Extended>(Extended ? geometric || h.bond > 0.0 : touching, h);
  const PackVec3 force_b = select(touching, res.force_on_b, zero_vector<Pack>());
  // Torques: the shear force acts at the contact point; the rolling moment directly.
  const PackVec3 arm_moment = cross(n, h.shear_force);
  PackVec3 moment_b = h.rolling_moment;
  if constexpr (Extended) moment_b += h.twist_moment * n;  // twisting: along the normal
  const PackVec3 torque_a = -(la * arm_moment) - moment_b;
  const PackVec3 torque_b = moment_b - lb * arm_moment;
  const Pack half_dissipated = 0.5 * select(touching, res.dissipated_J, released);
  scatter<Extended>(h, hist, q);
  Pack overlap_next = overlap;
  if constexpr (Extended) overlap_next = (reach - dist) - dt * dot(gather(v, b) - gather(v, a), n);
  return {force_b, torque_a, torque_b, half_dissipated, overlap,
          std::experimental::min(r_a, r_b), overlap_next};
}

// ---- One sphere's motion ---------------------------------------------------------------------
struct AdvancedSphere {
  Pack x, v, w;  // new position and half-step velocities, (x, y, z, -)
};
// Advances sphere i from the sum of its contributions, `force` = (force, dissipated energy) and
// `torque` = (torque, 0): stores the resultants (before damping), applies Cundall damping per
// component against the sign of the mid-step velocity, then the leapfrog update. The velocity
// is kicked over `kick_dt`, the mean of the last step and this one (= dt for a fixed step:
// a kick over the new step alone would make or lose energy at every change), and the position
// drifts over this step's `dt`.
inline AdvancedSphere advance_sphere(Particles& p, std::int64_t i, Pack force, Pack torque,
                                     double inv_m, double inv_inertia, double kick_dt, double dt,
                                     double lambda) {
  const Pack::mask_type xyz = Pack([](auto l) { return double(l); }) < 3.0;  // lanes 0-2
  double dissipated = force[3];
  force = select(xyz, force, Pack(0.0));
  store_vector(p.force[i], force);
  store_vector(p.torque[i], torque);
  Pack v = load_vector(p.velocity[i]), w = load_vector(p.angular_velocity[i]);
  if (lambda > 0) {
    const Pack vc = v + 0.5 * kick_dt * force * inv_m;
    const Pack wc = w + 0.5 * kick_dt * torque * inv_inertia;
    const Pack df = -lambda * force * select(force * vc > 0.0, Pack(1.0), Pack(-1.0));
    const Pack dtq = -lambda * torque * select(torque * wc > 0.0, Pack(1.0), Pack(-1.0));
    force += df;
    torque += dtq;
    const Pack damping_work = -(df * vc + dtq * wc) * kick_dt;
    dissipated = ((dissipated + damping_work[0]) + damping_work[1]) + damping_work[2];
  }
  v += (kick_dt * inv_m) * force;
  w += (kick_dt * inv_inertia) * torque;
  const Pack x = load_vector(p.position[i]) + dt * v;
  store_vector(p.velocity[i], v);
  store_vector(p.angular_velocity[i], w);
  store_vector(p.position[i], x);
  store_vector(p.rotation[i], load_vector(p.rotation[i]) + dt * w);
  p.dissipated_J[i] += dissipated;
  return {x, v, w};
}

}  // namespace dem::detail
