#include "surrogate/response_surface.hpp"

#include <stdexcept>

namespace surrogate {

std::string_view to_string(OutputTransform transform) {
  return transform == OutputTransform::kLog ? "log" : "identity";
}

OutputTransform parse_output_transform(std::string_view text) {
  if (text == "identity") return OutputTransform::kIdentity;
  if (text == "log") return OutputTransform::kLog;
  throw std::invalid_argument("unknown output transform '" + std::string(text) +
                              "' (expected identity or log)");
}

std::vector<double> PolynomialBasis::terms(const double* z) const {
  std::vector<double> unit(n_terms(), 0.0);
  std::vector<double> row(n_terms());
  for (std::size_t k = 0; k < row.size(); ++k) {
    unit[k] = 1.0;
    row[k] = evaluate(unit.data(), z);  // g is linear in c, so g(e_k) = d g / d c_k
    unit[k] = 0.0;
  }
  return row;
}

std::vector<std::string> PolynomialBasis::term_names(
    const std::vector<std::string>& input_names) const {
  if (input_names.size() != n_inputs) {
    throw std::invalid_argument("term_names: expected " + std::to_string(n_inputs) +
                                " input names, got " + std::to_string(input_names.size()));
  }
  std::vector<std::string> names{"1"};
  for (const std::string& name : input_names) names.push_back(name);
  if (degree == 2) {
    for (std::size_t i = 0; i < n_inputs; ++i) {
      for (std::size_t j = i; j < n_inputs; ++j) {
        names.push_back(input_names[i] + "*" + input_names[j]);
      }
    }
  }
  return names;
}

std::vector<double> ResponseSurface::scaled_inputs(const std::vector<double>& physical) const {
  const std::vector<double> unit = space.to_unit(physical);
  std::vector<double> z;
  for (std::size_t i : space.free_indices()) z.push_back(2.0 * unit[i] - 1.0);
  return z;
}

double ResponseSurface::predict(const std::vector<double>& physical) const {
  return predict_scaled(scaled_inputs(physical));
}

double ResponseSurface::predict_scaled(const std::vector<double>& z) const {
  if (z.size() != basis.n_inputs || coefficients.size() != basis.n_terms()) {
    throw std::invalid_argument(
        "ResponseSurface '" + property.name + "': expected " + std::to_string(basis.n_inputs) +
        " scaled inputs and " + std::to_string(basis.n_terms()) + " coefficients, got " +
        std::to_string(z.size()) + " and " + std::to_string(coefficients.size()));
  }
  return output(coefficients.data(), z.data());
}

std::vector<std::string> ResponseSurface::input_names() const {
  std::vector<std::string> names;
  for (std::size_t i : space.free_indices()) names.push_back(space[i].name);
  return names;
}

std::optional<std::string> ResponseSurface::validate() const {
  const std::string who = "surface '" + property.name + "': ";
  if (property.name.empty()) return "surface has an empty property name";
  if (auto error = space.validate()) return who + *error;
  if (basis.degree != 1 && basis.degree != 2) {
    return who + "degree must be 1 or 2, got " + std::to_string(basis.degree);
  }
  if (basis.n_inputs != space.free_count()) {
    return who + "basis has " + std::to_string(basis.n_inputs) + " inputs but the space has " +
           std::to_string(space.free_count()) + " free dimensions";
  }
  if (coefficients.size() != basis.n_terms()) {
    return who + "expected " + std::to_string(basis.n_terms()) + " coefficients, got " +
           std::to_string(coefficients.size());
  }
  return std::nullopt;
}

ResponseSurface make_surface(Property property, ParameterSpace space, int degree,
                             OutputTransform transform) {
  ResponseSurface surface;
  surface.property = std::move(property);
  surface.basis = PolynomialBasis{space.free_count(), degree};
  surface.space = std::move(space);
  surface.transform = transform;
  surface.coefficients.assign(surface.basis.n_terms(), 0.0);
  return surface;
}

}  // namespace surrogate
