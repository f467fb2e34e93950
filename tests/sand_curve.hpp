#pragma once
// A made-up dense-sand curve for tests that need a measured-like one: q hardens to a peak near
// 3 % axial strain and softens to a residual; eps_v contracts, then dilates. Rows every 0.1 %.
#include <cmath>

#include "dem/curve.hpp"

// `q_scale` multiplies q (a model too stiff or too soft); rows from 0 to `to_strain`.
inline dem::Curve sand_curve(double q_scale = 1.0, double to_strain = 0.15) {
  dem::Curve c;
  for (int k = 0; 0.001 * k <= to_strain + 1e-12; ++k) {
    const double e = 0.001 * k;
    c.axial_strain.push_back(e);
    c.q_kPa.push_back(q_scale * (300 * (e / 0.03) * std::exp(1 - e / 0.03) + 150 * (1 - std::exp(-e / 0.01))));
    c.volumetric_strain.push_back(0.3 * e - 0.4 * e * e / 0.03);
    c.sigma3_kPa.push_back(100);
    c.sigma1_kPa.push_back(100 + c.q_kPa.back());
  }
  return c;
}
