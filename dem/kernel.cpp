#include "dem/kernel.hpp"

#include <omp.h>

#include <stdexcept>

#include "dem/contact_batch.hpp"

namespace dem {
using namespace detail;

FixedContactKernel::FixedContactKernel(const Simulation& sim)
    : particles_(sim.particles()),
      law_(sim.law()),
      dt_(sim.time_step_s()),
      damping_(sim.settings().damping) {
  if (law_.extensions().any())
    throw std::invalid_argument("FixedContactKernel: the kernel runs the base law; "
                                "the law's extensions must be off");
  const Particles& p = particles_;
  const PairList& pl = sim.pairs();
  for (std::size_t q = 0; q < pl.size(); ++q) {
    if (pair_geometry(p, pl.a[q], pl.b[q]).overlap_m <= 0) continue;
    a_.push_back(pl.a[q]);
    b_.push_back(pl.b[q]);
    history_.push_back(pl.history[q]);
  }
  // Slots as the engine orders a sphere's contributions: its contacts as a (by b), then as b
  // (by a).
  const std::size_t n = p.size(), m = a_.size();
  std::vector<std::int64_t> as_a(n + 1, 0), as_b(n + 1, 0);
  for (std::size_t c = 0; c < m; ++c) {
    ++as_a[a_[c] + 1];
    ++as_b[b_[c] + 1];
  }
  slot_begin_.assign(n + 1, 0);
  for (std::size_t i = 0; i < n; ++i) slot_begin_[i + 1] = slot_begin_[i] + as_a[i + 1] + as_b[i + 1];
  std::vector<std::int64_t> next_a(n), next_b(n);
  for (std::size_t i = 0; i < n; ++i) {
    next_a[i] = slot_begin_[i];
    next_b[i] = slot_begin_[i] + as_a[i + 1];
  }
  slots_.resize(m);
  for (std::size_t c = 0; c < m; ++c)
    slots_[c] = {std::int32_t(next_a[a_[c]]++), std::int32_t(next_b[b_[c]]++)};
  contributions_.resize(2 * m);
  inv_mass_.resize(n);
  inv_inertia_.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    inv_mass_[i] = 1.0 / p.mass[i];
    inv_inertia_[i] = 1.0 / p.inertia[i];
  }
}

DEMCAL_FLATTEN void FixedContactKernel::step() {
  Particles& p = particles_;
  const Vec3* x = p.position.data();
  const Vec3* v = p.velocity.data();
  const Vec3* w = p.angular_velocity.data();
  const double* r = p.radius.data();
  ContactHistory* hist = history_.data();
  ContactContribution* to = contributions_.data();
  const std::int64_t m = std::int64_t(a_.size()), n = std::int64_t(p.size());
  const double dt = dt_, lambda = damping_;
#pragma omp parallel
  {
    const auto [c_begin, c_end] = thread_slice(m);
    for (std::int64_t k = c_begin; k < c_end; k += kLanes) {
      LaneIndex q, a, b, slot_a, slot_b;
      for (int l = 0; l < kLanes; ++l) {
        q[l] = std::int32_t(std::min<std::int64_t>(k + l, c_end - 1));
        a[l] = a_[q[l]];
        b[l] = b_[q[l]];
        slot_a[l] = slots_[q[l]][0];
        slot_b[l] = slots_[q[l]][1];
      }
      const PairBatch res = evaluate_pair_batch<false>(law_, dt, x, v, w, r, hist, q, a, b);
      scatter(-res.force_b, res.torque_a, res.half_dissipated, to, slot_a);
      scatter(res.force_b, res.torque_b, res.half_dissipated, to, slot_b);
    }
#pragma omp barrier
    const auto [i_begin, i_end] = thread_slice(n);
    for (std::int64_t i = i_begin; i < i_end; ++i) {
      Pack force(0.0), torque(0.0);
      for (std::int64_t s = slot_begin_[i]; s < slot_begin_[i + 1]; ++s) {
        force += Pack(to[s].value.data(), std::experimental::vector_aligned);
        torque += Pack(to[s].value.data() + 4, std::experimental::vector_aligned);
      }
      advance_sphere(p, i, force, torque, inv_mass_[i], inv_inertia_[i], dt, dt, lambda);
    }
  }
}

}  // namespace dem
