#pragma once
// A response surface: a polynomial in scaled inputs predicting one macroscopic property.
//   z_i = 2 u_i - 1 in [-1, 1]            (u the unit-cube coordinate, log dimensions in log space)
//   g(s) = c_0 + sum_i c_i z_i + sum_{i<=j} c_ij z_i z_j       (degree 2; degree 1 stops at c_i)
//   s = g^-1(...),  g = identity or ln    (ln E fitted against ln K^n: power laws become linear)
// The inputs are the free dimensions of the surface's ParameterSpace, in order; fixed dimensions
// were constant in the training data, so their terms could not be told from c_0.
//
// PolynomialBasis::evaluate is the one expression of the model: the fit differentiates it with
// respect to the coefficients (z known), the inversion with respect to z (coefficients known).
#include <cstddef>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "surrogate/fit_summary.hpp"
#include "surrogate/parameter_space.hpp"

namespace surrogate {

enum class OutputTransform { kIdentity, kLog };
std::string_view to_string(OutputTransform transform);
OutputTransform parse_output_transform(std::string_view text);  // throws std::invalid_argument

struct PolynomialBasis {
  std::size_t n_inputs = 0;
  int degree = 2;  // 1 or 2

  // 1 + n (degree 1), 1 + n + n (n + 1) / 2 (degree 2).
  std::size_t n_terms() const {
    return 1 + n_inputs + (degree == 2 ? n_inputs * (n_inputs + 1) / 2 : 0);
  }

  // Coefficient order: c_0; c_1..c_n; then c_ij for i <= j in row order (i = 0: j = 0..n-1, ...).
  template <typename T>
  T evaluate(const T* coefficients, const T* z) const {
    T g = coefficients[0];
    std::size_t k = 1;
    for (std::size_t i = 0; i < n_inputs; ++i) g += coefficients[k++] * z[i];
    if (degree == 2) {
      for (std::size_t i = 0; i < n_inputs; ++i) {
        for (std::size_t j = i; j < n_inputs; ++j) g += coefficients[k++] * z[i] * z[j];
      }
    }
    return g;
  }

  // One row of the design matrix: d g / d c at z, taken from evaluate itself so the two cannot
  // disagree on the term order.
  std::vector<double> terms(const double* z) const;
  // "1", "kn_Pa", ..., "kn_Pa*alpha", for reports and the JSON file.
  std::vector<std::string> term_names(const std::vector<std::string>& input_names) const;
};

struct Property {
  std::string name;  // e.g. "E", "nu", "psi_deg"
  std::string unit;  // e.g. "MPa", "1", "deg"
};

struct ResponseSurface {
  Property property;
  ParameterSpace space;   // its free dimensions are the inputs
  PolynomialBasis basis;  // basis.n_inputs == space.free_count()
  OutputTransform transform = OutputTransform::kIdentity;
  std::vector<double> coefficients;  // basis order, in fit space g
  FitSummary fit;

  // g at scaled inputs z (length basis.n_inputs): the shared expression, coefficients passed in.
  template <typename T>
  T evaluate(const T* c, const T* z) const {
    return basis.evaluate(c, z);
  }
  // The property s = g^-1(evaluate(c, z)), in property units.
  template <typename T>
  T output(const T* c, const T* z) const {
    using std::exp;
    const T g = evaluate(c, z);
    return transform == OutputTransform::kLog ? exp(g) : g;
  }

  // z of the free dimensions for a full-length physical point.
  std::vector<double> scaled_inputs(const std::vector<double>& physical) const;
  // Property value at a full-length physical point (fixed entries ignored).
  double predict(const std::vector<double>& physical) const;
  double predict_scaled(const std::vector<double>& z) const;
  // Names of the inputs (the free dimensions), in z order.
  std::vector<std::string> input_names() const;

  // First inconsistency (invalid space, degree not 1 or 2, basis size or coefficient count
  // mismatch, empty property name), or nullopt.
  std::optional<std::string> validate() const;
};

// A surface with all coefficients zero and the basis sized from the space's free dimensions.
ResponseSurface make_surface(Property property, ParameterSpace space, int degree,
                             OutputTransform transform);

}  // namespace surrogate
