// The volume of a sphere inside a box against closed forms (halves, quarters, eighths, caps)
// and against a midpoint sum of its vertical chords, which shares no code with it.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>

#include "dem/particles.hpp"
#include "dem/sphere_box.hpp"

namespace dem {
namespace {

constexpr double kR = 1e-3;
const Vec3 kCentre(0.4e-3, -0.2e-3, 0.7e-3);
constexpr double kFar = 1.0;  // a face far beyond the sphere

double inside(const Vec3& low_offset, const Vec3& high_offset) {
  return sphere_in_box_m3(kCentre, kR, kCentre + low_offset, kCentre + high_offset);
}

double cap_m3(double height_m) { return std::numbers::pi * height_m * height_m * (3 * kR - height_m) / 3; }

TEST(SphereInBox, AWholeSphereHalvesQuartersAndEighthsAtItsCentre) {
  const double v = sphere_volume_m3(kR);
  const Vec3 far(kFar, kFar, kFar), zero(0, 0, 0);
  EXPECT_DOUBLE_EQ(inside(-far, far), v);
  for (int axis = 0; axis < 3; ++axis) {
    Vec3 high = far;
    high[axis] = 0;
    EXPECT_NEAR(inside(-far, high), v / 2, 1e-12 * v) << "face normal to axis " << axis;
  }
  EXPECT_NEAR(inside(-far, Vec3(0, 0, kFar)), v / 4, 1e-12 * v) << "edge along z";
  EXPECT_NEAR(inside(Vec3(-kFar, 0, -kFar), Vec3(kFar, kFar, 0)), v / 4, 1e-12 * v) << "edge along x";
  EXPECT_NEAR(inside(zero, far), v / 8, 1e-12 * v) << "corner";
  EXPECT_NEAR(inside(-far, zero), v / 8, 1e-12 * v) << "the opposite corner";
}

TEST(SphereInBox, OneFaceThroughTheSphereLeavesItLessACap) {
  const double v = sphere_volume_m3(kR);
  const Vec3 far(kFar, kFar, kFar);
  for (const double d : {-0.9 * kR, -0.3 * kR, 0.25 * kR, 0.8 * kR}) {
    for (int axis = 0; axis < 3; ++axis) {
      Vec3 high = far;
      high[axis] = d;  // the face at d from the centre: the cap beyond it is r - d high
      EXPECT_NEAR(inside(-far, high), v - cap_m3(kR - d), 1e-12 * v) << "d " << d << " axis " << axis;
    }
  }
  EXPECT_EQ(inside(Vec3(-kFar, -kFar, kR), far), 0) << "a box beyond the sphere";
  EXPECT_EQ(inside(Vec3(0, 0, 0), Vec3(0, kFar, kFar)), 0) << "a box of no width";
}

// sum over a fine (x, y) grid of the sphere's vertical chord clipped to [low z, high z].
double chord_sum_m3(const Vec3& lo, const Vec3& hi) {
  const int n = 2000;
  const double x0 = std::max(lo[0], -kR), x1 = std::min(hi[0], kR);
  const double y0 = std::max(lo[1], -kR), y1 = std::min(hi[1], kR);
  const double dx = (x1 - x0) / n, dy = (y1 - y0) / n;
  double v = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < n; ++j) {
      const double x = x0 + (i + 0.5) * dx, y = y0 + (j + 0.5) * dy;
      const double h2 = kR * kR - x * x - y * y;
      if (h2 <= 0) continue;
      const double h = std::sqrt(h2);
      v += std::max(0.0, std::min(hi[2], h) - std::max(lo[2], -h)) * dx * dy;
    }
  return v;
}

TEST(SphereInBox, BoxesThatCutEdgesAndCornersMatchASumOfChords) {
  const double v = sphere_volume_m3(kR);
  const Vec3 boxes[][2] = {
      {Vec3(-0.3, -2, -2), Vec3(2, 0.5, 2)},          // an edge along z
      {Vec3(-2, 0.2, -0.6), Vec3(2, 2, 0.9)},         // an edge along x and the opposite face
      {Vec3(0.3, -0.4, 0.1), Vec3(2, 0.45, 0.8)},     // a corner and more
      {Vec3(-0.7, -0.7, -0.7), Vec3(0.7, 0.7, 0.7)},  // a cube inside the sphere's bounds
      {Vec3(0.6, 0.6, -2), Vec3(2, 2, 2)},            // an edge that only just cuts it
  };
  for (const auto& box : boxes) {
    const Vec3 lo = box[0] * kR, hi = box[1] * kR;
    EXPECT_NEAR(inside(lo, hi), chord_sum_m3(lo, hi), 2e-5 * v)
        << "box (" << box[0].transpose() << ") to (" << box[1].transpose() << ")";
  }
}

}  // namespace
}  // namespace dem
