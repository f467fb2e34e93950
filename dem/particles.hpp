#pragma once
// Spheres in structure-of-arrays: one vector per quantity, index = particle.
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <numbers>
#include <vector>

#include "dem/vec.hpp"

namespace dem {

// Volume of a sphere of radius r [m^3].
inline double sphere_volume_m3(double r) { return 4.0 / 3.0 * std::numbers::pi * r * r * r; }

struct Particles {
  std::vector<Vec3> position;          // [m]
  std::vector<Vec3> velocity;          // [m/s], at the half step (leapfrog)
  std::vector<Vec3> angular_velocity;  // [rad/s], at the half step
  std::vector<Vec3> force;             // resultant of the last step [N]
  std::vector<Vec3> torque;            // resultant of the last step [N m]
  std::vector<Vec3> rotation;          // accumulated rotation vector, integral of w dt [rad]
  std::vector<double> radius;          // [m]
  std::vector<double> mass;            // [kg]
  std::vector<double> inertia;         // moment of inertia 2/5 m r^2 [kg m^2]
  std::vector<double> dissipated_J;    // energy dissipated at this particle (contacts, damping)
  std::vector<std::int64_t> id;        // stable identity across reordering

  std::size_t size() const { return radius.size(); }
  double max_radius_m() const {
    double r = 0;
    for (double x : radius) r = std::max(r, x);
    return r;
  }

  void add(const Vec3& x, double radius_m, double density_kg_m3) {
    const double m = density_kg_m3 * 4.0 / 3.0 * std::numbers::pi * radius_m * radius_m * radius_m;
    id.push_back(static_cast<std::int64_t>(size()));
    position.push_back(x);
    velocity.push_back(Vec3::Zero());
    angular_velocity.push_back(Vec3::Zero());
    force.push_back(Vec3::Zero());
    torque.push_back(Vec3::Zero());
    rotation.push_back(Vec3::Zero());
    radius.push_back(radius_m);
    mass.push_back(m);
    inertia.push_back(0.4 * m * radius_m * radius_m);
    dissipated_J.push_back(0.0);
  }

  // Reorders every array by `order` (new index k holds old particle order[k]).
  void permute(const std::vector<std::size_t>& order) {
    auto apply = [&](auto& v) {
      auto copy = v;
      for (std::size_t k = 0; k < order.size(); ++k) v[k] = copy[order[k]];
    };
    apply(position); apply(velocity); apply(angular_velocity); apply(force); apply(torque);
    apply(rotation); apply(radius); apply(mass); apply(inertia); apply(dissipated_J); apply(id);
  }
};

}  // namespace dem
