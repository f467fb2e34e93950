// Plots through gnuplot: a PNG when gnuplot is there, a clear "not found" otherwise, and
// gnuplot's own complaint when it fails.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <fstream>

#include "viz/plot.hpp"
#include "sand_curve.hpp"
#include "viz_test_support.hpp"

namespace viz {
namespace {

namespace fs = std::filesystem;

bool is_png(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  char head[8] = {};
  in.read(head, 8);
  const unsigned char signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  return in.gcount() == 8 && std::equal(head, head + 8, reinterpret_cast<const char*>(signature));
}

PlotMarks sand_marks() {
  PlotMarks m;
  m.title = "run_01: 100 kPa (test)";
  m.E50_MPa = 30.0;
  m.q_peak_kPa = 430.0;
  m.axial_strain_at_peak = 0.032;
  m.q_residual_kPa = 330.0;
  m.psi_deg = 12.0;
  return m;
}

// Replaces PATH for a scope.
class PathScope {
 public:
  explicit PathScope(const std::string& path) : saved_(std::getenv("PATH") ? std::getenv("PATH") : "") {
    setenv("PATH", path.c_str(), 1);
  }
  ~PathScope() { setenv("PATH", saved_.c_str(), 1); }
  PathScope(const PathScope&) = delete;
  PathScope& operator=(const PathScope&) = delete;

 private:
  std::string saved_;
};

TEST(Plot, CurvePlotIsAPngWithItsScriptAndData) {
  if (!find_gnuplot()) GTEST_SKIP() << "gnuplot not installed";
  test::ScratchDir dir("plot_curve");
  const std::string png = dir.str("out/curves.png");
  std::string error;
  ASSERT_TRUE(write_curve_plot(png, sand_curve(), sand_marks(), &error)) << error;
  EXPECT_TRUE(is_png(png));
  EXPECT_GT(fs::file_size(png), 10000u) << "two panels with lines should not be a blank image";
  EXPECT_TRUE(fs::exists(dir.str("out/curves.gp")));
  EXPECT_TRUE(fs::exists(dir.str("out/curves.dat")));
  EXPECT_FALSE(fs::exists(dir.str("out/curves.tmp.png")));
}

TEST(Plot, CurvePlotWithoutMarksOrVolumetricStrain) {
  if (!find_gnuplot()) GTEST_SKIP() << "gnuplot not installed";
  test::ScratchDir dir("plot_bare");
  dem::Curve c = sand_curve();
  c.volumetric_strain.clear();
  std::string error;
  ASSERT_TRUE(write_curve_plot(dir.str("bare.png"), c, PlotMarks{}, &error)) << error;
  EXPECT_TRUE(is_png(dir.str("bare.png")));
}

TEST(Plot, ParityPlotIsAPng) {
  if (!find_gnuplot()) GTEST_SKIP() << "gnuplot not installed";
  test::ScratchDir dir("plot_xy");
  XYPlot plot;
  plot.title = "E50 parity";
  plot.xlabel = "measured (MPa)";
  plot.ylabel = "DEM (MPa)";
  plot.equal_axes = true;
  plot.series.push_back({"runs", {10, 20, 30, 40}, {12, 19, 33, 38}, SeriesStyle::points});
  plot.series.push_back({"y = x", {10, 40}, {10, 40}, SeriesStyle::lines});
  plot.series.push_back({"empty", {}, {}, SeriesStyle::lines});  // skipped, not an error
  std::string error;
  ASSERT_TRUE(write_xy_plot(dir.str("parity.png"), plot, &error)) << error;
  EXPECT_TRUE(is_png(dir.str("parity.png")));
}

TEST(Plot, MissingGnuplotIsReportedNotThrown) {
  test::ScratchDir dir("plot_missing");
  PathScope no_gnuplot(dir.str());
  ASSERT_FALSE(find_gnuplot());
  std::string error;
  EXPECT_FALSE(write_curve_plot(dir.str("curves.png"), sand_curve(), sand_marks(), &error));
  EXPECT_EQ(error, "gnuplot not found: curves.png skipped");
  EXPECT_FALSE(fs::exists(dir.str("curves.png")));
  EXPECT_TRUE(fs::exists(dir.str("curves.gp"))) << "the script is left for a later run";
  EXPECT_FALSE(write_curve_plot(dir.str("curves.png"), sand_curve(), sand_marks()));  // no error out
}

TEST(Plot, FailingGnuplotReportsItsOutput) {
  test::ScratchDir dir("plot_failing");
  {
    std::ofstream fake(dir.str("gnuplot"));
    fake << "#!/bin/sh\necho 'line 3: broken script' >&2\nexit 3\n";
  }
  fs::permissions(dir.str("gnuplot"), fs::perms::owner_all);
  PathScope fake_gnuplot(dir.str());
  std::string error;
  EXPECT_FALSE(write_xy_plot(dir.str("xy.png"), {"t", "x", "y", {{"s", {1, 2}, {3, 4}}}}, &error));
  EXPECT_NE(error.find("exit status 3"), std::string::npos) << error;
  EXPECT_NE(error.find("broken script"), std::string::npos) << error;
  EXPECT_FALSE(fs::exists(dir.str("xy.png")));
}

TEST(Plot, BadInputIsReported) {
  test::ScratchDir dir("plot_bad");
  std::string error;
  EXPECT_FALSE(write_xy_plot(dir.str("a.png"), {"t", "x", "y", {{"s", {1, 2}, {3}}}}, &error));
  EXPECT_NE(error.find("series \"s\" has 2 x and 1 y values"), std::string::npos) << error;
  EXPECT_FALSE(write_xy_plot(dir.str("b.png"), {"t", "x", "y", {}}, &error));
  EXPECT_NE(error.find("no series"), std::string::npos) << error;
  dem::Curve one_row;
  one_row.axial_strain = {0};
  one_row.q_kPa = {0};
  EXPECT_FALSE(write_curve_plot(dir.str("c.png"), one_row, {}, &error));
}

}  // namespace
}  // namespace viz
