// JSON save/load: bit-identical predictions after a round trip; clear errors for bad files.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <iterator>

#include "file_size_limit.hpp"
#include "surrogate/design.hpp"
#include "surrogate/fit.hpp"
#include "surrogate/surrogate_file.hpp"

namespace surrogate {
namespace {

namespace fs = std::filesystem;

ResponseSurface fitted_surface() {
  const ParameterSpace space{{{"kn_Pa", 1e6, 1e8, Scale::kLog, std::nullopt},
                              {"alpha", 0.1, 0.9, Scale::kLinear, std::nullopt},
                              {"mu_deg", 10.0, 40.0, Scale::kLinear, 30.0}}};
  LatinHypercubeOptions design;
  design.n_points = 15;
  TrainingSet data;
  data.inputs_physical = to_physical(space, latin_hypercube(space, design));
  for (const auto& x : data.inputs_physical) {
    // A power law with a wiggle, so the fit statistics are not trivial.
    data.outputs.push_back(1e-5 * std::pow(x[0], 0.9) *
                           (1.0 + 0.3 * x[1] + 0.01 * std::sin(40 * x[1])));
  }
  FitOptions options;
  options.transform = OutputTransform::kLog;
  return fit({"E", "MPa"}, space, data, options);
}

// Per process, so concurrent ctest runs (other build dirs included) cannot collide.
fs::path temp_file(const std::string& name) {
  return fs::temp_directory_path() / ("demcal_test_surrogate_" + std::to_string(::getpid()) + "_" + name);
}

void write(const fs::path& path, const std::string& text) {
  std::ofstream(path) << text;
}

// The message of the runtime_error load_surface throws, or "" when it does not throw.
std::string load_error(const fs::path& path) {
  try {
    load_surface(path);
  } catch (const std::runtime_error& error) {
    return error.what();
  }
  return "";
}

TEST(SurrogateFile, AFullDiskIsAnErrorAndTheEarlierSurfaceStays) {
  const ResponseSurface surface = fitted_surface();
  const fs::path path = temp_file("demcal_surrogate_full.json");
  save_surface(surface, path);
  const auto bytes = fs::file_size(path);
  ASSERT_GT(bytes, 2048u);
  std::ifstream in(path);
  const std::string before((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  try {
    test::FileSizeLimit limit(1024);
    save_surface(surface, path);
    ADD_FAILURE() << "a write past the limit should throw";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(path.string()), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("disk full"), std::string::npos) << e.what();
  }
  std::ifstream again(path);
  const std::string after((std::istreambuf_iterator<char>(again)), std::istreambuf_iterator<char>());
  EXPECT_EQ(after, before) << "the earlier file is whole";
  EXPECT_FALSE(fs::exists(path.string() + ".tmp")) << "no temporary file is left";
  EXPECT_EQ(load_surface(path).coefficients, surface.coefficients);
}

TEST(SurrogateFile, RoundTripPredictsBitIdentically) {
  const ResponseSurface original = fitted_surface();
  const fs::path path = temp_file("demcal_surrogate_roundtrip.json");
  save_surface(original, path);
  const ResponseSurface loaded = load_surface(path);

  EXPECT_EQ(loaded.property.name, "E");
  EXPECT_EQ(loaded.property.unit, "MPa");
  EXPECT_EQ(loaded.transform, OutputTransform::kLog);
  EXPECT_EQ(loaded.basis.degree, 2);
  EXPECT_EQ(loaded.coefficients, original.coefficients);
  ASSERT_TRUE(loaded.space[2].fixed_value.has_value());
  EXPECT_EQ(*loaded.space[2].fixed_value, 30.0);
  EXPECT_EQ(loaded.fit.n_points, 15u);
  EXPECT_EQ(loaded.fit.q2_loo, original.fit.q2_loo);
  EXPECT_EQ(loaded.fit.loss, RobustLoss::kHuber);
  EXPECT_EQ(loaded.fit.loo_method, LooMethod::kRefit);
  EXPECT_EQ(loaded.fit.output_max, original.fit.output_max);
  EXPECT_TRUE(loaded.fit.covariance.isApprox(original.fit.covariance, 0.0));
  EXPECT_EQ(loaded.fit.standard_errors, original.fit.standard_errors);

  LatinHypercubeOptions probe;
  probe.n_points = 50;
  probe.seed = 77;
  for (const auto& x : to_physical(original.space, latin_hypercube(original.space, probe))) {
    EXPECT_EQ(loaded.predict(x), original.predict(x)) << "at kn " << x[0] << ", alpha " << x[1];
  }
}

TEST(SurrogateFile, CorruptFilesNameTheFileAndTheKey) {
  const nlohmann::json good = to_json(fitted_surface());
  const fs::path path = temp_file("demcal_surrogate_corrupt.json");

  nlohmann::json missing = good;
  missing.erase("coefficients");
  write(path, missing.dump());
  std::string error = load_error(path);
  EXPECT_NE(error.find(path.string()), std::string::npos) << error;
  EXPECT_NE(error.find("key 'coefficients': missing"), std::string::npos) << error;

  nlohmann::json wrong_type = good;
  wrong_type["degree"] = "two";
  write(path, wrong_type.dump());
  error = load_error(path);
  EXPECT_NE(error.find("key 'degree': expected an integer"), std::string::npos) << error;

  nlohmann::json short_coefficients = good;
  short_coefficients["coefficients"].erase(0);
  write(path, short_coefficients.dump());
  error = load_error(path);
  EXPECT_NE(error.find("key 'coefficients': expected 6 values"), std::string::npos) << error;

  nlohmann::json bad_scale = good;
  bad_scale["parameters"][1]["scale"] = "logarithmic";
  write(path, bad_scale.dump());
  error = load_error(path);
  EXPECT_NE(error.find("key 'parameters[1].scale'"), std::string::npos) << error;

  nlohmann::json bad_fit = good;
  bad_fit["fit"]["q2_loo"] = "high";
  write(path, bad_fit.dump());
  error = load_error(path);
  EXPECT_NE(error.find("key 'fit.q2_loo': expected a number or null"), std::string::npos) << error;

  write(path, R"({"format": "paraview.state", "version": 1})");
  error = load_error(path);
  EXPECT_NE(error.find("key 'format'"), std::string::npos) << error;
  EXPECT_NE(error.find("not a demcal surrogate"), std::string::npos) << error;

  write(path, "{\"format\": \"demcal.surrogate\", \"version\": ");
  error = load_error(path);
  EXPECT_NE(error.find(path.string()), std::string::npos) << error;
  EXPECT_NE(error.find("not valid JSON"), std::string::npos) << error;

  error = load_error(temp_file("demcal_surrogate_absent.json"));
  EXPECT_NE(error.find("cannot open"), std::string::npos) << error;
  fs::remove(path);
}

}  // namespace
}  // namespace surrogate
