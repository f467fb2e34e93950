#pragma once
// The volume of a sphere inside an axis-aligned box, for the porosity of a region that cuts
// through spheres (dem::core_porosity).
#include "dem/vec.hpp"

namespace dem {

// Volume of the sphere (centre, radius_m) inside [low, high]: the area of each horizontal
// section inside the box in closed form, integrated along z by quadrature (to ~1e-12 of the
// sphere, tests/dem/test_sphere_box.cpp).
double sphere_in_box_m3(const Vec3& centre, double radius_m, const Vec3& low, const Vec3& high);

}  // namespace dem
