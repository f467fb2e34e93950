#include "viz/plot.hpp"

#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <numbers>
#include <sstream>

namespace viz {
namespace {

namespace fs = std::filesystem;

bool fail(std::string* error, const std::string& message) {
  if (error) *error = message;
  return false;
}

std::string number(double x) {
  if (!std::isfinite(x)) return "NaN";
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.10g", x);
  return buf;
}

// For legends: four significant digits.
std::string label_number(double x) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.4g", x);
  return buf;
}

// A gnuplot double-quoted string.
std::string quoted(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '\\' || c == '"') out += '\\';
    if (c == '\n') {
      out += "\\n";
      continue;
    }
    out += c;
  }
  return out + "\"";
}

// Data file of index blocks (two blank lines apart), addressed by `index k` in the script.
class DataBlocks {
 public:
  // Returns the block's index.
  int add(const std::vector<std::vector<double>>& columns) {
    const std::size_t rows = columns.empty() ? 0 : columns[0].size();
    if (blocks_ > 0) text_ << "\n\n";
    for (std::size_t r = 0; r < rows; ++r) {
      for (std::size_t c = 0; c < columns.size(); ++c)
        text_ << (c ? " " : "") << number(columns[c][r]);
      text_ << "\n";
    }
    return blocks_++;
  }
  std::string str() const { return text_.str(); }

 private:
  std::ostringstream text_;
  int blocks_ = 0;
};

bool has_finite_point(const std::vector<double>& x, const std::vector<double>& y) {
  for (std::size_t i = 0; i < x.size(); ++i)
    if (std::isfinite(x[i]) && std::isfinite(y[i])) return true;
  return false;
}

std::string read_tail(const fs::path& path, std::size_t max_chars) {
  std::ifstream in(path);
  std::ostringstream s;
  s << in.rdbuf();
  std::string text = s.str();
  if (text.size() > max_chars) text = "..." + text.substr(text.size() - max_chars);
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  return text;
}

// A whole PNG ends with its IEND chunk (length 0, type, CRC). gnuplot exits 0 after a write
// that a full disk cut short, so its exit status alone does not tell.
bool ends_like_a_png(const fs::path& path) {
  static constexpr unsigned char kTrailer[12] = {0, 0, 0, 0, 'I', 'E', 'N', 'D', 0xAE, 0x42, 0x60, 0x82};
  std::ifstream in(path, std::ios::binary);
  in.seekg(-12, std::ios::end);
  char tail[12] = {};
  if (!in.read(tail, 12)) return false;
  return std::equal(tail, tail + 12, kTrailer,
                    [](char c, unsigned char t) { return static_cast<unsigned char>(c) == t; });
}

// Writes <stem>.gp (terminal header + body) and <stem>.dat next to the PNG and runs gnuplot in
// that folder; the PNG is drawn to a temporary name and renamed on success.
bool render(const std::string& png_path, int width, int height, const std::string& body,
            const std::string& data, std::string* error) {
  const fs::path png = fs::absolute(png_path);
  const fs::path dir = png.parent_path();
  const std::string stem = png.stem().string();
  const std::string png_name = png.filename().string();
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return fail(error, dir.string() + ": cannot create (" + ec.message() + ")");

  const std::string script_name = stem + ".gp", log_name = stem + ".gnuplot.log";
  {
    std::ofstream gp(dir / script_name, std::ios::trunc), dat(dir / (stem + ".dat"), std::ios::trunc);
    gp << "# Written by demcal (viz/plot.cpp); rerun with: gnuplot " << script_name << "\n"
       << "if (!exists(\"out\")) out = " << quoted(png_name) << "\n"
       << "if (strstrt(GPVAL_TERMINALS, \"pngcairo\") > 0) {\n"
       << "  set terminal pngcairo size " << width << "," << height
       << " noenhanced font \"Sans,11\"\n"
       << "} else {\n"
       << "  set terminal png size " << width << "," << height << " noenhanced\n"
       << "}\n"
       << "set output out\n"
       << "set datafile missing \"NaN\"\n"
       << "data = " << quoted(stem + ".dat") << "\n"
       << body;
    dat << data;
    gp.close();
    dat.close();
    if (!gp || !dat) return fail(error, dir.string() + ": cannot write the plot script or data");
  }

  const std::optional<std::string> gnuplot = find_gnuplot();
  if (!gnuplot) return fail(error, "gnuplot not found: " + png_name + " skipped");

  // Everything the child needs, prepared before fork (the child only calls async-signal-safe
  // functions).
  const std::string tmp_name = stem + ".tmp.png";
  const std::string out_arg = "out=" + quoted(tmp_name);
  const std::string dir_s = dir.string();
  const char* argv[] = {gnuplot->c_str(), "-e", out_arg.c_str(), script_name.c_str(), nullptr};
  const pid_t pid = fork();
  if (pid < 0) return fail(error, std::string("cannot start gnuplot: fork failed"));
  if (pid == 0) {
    if (chdir(dir_s.c_str()) != 0) _exit(126);
    const int fd = open(log_name.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    if (fd >= 0) {
      dup2(fd, STDOUT_FILENO);
      dup2(fd, STDERR_FILENO);
      close(fd);
    }
    execv(argv[0], const_cast<char* const*>(argv));
    _exit(127);
  }
  int status = 0;
  while (waitpid(pid, &status, 0) < 0) {
    if (errno != EINTR) return fail(error, "gnuplot: lost track of the process");
  }
  const fs::path tmp = dir / tmp_name;
  const bool exited_ok = WIFEXITED(status) && WEXITSTATUS(status) == 0;
  if (!exited_ok || !fs::exists(tmp) || fs::file_size(tmp, ec) == 0) {
    fs::remove(tmp, ec);
    std::string why = WIFEXITED(status) ? "exit status " + std::to_string(WEXITSTATUS(status))
                                        : std::string("killed by a signal");
    return fail(error, "gnuplot failed (" + why + ") on " + (dir / script_name).string() + ": " +
                           read_tail(dir / log_name, 600));
  }
  if (!ends_like_a_png(tmp)) {
    fs::remove(tmp, ec);
    return fail(error, png.string() + ": gnuplot's PNG is cut short (disk full?); not kept");
  }
  fs::rename(tmp, png, ec);
  if (ec) return fail(error, png.string() + ": cannot write (" + ec.message() + ")");
  return true;
}

const char* style_text(SeriesStyle s) {
  switch (s) {
    case SeriesStyle::lines: return "lines lw 2";
    case SeriesStyle::points: return "points pt 7 ps 0.8";
    case SeriesStyle::linespoints: return "linespoints lw 2 pt 7 ps 0.8";
  }
  return "lines";
}

// Linear interpolation of y(x) on a curve sampled at increasing x (clamped at the ends).
double interpolate(const std::vector<double>& x, const std::vector<double>& y, double at) {
  if (at <= x.front()) return y.front();
  for (std::size_t i = 1; i < x.size(); ++i)
    if (at <= x[i]) {
      const double t = x[i] > x[i - 1] ? (at - x[i - 1]) / (x[i] - x[i - 1]) : 1.0;
      return y[i - 1] + t * (y[i] - y[i - 1]);
    }
  return y.back();
}

}  // namespace

std::optional<std::string> find_gnuplot() {
  const char* path = std::getenv("PATH");
  if (path == nullptr) return std::nullopt;
  std::stringstream dirs(path);
  std::string d;
  while (std::getline(dirs, d, ':')) {
    if (d.empty()) continue;
    const fs::path candidate = fs::path(d) / "gnuplot";
    std::error_code ec;
    if (fs::is_regular_file(candidate, ec) && access(candidate.c_str(), X_OK) == 0)
      return candidate.string();
  }
  return std::nullopt;
}

bool write_curve_plot(const std::string& png_path, const dem::Curve& curve,
                      const PlotMarks& marks, std::string* error) {
  const std::size_t n = curve.size();
  if (n < 2 || curve.q_kPa.size() != n)
    return fail(error, png_path + ": the curve needs at least two rows with axial strain and q");
  const bool volumetric = curve.volumetric_strain.size() == n;
  const std::vector<double>& ea = curve.axial_strain;
  auto percent = [](std::vector<double> v) {
    for (double& x : v) x *= 100;
    return v;
  };
  const std::vector<double> ea_pc = percent(ea);
  const std::vector<double> ev_pc =
      volumetric ? percent(curve.volumetric_strain) : std::vector<double>(n, NAN);
  const auto [ea_min, ea_max] = std::minmax_element(ea.begin(), ea.end());
  const double q_max = *std::max_element(curve.q_kPa.begin(), curve.q_kPa.end());

  DataBlocks data;
  const int curve_block = data.add({ea_pc, ev_pc, curve.q_kPa});
  std::ostringstream q_plot, v_plot;
  q_plot << "plot data index " << curve_block << " using 1:3 with lines lw 2 lc rgb \"#1f4e9c\""
         << " title \"q\"";
  v_plot << "plot data index " << curve_block << " using 1:2 with lines lw 2 lc rgb \"#1f4e9c\""
         << " title \"volumetric strain\"";

  if (marks.E50_MPa && *marks.E50_MPa > 0) {
    const double q0 = curve.q_kPa.front(), e0 = ea.front();
    const double q_top = marks.q_peak_kPa.value_or(q_max);
    const double e_end = std::min(*ea_max, e0 + (q_top - q0) / (*marks.E50_MPa * 1e3));
    const double q_end = q0 + *marks.E50_MPa * 1e3 * (e_end - e0);
    const int b = data.add({{100 * e0, 100 * e_end}, {q0, q_end}});
    q_plot << ", \\\n     data index " << b << " using 1:2 with lines dt 2 lw 2 lc rgb \"#c0392b\""
           << " title " << quoted("E50 = " + label_number(*marks.E50_MPa) + " MPa");
  }
  if (marks.q_peak_kPa && marks.axial_strain_at_peak) {
    const int b = data.add({{100 * *marks.axial_strain_at_peak}, {*marks.q_peak_kPa}});
    q_plot << ", \\\n     data index " << b << " using 1:2 with points pt 7 ps 1.6 lc rgb \"#e67e22\""
           << " title "
           << quoted("peak q = " + label_number(*marks.q_peak_kPa) + " kPa at " +
                     label_number(100 * *marks.axial_strain_at_peak) + " %");
  }
  if (marks.q_residual_kPa) {
    const double from = *ea_min + 0.75 * (*ea_max - *ea_min);
    const int b = data.add({{100 * from, 100 * *ea_max}, {*marks.q_residual_kPa, *marks.q_residual_kPa}});
    q_plot << ", \\\n     data index " << b << " using 1:2 with lines dt 3 lw 3 lc rgb \"#27ae60\""
           << " title " << quoted("residual q = " + label_number(*marks.q_residual_kPa) + " kPa");
  }
  const std::optional<double> dilation_at =
      marks.axial_strain_at_max_dilation ? marks.axial_strain_at_max_dilation
                                         : marks.axial_strain_at_peak;
  if (volumetric && marks.psi_deg && dilation_at) {
    const double s = std::sin(*marks.psi_deg * std::numbers::pi / 180);
    const double slope = -2 * s / (1 - s);  // d eps_v / d eps_a, same in % on both axes
    const double ev = interpolate(ea, curve.volumetric_strain, *dilation_at);
    const double half = (*ea_max - *ea_min) / 8;
    const double x0 = std::max(*ea_min, *dilation_at - half), x1 = std::min(*ea_max, *dilation_at + half);
    const int b = data.add({{100 * x0, 100 * x1},
                            {100 * (ev + slope * (x0 - *dilation_at)),
                             100 * (ev + slope * (x1 - *dilation_at))}});
    v_plot << ", \\\n     data index " << b << " using 1:2 with lines dt 2 lw 2 lc rgb \"#c0392b\""
           << " title "
           << quoted("psi = " + label_number(*marks.psi_deg) + " deg (slope " + label_number(slope) + ")");
  }

  std::ostringstream body;
  body << "set multiplot layout " << (volumetric ? 2 : 1) << ",1 title " << quoted(marks.title)
       << "\nset grid\nset key bottom right\n"
       << "set xlabel \"axial strain (%)\"\nset ylabel \"deviator q (kPa)\"\n"
       << q_plot.str() << "\n";
  if (volumetric)
    body << "set key top right\nset ylabel \"volumetric strain (%), contraction +\"\n"
         << v_plot.str() << "\n";
  body << "unset multiplot\n";
  return render(png_path, 900, volumetric ? 1100 : 600, body.str(), data.str(), error);
}

bool write_xy_plot(const std::string& png_path, const XYPlot& plot, std::string* error) {
  DataBlocks data;
  std::ostringstream plots;
  double lo = INFINITY, hi = -INFINITY;
  for (const Series& s : plot.series) {
    if (s.x.size() != s.y.size())
      return fail(error, png_path + ": series \"" + s.label + "\" has " +
                             std::to_string(s.x.size()) + " x and " + std::to_string(s.y.size()) +
                             " y values");
    if (!has_finite_point(s.x, s.y)) continue;  // gnuplot rejects an empty block
    for (std::size_t i = 0; i < s.x.size(); ++i)
      if (std::isfinite(s.x[i]) && std::isfinite(s.y[i])) {
        lo = std::min({lo, s.x[i], s.y[i]});
        hi = std::max({hi, s.x[i], s.y[i]});
      }
    const int b = data.add({s.x, s.y});
    plots << (plots.tellp() > 0 ? ", \\\n     " : "plot ") << "data index " << b
          << " using 1:2 with " << style_text(s.style) << " title " << quoted(s.label);
  }
  if (plots.tellp() <= 0) return fail(error, png_path + ": no series with data to plot");

  std::ostringstream body;
  body << "set title " << quoted(plot.title) << "\nset xlabel " << quoted(plot.xlabel)
       << "\nset ylabel " << quoted(plot.ylabel) << "\nset grid\nset key top left\n";
  if (plot.log_x) body << "set logscale x\n";
  if (plot.log_y) body << "set logscale y\n";
  if (plot.equal_axes && hi > lo) {
    const double pad = 0.05 * (hi - lo);
    body << "set xrange [" << number(lo - pad) << ":" << number(hi + pad) << "]\n"
         << "set yrange [" << number(lo - pad) << ":" << number(hi + pad) << "]\n"
         << "set size ratio -1\n";
  }
  body << plots.str() << "\n";
  return render(png_path, 900, plot.equal_axes ? 900 : 650, body.str(), data.str(), error);
}

}  // namespace viz
