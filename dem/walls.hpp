#pragma once
// Six axis-aligned planar walls bounding a box. Wall w = 2*axis + side: side 0 is the wall at the
// low end of the axis (inward normal +e_axis), side 1 at the high end (inward normal -e_axis).
#include <array>

#include "dem/vec.hpp"

namespace dem {

enum class WallControl {
  fixed,     // does not move
  velocity,  // moves at velocity_m_s along +e_axis
  servo      // moves so that its normal stress approaches target_stress_Pa
};

struct Wall {
  int axis = 0;
  int side = 0;                // 0: low end, 1: high end
  double position_m = 0;       // coordinate along axis
  WallControl control = WallControl::fixed;
  double velocity_m_s = 0;     // used for WallControl::velocity; for servo, the last velocity
  double servo_integral_m_s = 0;  // integral term of the PI servo
  double target_stress_Pa = 0;
  // Measured at the last step:
  double normal_force_N = 0;   // compressive force the particles exert on the wall
  Vec3 force_N = Vec3::Zero(); // full force on the wall (shear included with wall friction)
  double contact_stiffness_N_m = 0;  // sum of k_n over its contacts, for the servo
  int contacts = 0;

  double inward_sign() const { return side == 0 ? 1.0 : -1.0; }
};

struct ServoSettings {
  double gain = 0.5;               // fraction of the force error corrected per step [-]
  double integral_gain = 2e-3;     // per step; removes the lag of a wall that must keep moving
  double max_speed_m_s = 0;        // cap on servo wall speed; must be set (> 0) by the caller
};

// PI servo: the proportional part moves the wall by gain * error / k_contacts per step (the
// displacement that would cancel the error if the contacts were the only compliance); the
// integral part accumulates it so that a steadily moving wall (dilation) has no steady error.
// Returns the outward speed [m/s]; `integral_m_s` is the servo's memory.
inline double servo_outward_speed(double error_N, double contact_stiffness_N_m, double dt_s,
                                  const ServoSettings& s, double& integral_m_s) {
  if (contact_stiffness_N_m <= 0) {  // not touching: close in (or open) at full speed
    integral_m_s = 0;
    return error_N > 0 ? s.max_speed_m_s : -s.max_speed_m_s;
  }
  const double proportional = s.gain * error_N / contact_stiffness_N_m / dt_s;
  integral_m_s += s.integral_gain * proportional;
  if (integral_m_s > s.max_speed_m_s) integral_m_s = s.max_speed_m_s;
  if (integral_m_s < -s.max_speed_m_s) integral_m_s = -s.max_speed_m_s;
  const double v = proportional + integral_m_s;
  return v > s.max_speed_m_s ? s.max_speed_m_s : (v < -s.max_speed_m_s ? -s.max_speed_m_s : v);
}

class WallBox {
 public:
  std::array<Wall, 6> walls;
  ServoSettings servo;
  double friction_tan = 0;         // wall friction coefficient, 0 = frictionless (default)

  WallBox() {
    for (int w = 0; w < 6; ++w) {
      walls[w].axis = w / 2;
      walls[w].side = w % 2;
    }
  }
  static constexpr int index(int axis, int side) { return 2 * axis + side; }
  Wall& low(int axis) { return walls[index(axis, 0)]; }
  Wall& high(int axis) { return walls[index(axis, 1)]; }
  const Wall& low(int axis) const { return walls[index(axis, 0)]; }
  const Wall& high(int axis) const { return walls[index(axis, 1)]; }

  double length_m(int axis) const { return high(axis).position_m - low(axis).position_m; }
  double volume_m3() const { return length_m(0) * length_m(1) * length_m(2); }
  // Area of the walls normal to `axis` in the current box [m^2].
  double area_m2(int axis) const { return length_m((axis + 1) % 3) * length_m((axis + 2) % 3); }
  // Mean normal stress on the two walls normal to `axis` [Pa].
  double stress_Pa(int axis) const {
    return 0.5 * (low(axis).normal_force_N + high(axis).normal_force_N) / area_m2(axis);
  }
};

}  // namespace dem
