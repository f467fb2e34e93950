#include "dem/sphere_box.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>
#include <vector>

#include "dem/particles.hpp"

namespace dem {
namespace {

// sqrt(a^2 - b^2), 0 at |b| = a: as a product, which an FMA cannot leave a rounding error of a^2
// in (sqrt of that error would be ~1e-8 of a).
double leg(double a, double b) { return std::sqrt(std::max(0.0, (a - b) * (a + b))); }

// Integral of sqrt(rho^2 - x^2) from 0 to x (|x| <= rho): half a disc's area up to x.
double half_chord_integral(double x, double rho) {
  return 0.5 * (x * leg(rho, x) + rho * rho * std::asin(x / rho));
}

// Area of the disc of radius rho at the origin with x < a and y < b. The chord at x spans
// y in [-s, min(b, s)], s = sqrt(rho^2 - x^2): its length is 2s where s <= b (|x| >= c, only for
// b >= 0), s + b where |x| < c, c = sqrt(rho^2 - b^2).
double disc_quadrant_area(double a, double b, double rho) {
  a = std::clamp(a, -rho, rho);
  b = std::clamp(b, -rho, rho);
  const double c = leg(rho, b);
  auto S = [rho](double x) { return half_chord_integral(x, rho); };
  double area = 0;
  if (b >= 0) {
    area += 2 * (S(std::min(a, -c)) - S(-rho));
    if (a > c) area += 2 * (S(a) - S(c));
  }
  if (a > -c) {
    const double u = std::min(a, c);
    area += S(u) - S(-c) + b * (u + c);
  }
  return area;
}

// Area of the disc of radius rho at (0, 0) inside [x0, x1] x [y0, y1] (relative to its centre).
double disc_in_rectangle_area(double x0, double x1, double y0, double y1, double rho) {
  if (rho <= 0) return 0;
  return disc_quadrant_area(x1, y1, rho) - disc_quadrant_area(x0, y1, rho) -
         disc_quadrant_area(x1, y0, rho) + disc_quadrant_area(x0, y0, rho);
}

// Tanh-sinh quadrature on [-1, 1]: nodes tanh(pi/2 sinh(u)) at u = k h, |k| <= kSteps. It
// converges fast through the pieces' end points, where the cut area goes as a power 3/2 of the
// distance (Gauss-Legendre with 8 points missed a cap by 1e-4 of the sphere).
constexpr double kStep = 1.0 / 8;
constexpr int kSteps = 24;

struct TanhSinhNode {
  double t, weight;
};

// The rule's nodes and weights, computed once (the same doubles a per-call loop gives).
const std::array<TanhSinhNode, 2 * kSteps + 1>& tanh_sinh_nodes() {
  static const auto nodes = [] {
    std::array<TanhSinhNode, 2 * kSteps + 1> n{};
    for (int k = -kSteps; k <= kSteps; ++k) {
      const double u = k * kStep, s = std::numbers::pi / 2 * std::sinh(u);
      n[k + kSteps] = {std::tanh(s), std::numbers::pi / 2 * std::cosh(u) / (std::cosh(s) * std::cosh(s))};
    }
    return n;
  }();
  return nodes;
}

template <class F>
double tanh_sinh(double mid, double half, const F& f) {
  double sum = 0;
  for (const TanhSinhNode& n : tanh_sinh_nodes()) sum += n.weight * f(mid + half * n.t);
  return sum * kStep * half;
}

}  // namespace

double sphere_in_box_m3(const Vec3& centre, double radius_m, const Vec3& low, const Vec3& high) {
  const double r = radius_m;
  Vec3 lo = low - centre, hi = high - centre;
  bool inside = true;
  for (int k = 0; k < 3; ++k) {
    if (hi[k] <= -r || lo[k] >= r || hi[k] <= lo[k]) return 0;
    inside = inside && lo[k] <= -r && hi[k] >= r;
  }
  if (inside) return sphere_volume_m3(r);
  // The cut area A(z) is smooth between the heights where the section's circle meets an edge
  // or a corner of the rectangle: split there, and integrate each piece by tanh-sinh.
  const double z0 = std::max(lo[2], -r), z1 = std::min(hi[2], r);
  std::vector<double> cuts = {z0, z1};
  auto add_cut_at_distance = [&](double d) {
    if (d >= r) return;
    const double z = leg(r, d);
    for (double zc : {-z, z})
      if (zc > z0 && zc < z1) cuts.push_back(zc);
  };
  for (double dx : {lo[0], hi[0]}) {
    add_cut_at_distance(std::abs(dx));
    for (double dy : {lo[1], hi[1]}) add_cut_at_distance(std::hypot(dx, dy));
  }
  for (double dy : {lo[1], hi[1]}) add_cut_at_distance(std::abs(dy));
  std::sort(cuts.begin(), cuts.end());
  double volume = 0;
  for (std::size_t p = 0; p + 1 < cuts.size(); ++p) {
    const double half = 0.5 * (cuts[p + 1] - cuts[p]), mid = 0.5 * (cuts[p + 1] + cuts[p]);
    if (half <= 0) continue;
    volume += tanh_sinh(mid, half, [&](double z) {
      return disc_in_rectangle_area(lo[0], hi[0], lo[1], hi[1], leg(r, z));
    });
  }
  return volume;
}

}  // namespace dem
