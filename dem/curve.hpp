#pragma once
// A triaxial response, measured or simulated: one row per recorded increment.
// Sign convention (soil mechanics): compression and contraction positive; strains are fractions.
#include <cstddef>
#include <vector>

namespace dem {

struct Curve {
  std::vector<double> axial_strain;       // eps_a = (H0 - H) / H0
  std::vector<double> volumetric_strain;  // eps_v = (V0 - V) / V0, dilation negative
  std::vector<double> q_kPa;              // deviator sigma1 - sigma3
  std::vector<double> sigma1_kPa;         // may be empty for measured data without it
  std::vector<double> sigma3_kPa;         // may be empty for measured data without it

  std::size_t size() const { return axial_strain.size(); }
};

}  // namespace dem
