#include "surrogate/parameter_space.hpp"

#include <cmath>
#include <set>
#include <sstream>
#include <stdexcept>

namespace surrogate {

std::string_view to_string(Scale scale) {
  return scale == Scale::kLog ? "log" : "linear";
}

Scale parse_scale(std::string_view text) {
  if (text == "linear") return Scale::kLinear;
  if (text == "log") return Scale::kLog;
  throw std::invalid_argument("unknown scale '" + std::string(text) + "' (expected linear or log)");
}

std::optional<std::string> ParameterSpace::validate() const {
  if (dimensions.empty()) return "parameter space has no dimensions";
  std::set<std::string, std::less<>> seen;
  for (std::size_t i = 0; i < dimensions.size(); ++i) {
    const Dimension& d = dimensions[i];
    std::ostringstream what;
    what << "dimension " << i << " '" << d.name << "': ";
    if (d.name.empty()) return what.str() + "empty name";
    if (!seen.insert(d.name).second) return what.str() + "duplicate name";
    if (!std::isfinite(d.low) || !std::isfinite(d.high)) return what.str() + "non-finite bound";
    if (d.low >= d.high) {
      what << "low (" << d.low << ") must be below high (" << d.high << ")";
      return what.str();
    }
    if (d.scale == Scale::kLog && d.low <= 0.0) {
      what << "log scale needs low > 0 (got " << d.low << ")";
      return what.str();
    }
    if (d.fixed_value && !(*d.fixed_value >= d.low && *d.fixed_value <= d.high)) {
      what << "fixed value " << *d.fixed_value << " outside [" << d.low << ", " << d.high << "]";
      return what.str();
    }
  }
  return std::nullopt;
}

std::optional<std::size_t> ParameterSpace::index_of(std::string_view name) const {
  for (std::size_t i = 0; i < dimensions.size(); ++i) {
    if (dimensions[i].name == name) return i;
  }
  return std::nullopt;
}

std::vector<std::size_t> ParameterSpace::free_indices() const {
  std::vector<std::size_t> free;
  for (std::size_t i = 0; i < dimensions.size(); ++i) {
    if (!dimensions[i].is_fixed()) free.push_back(i);
  }
  return free;
}

namespace {
void check_length(std::size_t got, std::size_t expected, const char* what) {
  if (got != expected) {
    throw std::invalid_argument(std::string(what) + ": expected " + std::to_string(expected) +
                                " values (one per dimension), got " + std::to_string(got));
  }
}
}  // namespace

std::vector<double> ParameterSpace::to_unit(const std::vector<double>& physical) const {
  check_length(physical.size(), size(), "ParameterSpace::to_unit");
  std::vector<double> unit(size());
  for (std::size_t i = 0; i < size(); ++i) {
    const Dimension& d = dimensions[i];
    unit[i] = d.to_unit(d.is_fixed() ? *d.fixed_value : physical[i]);
  }
  return unit;
}

std::vector<double> ParameterSpace::to_physical(const std::vector<double>& unit) const {
  check_length(unit.size(), size(), "ParameterSpace::to_physical");
  std::vector<double> physical(size());
  for (std::size_t i = 0; i < size(); ++i) {
    const Dimension& d = dimensions[i];
    physical[i] = d.is_fixed() ? *d.fixed_value : d.to_physical(unit[i]);
  }
  return physical;
}

std::vector<double> ParameterSpace::centre_physical() const {
  return to_physical(std::vector<double>(size(), 0.5));
}

}  // namespace surrogate
