#include "surrogate/surrogate_file.hpp"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <stdexcept>

namespace surrogate {
namespace {

using nlohmann::json;

json number_or_null(double value) {
  return std::isfinite(value) ? json(value) : json(nullptr);
}

// Reads keys out of one document, every error naming the source and the key path.
class Reader {
 public:
  explicit Reader(const std::string& source) : source_(source) {}

  [[noreturn]] void fail(const std::string& path, const std::string& what) const {
    throw std::runtime_error("surrogate file '" + source_ + "': key '" + path + "': " + what);
  }

  const json& at(const json& object, const std::string& key, const std::string& path) const {
    if (!object.is_object()) fail(path, "parent is not an object");
    const auto it = object.find(key);
    if (it == object.end()) fail(path, "missing");
    return *it;
  }
  std::string string(const json& object, const std::string& key, const std::string& path) const {
    const json& value = at(object, key, path);
    if (!value.is_string()) fail(path, "expected a string");
    return value.get<std::string>();
  }
  double number(const json& object, const std::string& key, const std::string& path) const {
    const json& value = at(object, key, path);
    if (!value.is_number()) fail(path, "expected a number");
    return value.get<double>();
  }
  double number_or_nan(const json& object, const std::string& key, const std::string& path) const {
    const json& value = at(object, key, path);
    if (value.is_null()) return FitSummary::kNaN;
    if (!value.is_number()) fail(path, "expected a number or null");
    return value.get<double>();
  }
  long integer(const json& object, const std::string& key, const std::string& path) const {
    const json& value = at(object, key, path);
    if (!value.is_number_integer()) fail(path, "expected an integer");
    return value.get<long>();
  }
  const json& array(const json& object, const std::string& key, const std::string& path) const {
    const json& value = at(object, key, path);
    if (!value.is_array()) fail(path, "expected an array");
    return value;
  }
  std::vector<double> numbers(const json& values, const std::string& path, bool allow_null) const {
    std::vector<double> out;
    for (std::size_t i = 0; i < values.size(); ++i) {
      const json& value = values[i];
      if (allow_null && value.is_null()) {
        out.push_back(FitSummary::kNaN);
      } else if (value.is_number()) {
        out.push_back(value.get<double>());
      } else {
        fail(path + "[" + std::to_string(i) + "]", "expected a number");
      }
    }
    return out;
  }
  // Enum parsers throw std::invalid_argument; rethrown here with the key.
  template <typename Parse>
  auto parsed(const json& object, const std::string& key, const std::string& path,
              Parse parse) const {
    const std::string text = string(object, key, path);
    try {
      return parse(text);
    } catch (const std::invalid_argument& error) {
      fail(path, error.what());
    }
  }

 private:
  const std::string& source_;
};

}  // namespace

json to_json(const ResponseSurface& surface) {
  json parameters = json::array();
  for (const Dimension& d : surface.space.dimensions) {
    parameters.push_back({{"name", d.name},
                          {"low", d.low},
                          {"high", d.high},
                          {"scale", std::string(to_string(d.scale))},
                          {"fixed", d.fixed_value ? json(*d.fixed_value) : json(nullptr)}});
  }
  const FitSummary& f = surface.fit;
  json standard_errors = json::array();
  for (Eigen::Index i = 0; i < f.standard_errors.size(); ++i) {
    standard_errors.push_back(number_or_null(f.standard_errors(i)));
  }
  json covariance = json::array();
  for (Eigen::Index i = 0; i < f.covariance.rows(); ++i) {
    json row = json::array();
    for (Eigen::Index j = 0; j < f.covariance.cols(); ++j) {
      row.push_back(number_or_null(f.covariance(i, j)));
    }
    covariance.push_back(std::move(row));
  }
  return {
      {"format", kSurrogateFormat},
      {"version", kSurrogateFormatVersion},
      {"property", {{"name", surface.property.name}, {"unit", surface.property.unit}}},
      {"basis", "polynomial"},
      {"degree", surface.basis.degree},
      {"output_transform", std::string(to_string(surface.transform))},
      {"input_scaling", "z = 2u - 1, u = unit-cube coordinate (log dimensions in log space)"},
      {"parameters", std::move(parameters)},
      {"terms", surface.basis.term_names(surface.input_names())},
      {"coefficients", surface.coefficients},
      {"fit",
       {{"n_points", f.n_points},
        {"rmse", number_or_null(f.rmse)},
        {"rmse_output", number_or_null(f.rmse_output)},
        {"q2_loo", number_or_null(f.q2_loo)},
        {"loo_method", std::string(to_string(f.loo_method))},
        {"loss", std::string(to_string(f.loss))},
        {"loss_scale", f.loss_scale},
        {"residual_variance", number_or_null(f.residual_variance)},
        {"standard_errors", std::move(standard_errors)},
        {"covariance", std::move(covariance)},
        {"output_min", number_or_null(f.output_min)},
        {"output_max", number_or_null(f.output_max)}}},
  };
}

ResponseSurface surface_from_json(const json& document, const std::string& source) {
  const Reader read(source);
  if (!document.is_object()) read.fail("format", "document is not a JSON object");
  const std::string format = read.string(document, "format", "format");
  if (format != kSurrogateFormat) {
    read.fail("format", "'" + format + "' is not a demcal surrogate ('" + kSurrogateFormat + "')");
  }
  const long version = read.integer(document, "version", "version");
  if (version != kSurrogateFormatVersion) {
    read.fail("version", "unsupported version " + std::to_string(version));
  }
  if (const std::string basis = read.string(document, "basis", "basis"); basis != "polynomial") {
    read.fail("basis", "unsupported basis '" + basis + "'");
  }

  ResponseSurface surface;
  const json& property = read.at(document, "property", "property");
  surface.property.name = read.string(property, "name", "property.name");
  surface.property.unit = read.string(property, "unit", "property.unit");
  surface.transform =
      read.parsed(document, "output_transform", "output_transform", parse_output_transform);

  const json& parameters = read.array(document, "parameters", "parameters");
  for (std::size_t i = 0; i < parameters.size(); ++i) {
    const std::string path = "parameters[" + std::to_string(i) + "]";
    const json& p = parameters[i];
    Dimension d;
    d.name = read.string(p, "name", path + ".name");
    d.low = read.number(p, "low", path + ".low");
    d.high = read.number(p, "high", path + ".high");
    d.scale = read.parsed(p, "scale", path + ".scale", parse_scale);
    const json& fixed = read.at(p, "fixed", path + ".fixed");
    if (!fixed.is_null() && !fixed.is_number())
      read.fail(path + ".fixed", "expected a number or null");
    if (fixed.is_number()) d.fixed_value = fixed.get<double>();
    surface.space.dimensions.push_back(std::move(d));
  }
  if (auto error = surface.space.validate()) read.fail("parameters", *error);

  const long degree = read.integer(document, "degree", "degree");
  if (degree != 1 && degree != 2)
    read.fail("degree", "must be 1 or 2, got " + std::to_string(degree));
  surface.basis = PolynomialBasis{surface.space.free_count(), static_cast<int>(degree)};
  surface.coefficients =
      read.numbers(read.array(document, "coefficients", "coefficients"), "coefficients", false);
  if (surface.coefficients.size() != surface.basis.n_terms()) {
    read.fail("coefficients", "expected " + std::to_string(surface.basis.n_terms()) +
                                  " values for degree " + std::to_string(degree) + " in " +
                                  std::to_string(surface.basis.n_inputs) + " inputs, got " +
                                  std::to_string(surface.coefficients.size()));
  }
  // The term names are written for readers; if present they must match the basis order.
  if (document.contains("terms")) {
    const json& terms = read.array(document, "terms", "terms");
    if (terms != json(surface.basis.term_names(surface.input_names()))) {
      read.fail("terms", "do not match the basis order implied by 'parameters' and 'degree'");
    }
  }

  const json& f = read.at(document, "fit", "fit");
  FitSummary& summary = surface.fit;
  const long n_points = read.integer(f, "n_points", "fit.n_points");
  if (n_points < 0) read.fail("fit.n_points", "must be >= 0");
  summary.n_points = static_cast<std::size_t>(n_points);
  summary.rmse = read.number_or_nan(f, "rmse", "fit.rmse");
  summary.rmse_output = read.number_or_nan(f, "rmse_output", "fit.rmse_output");
  summary.q2_loo = read.number_or_nan(f, "q2_loo", "fit.q2_loo");
  summary.loo_method = read.parsed(f, "loo_method", "fit.loo_method", parse_loo_method);
  summary.loss = read.parsed(f, "loss", "fit.loss", parse_robust_loss);
  summary.loss_scale = read.number(f, "loss_scale", "fit.loss_scale");
  summary.residual_variance = read.number_or_nan(f, "residual_variance", "fit.residual_variance");
  summary.output_min = read.number_or_nan(f, "output_min", "fit.output_min");
  summary.output_max = read.number_or_nan(f, "output_max", "fit.output_max");

  const Eigen::Index p = static_cast<Eigen::Index>(surface.basis.n_terms());
  const std::vector<double> standard_errors = read.numbers(
      read.array(f, "standard_errors", "fit.standard_errors"), "fit.standard_errors", true);
  if (standard_errors.size() != static_cast<std::size_t>(p)) {
    read.fail("fit.standard_errors", "expected " + std::to_string(p) + " values");
  }
  summary.standard_errors = Eigen::Map<const Eigen::VectorXd>(standard_errors.data(), p);
  const json& covariance = read.array(f, "covariance", "fit.covariance");
  if (covariance.size() != static_cast<std::size_t>(p)) {
    read.fail("fit.covariance", "expected " + std::to_string(p) + " rows");
  }
  summary.covariance.resize(p, p);
  for (Eigen::Index i = 0; i < p; ++i) {
    const std::string path = "fit.covariance[" + std::to_string(i) + "]";
    const json& row_json = covariance[static_cast<std::size_t>(i)];
    if (!row_json.is_array()) read.fail(path, "expected an array");
    const std::vector<double> row = read.numbers(row_json, path, true);
    if (row.size() != static_cast<std::size_t>(p)) {
      read.fail(path, "expected " + std::to_string(p) + " values");
    }
    for (Eigen::Index j = 0; j < p; ++j)
      summary.covariance(i, j) = row[static_cast<std::size_t>(j)];
  }
  return surface;
}

void save_surface(const ResponseSurface& surface, const std::filesystem::path& path) {
  if (auto error = surface.validate()) {
    throw std::runtime_error("cannot save '" + path.string() + "': " + *error);
  }
  // Via a temporary name and a rename, checked after the close (a full disk shows there), so
  // that a reader never finds half a surface and an old one survives a failed save.
  std::filesystem::path tmp = path;
  tmp += ".tmp";
  std::error_code ec;
  {
    std::ofstream out(tmp);
    if (!out) throw std::runtime_error("cannot open '" + tmp.string() + "' for writing");
    out << to_json(surface).dump(2) << '\n';
    out.close();
    if (!out) {
      std::filesystem::remove(tmp, ec);
      throw std::runtime_error("failed writing '" + path.string() + "' (disk full?)");
    }
  }
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    throw std::runtime_error("cannot write '" + path.string() + "': " + ec.message());
  }
}

ResponseSurface load_surface(const std::filesystem::path& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("surrogate file '" + path.string() + "': cannot open");
  json document;
  try {
    document = json::parse(in);
  } catch (const json::parse_error& error) {
    throw std::runtime_error("surrogate file '" + path.string() +
                             "': not valid JSON: " + error.what());
  }
  return surface_from_json(document, path.string());
}

}  // namespace surrogate
