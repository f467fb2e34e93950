#pragma once
// A triaxial response, measured or simulated: one row per recorded increment.
// Sign convention (soil mechanics): compression and contraction positive; strains are fractions.
#include <algorithm>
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

// Each column by the name its files give it (CSV headers, HDF5 datasets, kept runs).
struct CurveColumn {
  const char* name;
  std::vector<double> Curve::*values;
};
inline constexpr CurveColumn kCurveColumns[] = {{"axial_strain", &Curve::axial_strain},
                                                {"volumetric_strain", &Curve::volumetric_strain},
                                                {"q_kPa", &Curve::q_kPa},
                                                {"sigma1_kPa", &Curve::sigma1_kPa},
                                                {"sigma3_kPa", &Curve::sigma3_kPa}};

// The first `rows` rows of `curve` (a shorter column, e.g. an empty one, is kept whole).
inline Curve first_rows(const Curve& curve, std::size_t rows) {
  Curve out;
  for (const auto& [name, column] : kCurveColumns) {
    const std::vector<double>& in = curve.*column;
    (out.*column).assign(in.begin(), in.begin() + static_cast<std::ptrdiff_t>(std::min(rows, in.size())));
  }
  return out;
}

}  // namespace dem
