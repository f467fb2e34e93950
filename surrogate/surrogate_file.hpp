#pragma once
// A fitted surrogate as JSON: everything needed to predict (property, basis, degree, transform,
// parameter space, coefficients) and to judge the fit (FitSummary, training output range).
//   {"format": "demcal.surrogate", "version": 1, "property": {"name", "unit"},
//    "basis": "polynomial", "degree", "output_transform", "parameters": [{"name", "low", "high",
//    "scale", "fixed"}], "terms": [...], "coefficients": [...], "fit": {...}}
// Doubles are written shortest-round-trip, so a loaded surface predicts bit-identically.
// Non-finite statistics are written as null.
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "surrogate/response_surface.hpp"

namespace surrogate {

inline constexpr const char* kSurrogateFormat = "demcal.surrogate";
inline constexpr int kSurrogateFormatVersion = 1;

nlohmann::json to_json(const ResponseSurface& surface);
// Throws std::runtime_error naming `source` (a file name or other label) and the offending key,
// e.g. "surrogate file 'E.json': key 'fit.q2_loo': expected a number or null".
ResponseSurface surface_from_json(const nlohmann::json& document, const std::string& source);

// File wrappers; errors (unopenable, not JSON, foreign or malformed) name the file.
void save_surface(const ResponseSurface& surface, const std::filesystem::path& path);
ResponseSurface load_surface(const std::filesystem::path& path);

}  // namespace surrogate
