#include "workflows/io/measured_data.hpp"

#include <algorithm>
#include <array>
#include <cctype>
#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <toml.hpp>

namespace workflows {
namespace {

namespace fs = std::filesystem;

constexpr std::array<std::string_view, 3> kCsvRequired = {"axial_strain", "volumetric_strain",
                                                          "q_kPa"};

std::string_view trim(std::string_view s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string_view::npos) return {};
  const auto last = s.find_last_not_of(" \t\r\n");
  return s.substr(first, last - first + 1);
}

bool is_blank(std::string_view line) {
  return trim(line).empty();
}
bool is_comment(std::string_view line) {
  return trim(line).starts_with('#');
}

std::vector<std::string_view> split(std::string_view line, char separator) {
  std::vector<std::string_view> fields;
  std::size_t start = 0;
  while (true) {
    const auto end = line.find(separator, start);
    fields.push_back(trim(line.substr(start, end - start)));
    if (end == std::string_view::npos) break;
    start = end + 1;
  }
  return fields;
}

// A file as lines without their line ends (LF or CRLF); line k of the file is lines[k - 1].
std::vector<std::string> read_lines(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) {
    throw std::runtime_error(file.string() + ": cannot open (expected a readable data file)");
  }
  std::vector<std::string> lines;
  std::string line;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    lines.push_back(std::move(line));
  }
  if (std::all_of(lines.begin(), lines.end(), [](const std::string& l) { return is_blank(l); })) {
    throw std::runtime_error(file.string() + ": empty file (expected a header and data rows)");
  }
  return lines;
}

[[noreturn]] void fail_at(const fs::path& file, std::size_t line_number, const std::string& what) {
  throw std::runtime_error(file.string() + ":" + std::to_string(line_number) + ": " + what);
}

double parse_number(std::string_view field, const fs::path& file, std::size_t line_number,
                    std::string_view column) {
  double value = 0.0;
  const char* begin = field.data();
  const char* end = field.data() + field.size();
  const auto [ptr, ec] = std::from_chars(begin, end, value);
  if (field.empty() || ec != std::errc() || ptr != end || !std::isfinite(value)) {
    fail_at(file, line_number,
            "column '" + std::string(column) + "': expected a finite number, got '" +
                std::string(field) + "'");
  }
  return value;
}

std::string to_lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return s;
}

std::vector<std::string_view> split_whitespace(std::string_view line) {
  std::vector<std::string_view> words;
  std::size_t start = line.find_first_not_of(" \t\r\n");
  while (start != std::string_view::npos) {
    const std::size_t end = line.find_first_of(" \t\r\n", start);
    words.push_back(line.substr(start, end == std::string_view::npos ? end : end - start));
    start = line.find_first_not_of(" \t\r\n", end == std::string_view::npos ? line.size() : end);
  }
  return words;
}

// --- the Karlsruhe header, placed by name ----------------------------------------------------

enum class KfsColumn : std::size_t { kEps1, kEpsv, kEps3, kEpsq, kVoidRatio, kQ, kP, kEta };
constexpr std::size_t kKfsKinds = 8;
constexpr std::array<std::string_view, kKfsKinds> kKfsNames = {
    "eps1", "epsv", "eps3", "epsq", "void ratio", "q", "p", "eta"};
constexpr std::array<KfsColumn, 4> kKfsRequired = {KfsColumn::kEps1, KfsColumn::kEpsv,
                                                   KfsColumn::kQ, KfsColumn::kP};

struct KfsSynonym {
  KfsColumn column;
  std::array<std::string_view, 3> words;  // lower case; unused trailing words are empty
};
// Longer names first, so "eta = q/p" is taken whole before "eta".
constexpr std::array<KfsSynonym, 10> kKfsSynonyms = {{
    {KfsColumn::kEta, {"eta", "=", "q/p"}},
    {KfsColumn::kVoidRatio, {"void", "ratio", ""}},
    {KfsColumn::kVoidRatio, {"porenzahl", "", ""}},  // German for void ratio
    {KfsColumn::kEps1, {"eps1", "", ""}},
    {KfsColumn::kEpsv, {"epsv", "", ""}},
    {KfsColumn::kEps3, {"eps3", "", ""}},
    {KfsColumn::kEpsq, {"epsq", "", ""}},
    {KfsColumn::kQ, {"q", "", ""}},
    {KfsColumn::kP, {"p", "", ""}},
    {KfsColumn::kEta, {"eta", "", ""}},
}};

const char* const kKfsExpected =
    "expected the Karlsruhe header 'eps1 epsv eps3 epsq Void ratio q p eta' (columns by name in "
    "any order, 'Porenzahl' for 'Void ratio', an optional leading '**'; eps1, epsv, q and p "
    "required)";

struct KfsHeader {
  std::vector<std::string> names;  // each column's name as the file writes it
  std::array<std::optional<std::size_t>, kKfsKinds> index{};  // the file's column of each kind

  std::string listing() const {
    std::string out;
    for (const auto& n : names) out += (out.empty() ? "" : ", ") + n;
    return out;
  }
};

// The header line without a leading run of '*' (one variant of the database writes "** eps1").
std::string_view kfs_header_text(std::string_view line) {
  line = trim(line);
  while (line.starts_with('*')) line.remove_prefix(1);
  return trim(line);
}

// Places every name of the header line on a column kind; throws naming the file, the line, what
// was expected and the word that could not be placed.
KfsHeader place_kfs_header(std::string_view line, const fs::path& file, std::size_t line_number) {
  const std::string_view text = kfs_header_text(line);
  const auto words = split_whitespace(text);
  const auto got = [&] { return ", got '" + std::string(trim(line).substr(0, 80)) + "'"; };
  KfsHeader header;
  for (std::size_t w = 0; w < words.size();) {
    const KfsSynonym* match = nullptr;
    std::size_t length = 0;
    for (const KfsSynonym& s : kKfsSynonyms) {
      std::size_t n = 0;
      while (n < s.words.size() && !s.words[n].empty()) ++n;
      if (w + n > words.size()) continue;
      bool same = true;
      for (std::size_t k = 0; k < n && same; ++k) {
        same = to_lower(std::string(words[w + k])) == s.words[k];
      }
      if (same) {
        match = &s;
        length = n;
        break;
      }
    }
    if (!match) {
      fail_at(file, line_number,
              std::string(kKfsExpected) + ": cannot place '" +
                  std::string(words[w].substr(0, 40)) + "'" + got());
    }
    auto& slot = header.index[static_cast<std::size_t>(match->column)];
    if (slot) {
      fail_at(file, line_number,
              std::string(kKfsExpected) + ": the column '" +
                  std::string(kKfsNames[static_cast<std::size_t>(match->column)]) +
                  "' is named twice" + got());
    }
    slot = header.names.size();
    const std::size_t from = static_cast<std::size_t>(words[w].data() - text.data());
    const std::string_view last = words[w + length - 1];
    header.names.emplace_back(
        text.substr(from, static_cast<std::size_t>(last.data() - text.data()) + last.size() - from));
    w += length;
  }
  for (KfsColumn required : kKfsRequired) {
    if (!header.index[static_cast<std::size_t>(required)]) {
      fail_at(file, line_number,
              std::string(kKfsExpected) + ": no column '" +
                  std::string(kKfsNames[static_cast<std::size_t>(required)]) + "'" + got());
    }
  }
  return header;
}

bool names_required_csv_columns(std::string_view header) {
  const auto names = split(header, ',');
  return std::all_of(kCsvRequired.begin(), kCsvRequired.end(), [&](std::string_view required) {
    return std::find(names.begin(), names.end(), required) != names.end();
  });
}

// --- curve resampling -------------------------------------------------------------------------

void check_curve_columns(const dem::Curve& curve, const char* which) {
  const std::size_t rows = curve.size();
  if (rows < 2) {
    throw std::invalid_argument(std::string("compare_curves: expected the ") + which +
                                " curve to have >= 2 rows, got " + std::to_string(rows));
  }
  if (curve.volumetric_strain.size() != rows || curve.q_kPa.size() != rows) {
    std::ostringstream msg;
    msg << "compare_curves: expected the " << which << " curve's columns to have " << rows
        << " rows (as axial_strain), got volumetric_strain " << curve.volumetric_strain.size()
        << " and q_kPa " << curve.q_kPa.size();
    throw std::invalid_argument(msg.str());
  }
  for (std::size_t i = 0; i < rows; ++i) {
    if (!std::isfinite(curve.axial_strain[i]) || !std::isfinite(curve.volumetric_strain[i]) ||
        !std::isfinite(curve.q_kPa[i])) {
      std::ostringstream msg;
      msg << "compare_curves: expected finite values in the " << which << " curve, got a "
          << "non-finite one at row " << i;
      throw std::invalid_argument(msg.str());
    }
  }
}

// Rows whose axial strain exceeds every earlier one: a single-valued interpolant.
std::vector<std::size_t> increasing_rows(const dem::Curve& curve) {
  std::vector<std::size_t> kept = {0};
  for (std::size_t i = 1; i < curve.size(); ++i) {
    if (curve.axial_strain[i] > curve.axial_strain[kept.back()]) kept.push_back(i);
  }
  return kept;
}

dem::Curve interpolate(const dem::Curve& curve, const std::vector<double>& grid) {
  const std::vector<std::size_t> rows = increasing_rows(curve);
  std::vector<double> x;
  x.reserve(rows.size());
  for (std::size_t r : rows) x.push_back(curve.axial_strain[r]);
  dem::Curve out;
  out.axial_strain = grid;
  out.volumetric_strain.reserve(grid.size());
  out.q_kPa.reserve(grid.size());
  for (double g : grid) {
    // Segment [k - 1, k] with x[k - 1] <= g <= x[k]; the grid lies within [x.front(), x.back()].
    std::size_t k = static_cast<std::size_t>(std::upper_bound(x.begin(), x.end(), g) - x.begin());
    k = std::clamp<std::size_t>(k, 1, x.size() - 1);
    const double t = (g - x[k - 1]) / (x[k] - x[k - 1]);
    const std::size_t a = rows[k - 1];
    const std::size_t b = rows[k];
    out.volumetric_strain.push_back(curve.volumetric_strain[a] +
                                    t * (curve.volumetric_strain[b] - curve.volumetric_strain[a]));
    out.q_kPa.push_back(curve.q_kPa[a] + t * (curve.q_kPa[b] - curve.q_kPa[a]));
  }
  return out;
}

// --- manifest --------------------------------------------------------------------------------

[[noreturn]] void fail_manifest(const fs::path& manifest, const std::string& where,
                                const std::string& what) {
  throw std::runtime_error(manifest.string() + ": " + where + what);
}

std::string test_where(std::size_t index) {
  return "test[" + std::to_string(index) + "]: ";
}

std::string type_name(const toml::value& v) {
  std::ostringstream s;
  s << v.type();
  return s.str();
}

std::string get_string(const toml::value& table, const std::string& key, const fs::path& manifest,
                       const std::string& where) {
  const toml::value& v = toml::find(table, key);
  if (!v.is_string()) {
    fail_manifest(manifest, where, "key '" + key + "': expected a string, got " + type_name(v));
  }
  return v.as_string().str;
}

double get_number(const toml::value& table, const std::string& key, const fs::path& manifest,
                  const std::string& where) {
  const toml::value& v = toml::find(table, key);
  if (v.is_integer()) return static_cast<double>(v.as_integer());
  if (v.is_floating()) return v.as_floating();
  fail_manifest(manifest, where, "key '" + key + "': expected a number, got " + type_name(v));
}

void check_keys(const toml::value& table, const std::vector<std::string>& allowed,
                const std::vector<std::string>& required, const fs::path& manifest,
                const std::string& where) {
  std::vector<std::string> present;
  for (const auto& [key, value] : table.as_table()) present.push_back(key);
  std::sort(present.begin(), present.end());  // report the same key whatever the hash order
  std::string allowed_list;
  for (const auto& key : allowed) allowed_list += (allowed_list.empty() ? "" : ", ") + key;
  for (const auto& key : present) {
    if (std::find(allowed.begin(), allowed.end(), key) == allowed.end()) {
      fail_manifest(manifest, where,
                    "unknown key '" + key + "' (expected one of " + allowed_list + ")");
    }
  }
  for (const auto& key : required) {
    if (!table.contains(key)) fail_manifest(manifest, where, "missing key '" + key + "'");
  }
}

TestRole parse_role(const std::string& name, const fs::path& manifest, const std::string& where) {
  if (name == "calibrate") return TestRole::kCalibrate;
  if (name == "diagnose") return TestRole::kDiagnose;
  if (name == "predict") return TestRole::kPredict;
  fail_manifest(manifest, where,
                "key 'role': expected calibrate, diagnose or predict, got '" + name + "'");
}

// The optional [repeatability] table, each key in its range.
Repeatability parse_repeatability(const toml::value& root, const fs::path& manifest) {
  Repeatability r;
  if (!root.contains("repeatability")) return r;
  const toml::value& table = toml::find(root, "repeatability");
  const std::string where = "[repeatability]: ";
  if (!table.is_table()) fail_manifest(manifest, where, "expected a table, got " + type_name(table));
  std::vector<std::string> allowed;
  for (const RepeatabilityKey& k : kRepeatabilityKeys) allowed.push_back(k.key);
  check_keys(table, allowed, {}, manifest, where);
  for (const RepeatabilityKey& k : kRepeatabilityKeys) {
    if (!table.contains(k.key)) continue;
    const double v = get_number(table, k.key, manifest, where);
    if (!(v > 0) || !(v <= k.max)) {
      std::ostringstream msg;
      msg << "key '" << k.key << "': expected a repeatability sd in (0, " << k.max << "], got " << v;
      fail_manifest(manifest, where, msg.str());
    }
    r.*k.sd = v;
  }
  return r;
}

}  // namespace

DataFormat parse_data_format(std::string_view name) {
  if (name == "kfs") return DataFormat::kKfs;
  if (name == "csv") return DataFormat::kCsv;
  if (name == "infer") return DataFormat::kInfer;
  throw std::invalid_argument("data format: expected kfs, csv or infer, got '" + std::string(name) +
                              "'");
}

std::string_view to_string(DataFormat format) {
  switch (format) {
    case DataFormat::kKfs:
      return "kfs";
    case DataFormat::kCsv:
      return "csv";
    case DataFormat::kInfer:
      break;
  }
  return "infer";
}

std::string_view to_string(TestRole role) {
  switch (role) {
    case TestRole::kCalibrate:
      return "calibrate";
    case TestRole::kDiagnose:
      return "diagnose";
    case TestRole::kPredict:
      break;
  }
  return "predict";
}

DataFormat infer_data_format(const fs::path& file) {
  const std::vector<std::string> lines = read_lines(file);
  if (to_lower(file.extension().string()) == ".csv") return DataFormat::kCsv;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    if (is_blank(lines[i]) || is_comment(lines[i])) continue;
    const std::string_view first = trim(lines[i]);
    if (kfs_header_text(first).starts_with("eps1")) return DataFormat::kKfs;
    if (names_required_csv_columns(first)) return DataFormat::kCsv;
    try {
      place_kfs_header(first, file, i + 1);
      return DataFormat::kKfs;  // the Karlsruhe names in another order
    } catch (const std::runtime_error&) {
    }
    fail_at(file, i + 1,
            "cannot infer the format: expected the Karlsruhe header (its column names, from 'eps1') or a "
            "CSV header naming axial_strain, volumetric_strain, q_kPa, got '" +
                std::string(first.substr(0, 80)) + "'");
  }
  throw std::runtime_error(file.string() + ": empty file (expected a header and data rows)");
}

MeasuredCurve read_kfs(const fs::path& file) {
  const std::vector<std::string> lines = read_lines(file);
  std::size_t i = 0;
  while (is_blank(lines[i])) ++i;  // read_lines guarantees a non-blank line
  const KfsHeader header = place_kfs_header(lines[i], file, i + 1);
  const std::size_t columns = header.names.size();
  // An optional units line ("[%] [%] ... [kPa] [-]"), then any blank lines.
  if (i + 1 < lines.size() && trim(lines[i + 1]).starts_with('[')) ++i;
  std::size_t header_lines = i + 1;
  while (header_lines < lines.size() && is_blank(lines[header_lines])) ++header_lines;

  MeasuredCurve out;
  dem::Curve& c = out.curve;
  for (i = header_lines; i < lines.size(); ++i) {
    if (is_blank(lines[i])) continue;
    const std::size_t line_number = i + 1;
    const auto fields = split_whitespace(lines[i]);
    if (fields.size() != columns) {
      fail_at(file, line_number,
              "expected " + std::to_string(columns) +
                  " tab-separated columns (or space-separated; as the header: " +
                  header.listing() + "), got " + std::to_string(fields.size()));
    }
    // Every field must be a number, the columns the curve does not use too.
    std::vector<double> row(columns);
    for (std::size_t k = 0; k < columns; ++k) {
      row[k] = parse_number(fields[k], file, line_number, header.names[k]);
    }
    const auto value = [&](KfsColumn k) { return row[*header.index[static_cast<std::size_t>(k)]]; };
    const double q = value(KfsColumn::kQ);
    const double sigma3 = value(KfsColumn::kP) - q / 3.0;  // p' = (sigma1 + 2 sigma3)/3
    c.axial_strain.push_back(value(KfsColumn::kEps1) / 100.0);
    c.volumetric_strain.push_back(value(KfsColumn::kEpsv) / 100.0);
    c.q_kPa.push_back(q);
    c.sigma3_kPa.push_back(sigma3);
    c.sigma1_kPa.push_back(sigma3 + q);
    if (!out.initial_void_ratio && header.index[static_cast<std::size_t>(KfsColumn::kVoidRatio)]) {
      out.initial_void_ratio = value(KfsColumn::kVoidRatio);
    }
  }
  if (c.size() == 0) {
    throw std::runtime_error(file.string() + ": expected data rows after the " +
                             std::to_string(header_lines) + " header lines, got none");
  }
  out.initial_sigma3_kPa = c.sigma3_kPa.front();
  return out;
}

MeasuredCurve read_csv_curve(const fs::path& file) {
  const std::vector<std::string> lines = read_lines(file);
  std::size_t i = 0;
  while (i < lines.size() && (is_blank(lines[i]) || is_comment(lines[i]))) ++i;
  // read_lines guarantees a non-blank line; it may still be a comment only.
  if (i == lines.size()) {
    throw std::runtime_error(file.string() + ": expected a CSV header line, got only comments");
  }
  const std::size_t header_line = i + 1;
  const auto header = split(lines[i], ',');
  const auto column = [&](std::string_view name) -> std::optional<std::size_t> {
    const auto it = std::find(header.begin(), header.end(), name);
    if (it == header.end()) return std::nullopt;
    return static_cast<std::size_t>(it - header.begin());
  };
  std::array<std::size_t, 3> required{};
  for (std::size_t k = 0; k < kCsvRequired.size(); ++k) {
    const auto index = column(kCsvRequired[k]);
    if (!index) {
      fail_at(file, header_line,
              "missing required column '" + std::string(kCsvRequired[k]) +
                  "' (expected a header naming axial_strain, volumetric_strain, q_kPa)");
    }
    required[k] = *index;
  }
  const auto sigma1 = column("sigma1_kPa");
  const auto sigma3 = column("sigma3_kPa");
  const auto void_ratio = column("void_ratio");

  MeasuredCurve out;
  dem::Curve& c = out.curve;
  for (++i; i < lines.size(); ++i) {
    if (is_blank(lines[i]) || is_comment(lines[i])) continue;
    const std::size_t line_number = i + 1;
    const auto fields = split(lines[i], ',');
    if (fields.size() != header.size()) {
      fail_at(file, line_number,
              "expected " + std::to_string(header.size()) +
                  " comma-separated columns (as the header), got " + std::to_string(fields.size()));
    }
    const auto number = [&](std::size_t k) {
      return parse_number(fields[k], file, line_number, header[k]);
    };
    c.axial_strain.push_back(number(required[0]));
    c.volumetric_strain.push_back(number(required[1]));
    c.q_kPa.push_back(number(required[2]));
    if (sigma1) c.sigma1_kPa.push_back(number(*sigma1));
    if (sigma3) c.sigma3_kPa.push_back(number(*sigma3));
    if (void_ratio && !out.initial_void_ratio) out.initial_void_ratio = number(*void_ratio);
  }
  if (c.size() == 0) {
    fail_at(file, header_line, "expected data rows after the header, got none");
  }
  if (sigma3) out.initial_sigma3_kPa = c.sigma3_kPa.front();
  return out;
}

MeasuredCurve read_measured_curve(const fs::path& file, DataFormat format) {
  if (format == DataFormat::kInfer) format = infer_data_format(file);
  return format == DataFormat::kKfs ? read_kfs(file) : read_csv_curve(file);
}

double Repeatability::sd(const std::string& property, double value) const {
  for (const RepeatabilityKey& k : kRepeatabilityKeys)
    if (property == k.property) return k.relative ? this->*k.sd * std::abs(value) : this->*k.sd;
  throw std::invalid_argument("'" + property + "' has no repeatability (expected E_MPa, nu, "
                              "phi_peak_deg, psi_deg, q_peak_kPa or q_residual_kPa)");
}

MeasuredSet read_manifest(const fs::path& manifest) {
  toml::value root;
  try {
    root = toml::parse(manifest);
  } catch (const std::exception& e) {
    throw std::runtime_error(manifest.string() + ": cannot parse the TOML manifest: " + e.what());
  }
  check_keys(root, {"name", "e_min", "e_max", "repeatability", "test"}, {"name", "test"}, manifest, "");
  MeasuredSet set;
  set.repeatability = parse_repeatability(root, manifest);
  set.name = get_string(root, "name", manifest, "");
  if (set.name.empty()) fail_manifest(manifest, "", "key 'name': expected a non-empty string");
  if (root.contains("e_min") != root.contains("e_max"))
    fail_manifest(manifest, "", "keys 'e_min' and 'e_max': give both limiting void ratios or neither");
  if (root.contains("e_min")) {
    const double lo = get_number(root, "e_min", manifest, ""), hi = get_number(root, "e_max", manifest, "");
    if (!(lo > 0) || !(hi > lo) || !std::isfinite(hi)) {
      std::ostringstream msg;
      msg << "keys 'e_min' and 'e_max': expected 0 < e_min < e_max (finite), got " << lo << " and " << hi;
      fail_manifest(manifest, "", msg.str());
    }
    set.e_min = lo, set.e_max = hi;
  }
  const toml::value& tests = toml::find(root, "test");
  if (!tests.is_array() || tests.as_array().empty()) {
    fail_manifest(
        manifest, "",
        "key 'test': expected a non-empty array of tables [[test]], got " + type_name(tests));
  }
  const fs::path folder = manifest.parent_path();
  for (std::size_t index = 0; index < tests.as_array().size(); ++index) {
    const toml::value& entry = tests.as_array()[index];
    const std::string where = test_where(index);
    if (!entry.is_table()) {
      fail_manifest(manifest, where, "expected a table [[test]], got " + type_name(entry));
    }
    check_keys(entry, {"file", "format", "confinement_kPa", "role", "initial_void_ratio"},
               {"file", "confinement_kPa", "role"}, manifest, where);
    MeasuredTest test;
    test.file = get_string(entry, "file", manifest, where);
    test.path = fs::path(test.file).is_absolute() ? fs::path(test.file) : folder / test.file;
    test.path = test.path.lexically_normal();
    if (entry.contains("format")) {
      const std::string format = get_string(entry, "format", manifest, where);
      if (format != "kfs" && format != "csv") {
        fail_manifest(manifest, where, "key 'format': expected kfs or csv, got '" + format + "'");
      }
      test.format = parse_data_format(format);
    }
    test.confinement_kPa = get_number(entry, "confinement_kPa", manifest, where);
    if (!(test.confinement_kPa > 0.0) || !std::isfinite(test.confinement_kPa)) {
      std::ostringstream msg;
      msg << "key 'confinement_kPa': expected a positive pressure in kPa, got "
          << test.confinement_kPa;
      fail_manifest(manifest, where, msg.str());
    }
    test.role = parse_role(get_string(entry, "role", manifest, where), manifest, where);
    if (entry.contains("initial_void_ratio")) {
      const double e0 = get_number(entry, "initial_void_ratio", manifest, where);
      if (!(e0 > 0.0) || !std::isfinite(e0)) {
        std::ostringstream msg;
        msg << "key 'initial_void_ratio': expected a positive void ratio, got " << e0;
        fail_manifest(manifest, where, msg.str());
      }
      test.initial_void_ratio = e0;
    }

    MeasuredCurve measured;
    try {
      if (test.format == DataFormat::kInfer) test.format = infer_data_format(test.path);
      measured = read_measured_curve(test.path, test.format);
    } catch (const std::exception& e) {
      fail_manifest(manifest, where, std::string("key 'file': ") + e.what());
    }
    if (!test.initial_void_ratio) test.initial_void_ratio = measured.initial_void_ratio;
    test.initial_sigma3_kPa = measured.initial_sigma3_kPa;
    test.curve = std::move(measured.curve);
    set.tests.push_back(std::move(test));
  }
  return set;
}

ResampledPair resample_on_common_grid(const dem::Curve& simulated, const dem::Curve& measured,
                                      const ComparisonOptions& options) {
  if (options.grid_points < 2) {
    throw std::invalid_argument("compare_curves: expected grid_points >= 2, got " +
                                std::to_string(options.grid_points));
  }
  check_curve_columns(simulated, "simulated");
  check_curve_columns(measured, "measured");
  // The interpolant runs from the first row to the largest strain (see increasing_rows).
  const auto range = [](const dem::Curve& c) {
    return std::pair{c.axial_strain.front(),
                     *std::max_element(c.axial_strain.begin(), c.axial_strain.end())};
  };
  const auto [sim_from, sim_to] = range(simulated);
  const auto [meas_from, meas_to] = range(measured);
  const double from = std::max(sim_from, meas_from);
  const double to = std::min(sim_to, meas_to);
  if (!(to > from)) {
    std::ostringstream msg;
    msg << "compare_curves: expected overlapping axial-strain ranges, got simulated [" << sim_from
        << ", " << sim_to << "] and measured [" << meas_from << ", " << meas_to << "]";
    throw std::invalid_argument(msg.str());
  }
  ResampledPair out;
  out.axial_strain.resize(options.grid_points);
  const double n = static_cast<double>(options.grid_points - 1);
  for (std::size_t k = 0; k < options.grid_points; ++k) {
    out.axial_strain[k] = from + (to - from) * (static_cast<double>(k) / n);
  }
  out.axial_strain.back() = to;  // exactly, so the last point never falls outside a curve
  out.simulated = interpolate(simulated, out.axial_strain);
  out.measured = interpolate(measured, out.axial_strain);
  return out;
}

CurveErrors compare_curves(const dem::Curve& simulated, const dem::Curve& measured,
                           const ComparisonOptions& options) {
  const ResampledPair pair = resample_on_common_grid(simulated, measured, options);
  const std::vector<double>& q_meas = pair.measured.q_kPa;
  const std::vector<double>& ev_meas = pair.measured.volumetric_strain;
  const double q_scale = *std::max_element(q_meas.begin(), q_meas.end());
  const auto [ev_lo, ev_hi] = std::minmax_element(ev_meas.begin(), ev_meas.end());
  const double ev_scale = *ev_hi - *ev_lo;
  if (!(q_scale > 0.0)) {
    throw std::invalid_argument("compare_curves: expected max(q_meas) > 0 on the overlap, got " +
                                std::to_string(q_scale));
  }
  if (!(ev_scale > 0.0)) {
    throw std::invalid_argument(
        "compare_curves: expected the measured eps_v to vary on the overlap, got a constant");
  }
  double q_sq = 0.0;
  double ev_sq = 0.0;
  for (std::size_t k = 0; k < pair.axial_strain.size(); ++k) {
    const double dq = pair.simulated.q_kPa[k] - q_meas[k];
    const double dev = pair.simulated.volumetric_strain[k] - ev_meas[k];
    q_sq += dq * dq;
    ev_sq += dev * dev;
  }
  const double n = static_cast<double>(pair.axial_strain.size());
  CurveErrors out;
  out.nrmse_q = std::sqrt(q_sq / n) / q_scale;
  out.nrmse_ev = std::sqrt(ev_sq / n) / ev_scale;
  out.axial_strain_from = pair.axial_strain.front();
  out.axial_strain_to = pair.axial_strain.back();
  return out;
}

}  // namespace workflows
