#pragma once
// Designs of experiments over a ParameterSpace. Every design is a list of full-length points in
// unit coordinates (ParameterSpace::to_physical maps them to run inputs); fixed dimensions sit at
// their fixed value in every point. All designs are deterministic functions of their arguments.
//  - Latin hypercube, maximin: each free dimension cut into n equal strata, one point per stratum;
//    among many random hypercubes and then coordinate swaps, keep the one maximising
//    d_min = min_{i<j} ||u_i - u_j||_2 (Johnson, Moore & Ylvisaker 1990).
//  - Sobol: Gray-code Sobol sequence with Joe & Kuo (2008) direction numbers (new-joe-kuo-6.21201),
//    first free dimension = van der Corput; the origin (point 0) is skipped.
//  - One at a time: the base point, then each free parameter at k levels evenly spaced in unit
//    coordinates (log-spaced for log dimensions) with the others at the base.
#include <cstddef>
#include <cstdint>
#include <vector>

#include "surrogate/parameter_space.hpp"

namespace surrogate {

using UnitPoint = std::vector<double>;  // one coordinate per dimension, each in [0, 1]

struct LatinHypercubeOptions {
  std::size_t n_points = 20;
  std::uint64_t seed = 1;        // std::mt19937_64 seed; same seed, same design everywhere
  int n_candidates = 100;        // random hypercubes drawn; the one with the largest d_min is kept
  int n_swap_iterations = 1000;  // then: swap one coordinate of a closest-pair point with another
                                 // point's, kept only if d_min grows; 0 disables
  bool centred = false;          // points at stratum centres (else uniform within the stratum)
};

// Throws std::invalid_argument when the space is invalid or n_points == 0.
std::vector<UnitPoint> latin_hypercube(const ParameterSpace& space,
                                       const LatinHypercubeOptions& options);

// Largest free-dimension count sobol() supports.
inline constexpr std::size_t kSobolMaxDimensions = 21;

// Points 1..n_points of the sequence (the origin is skipped, so the first point is the centre).
// Throws std::invalid_argument when the space has more than kSobolMaxDimensions free dimensions.
std::vector<UnitPoint> sobol(const ParameterSpace& space, std::size_t n_points);

// 1 + n_free * n_levels points: the base, then for each free dimension in order its levels
// u = l / (n_levels - 1), l = 0..n_levels-1. base_physical is full length (fixed entries ignored).
// Throws std::invalid_argument when n_levels < 2 or the base lies outside the bounds.
std::vector<UnitPoint> one_at_a_time(const ParameterSpace& space,
                                     const std::vector<double>& base_physical, int n_levels);

// d_min over all pairs, Euclidean in unit coordinates (fixed dimensions contribute nothing).
double min_pairwise_distance(const std::vector<UnitPoint>& points);

// Each point through ParameterSpace::to_physical.
std::vector<std::vector<double>> to_physical(const ParameterSpace& space,
                                             const std::vector<UnitPoint>& points);

}  // namespace surrogate
