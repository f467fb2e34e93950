#pragma once
// PNG plots drawn by gnuplot: each plot leaves its script (<stem>.gp) and data (<stem>.dat) next
// to the PNG, so it can be restyled by hand (`cd DIR && gnuplot stem.gp`). gnuplot's output goes
// to <stem>.gnuplot.log. Terminal: pngcairo when gnuplot has it, else png.
//
// No exceptions for plotting trouble: the functions return false and, if `error` is given, say
// why ("gnuplot not found: curves.png skipped", or gnuplot's own complaint), so a long run is
// never lost to a missing plot.
#include <optional>
#include <string>
#include <vector>

#include "dem/curve.hpp"

namespace viz {

// Marks on the triaxial curve plot; each is drawn only when given.
struct PlotMarks {
  std::string title;
  std::optional<double> E50_MPa;               // secant line from the first row, slope E50
  std::optional<double> q_peak_kPa;            // peak marker at (axial_strain_at_peak, q_peak)
  std::optional<double> axial_strain_at_peak;  // fraction
  std::optional<double> q_residual_kPa;        // horizontal line over the last quarter
  // Dilatancy: the line of slope d eps_v / d eps_a = -2 sin(psi) / (1 - sin(psi)) on the
  // volumetric panel (Vermeer & de Borst), through the curve at axial_strain_at_max_dilation,
  // or else at axial_strain_at_peak.
  std::optional<double> psi_deg;
  std::optional<double> axial_strain_at_max_dilation;  // fraction
};

// Two panels: q against axial strain (with the E50 line, the peak, the residual) and volumetric
// strain against axial strain (with the dilatancy slope). Strains are plotted in %.
bool write_curve_plot(const std::string& png_path, const dem::Curve& curve,
                      const PlotMarks& marks, std::string* error = nullptr);

enum class SeriesStyle { lines, points, linespoints };

struct Series {
  std::string label;
  std::vector<double> x;
  std::vector<double> y;
  SeriesStyle style = SeriesStyle::linespoints;
};

struct XYPlot {
  std::string title;
  std::string xlabel;
  std::string ylabel;
  std::vector<Series> series;
  bool log_x = false;
  bool log_y = false;
  bool equal_axes = false;  // same range and scale on both axes (parity plots)
};

// One panel with every series; for parity plots add a two-point y = x line series.
bool write_xy_plot(const std::string& png_path, const XYPlot& plot, std::string* error = nullptr);

// The gnuplot executable found on PATH, if any.
std::optional<std::string> find_gnuplot();

}  // namespace viz
