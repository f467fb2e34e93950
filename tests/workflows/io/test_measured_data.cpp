// Readers for measured triaxial data (kfs, csv), the manifest, and the curve error metrics; on
// small hand-written files, and on the real Karlsruhe fine sand series through its manifest.
#include <gtest/gtest.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <stdexcept>
#include <string>

#include "workflows/io/measured_data.hpp"
#include "workflows/lab/macro_properties.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;

// A fresh folder per test (and process), removed afterwards.
class MeasuredDataFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    dir_ = fs::path(::testing::TempDir()) /
           ("demcal_measured_" + std::string(info->name()) + "_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }

  fs::path write(const std::string& name, const std::string& text) const {
    const fs::path path = dir_ / name;
    std::ofstream(path, std::ios::binary) << text;
    return path;
  }

  fs::path dir_;
};

// Runs `read` and returns the std::runtime_error message, or "no exception".
template <typename Read>
std::string error_of(Read read) {
  try {
    read();
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "no exception";
}

bool contains(const std::string& text, const std::string& part) {
  return text.find(part) != std::string::npos;
}

const std::string kKfsHeader =
    "eps1        epsv      eps3             epsq       Void ratio    q           p          eta = "
    "q/p  \r\n"
    "[%]         [%]       [%]              [%]        [%]           [kPa]       [kPa]      "
    "[-]\r\n"
    "\r\n";

// Four rows; the third is a load-pause dip in q (data, not an error).
const std::string kKfsRows =
    "0\t0\t0\t0\t0.735\t3.0\t101.0\t0.0297\r\n"
    "0.5\t0.2\t-0.15\t0.4333\t0.7315\t150.0\t150.0\t1.0\r\n"
    "1.0\t0.1\t-0.45\t0.9667\t0.7333\t120.0\t140.0\t0.857\r\n"
    "2.0\t-0.5\t-1.25\t2.1667\t0.7437\t300.0\t200.0\t1.5\r\n";

const fs::path kSource = DEMCAL_SOURCE_DIR;

TEST_F(MeasuredDataFiles, KfsReaderConvertsUnitsAndStresses) {
  const fs::path file = write("T1.dat", kKfsHeader + kKfsRows);
  const MeasuredCurve m = read_kfs(file);
  const dem::Curve& c = m.curve;
  ASSERT_EQ(c.size(), 4u) << "expected 4 rows";
  EXPECT_NEAR(c.axial_strain[1], 0.005, 1e-15);
  EXPECT_NEAR(c.volumetric_strain[3], -0.005, 1e-15);
  EXPECT_NEAR(c.q_kPa[2], 120.0, 1e-12) << "the dip is kept as recorded";
  // sigma3 = p - q/3, sigma1 = sigma3 + q
  EXPECT_NEAR(c.sigma3_kPa[1], 100.0, 1e-12);
  EXPECT_NEAR(c.sigma1_kPa[1], 250.0, 1e-12);
  EXPECT_NEAR(c.sigma3_kPa[3], 100.0, 1e-12);
  ASSERT_TRUE(m.initial_void_ratio.has_value());
  EXPECT_NEAR(*m.initial_void_ratio, 0.735, 1e-15);
  ASSERT_TRUE(m.initial_sigma3_kPa.has_value());
  EXPECT_NEAR(*m.initial_sigma3_kPa, 100.0, 1e-12);
  // Trailing blank lines and LF-only line ends are fine too.
  const fs::path lf = write("T2.dat", kKfsHeader + "0\t0\t0\t0\t0.7\t1\t50\t0.02\n\n\n");
  EXPECT_EQ(read_kfs(lf).curve.size(), 1u);
}

TEST_F(MeasuredDataFiles, KfsReaderRejectsMalformedFilesNamingFileAndLine) {
  // Line numbers count the 3 header lines: the 2nd data row is line 5.
  const fs::path short_row = write(
      "short.dat", kKfsHeader + "0\t0\t0\t0\t0.7\t1\t50\t0.02\r\n0.1\t0\t0\t0\t0.7\t9\t53\r\n");
  std::string e = error_of([&] { read_kfs(short_row); });
  EXPECT_TRUE(contains(e, short_row.string() + ":5: expected 8 tab-separated columns")) << e;
  EXPECT_TRUE(contains(e, "got 7")) << e;

  const fs::path text = write("text.dat", kKfsHeader + "0\t0\t0\t0\t0.7\tabc\t50\t0.02\r\n");
  e = error_of([&] { read_kfs(text); });
  EXPECT_TRUE(contains(e, "text.dat:4: column 'q': expected a finite number, got 'abc'")) << e;

  const fs::path nan = write("nan.dat", kKfsHeader + "0\t0\t0\t0\t0.7\t1\tnan\t0.02\r\n");
  e = error_of([&] { read_kfs(nan); });
  EXPECT_TRUE(contains(e, "nan.dat:4: column 'p': expected a finite number, got 'nan'")) << e;

  const fs::path empty = write("empty.dat", "");
  e = error_of([&] { read_kfs(empty); });
  EXPECT_TRUE(contains(e, "empty.dat: empty file")) << e;

  const fs::path header_only = write("header.dat", kKfsHeader);
  e = error_of([&] { read_kfs(header_only); });
  EXPECT_TRUE(contains(e, "header.dat: expected data rows after the 3 header lines")) << e;

  const fs::path not_kfs = write("other.dat", "time,force\r\n0,1\r\n");
  e = error_of([&] { read_kfs(not_kfs); });
  EXPECT_TRUE(contains(e, "other.dat:1: expected the Karlsruhe header")) << e;

  e = error_of([&] { read_kfs(dir_ / "missing.dat"); });
  EXPECT_TRUE(contains(e, "missing.dat: cannot open")) << e;
}

// The variants of the database's headers: the columns are placed by name. Each file holds the
// same two rows, so each must give the same numbers.
void expect_two_kfs_rows(const MeasuredCurve& m, const std::string& variant) {
  const dem::Curve& c = m.curve;
  ASSERT_EQ(c.size(), 2u) << variant << ": expected 2 rows, got " << c.size();
  EXPECT_NEAR(c.axial_strain[1], 0.005, 1e-15) << variant;
  EXPECT_NEAR(c.volumetric_strain[1], 0.002, 1e-15) << variant;
  EXPECT_NEAR(c.q_kPa[1], 150.0, 1e-12) << variant;
  EXPECT_NEAR(c.sigma3_kPa[1], 100.0, 1e-12) << variant;  // p - q/3 = 150 - 50
  EXPECT_NEAR(c.sigma1_kPa[1], 250.0, 1e-12) << variant;
  ASSERT_TRUE(m.initial_void_ratio.has_value()) << variant;
  EXPECT_NEAR(*m.initial_void_ratio, 0.735, 1e-15) << variant;
  ASSERT_TRUE(m.initial_sigma3_kPa.has_value()) << variant;
  EXPECT_NEAR(*m.initial_sigma3_kPa, 100.0, 1e-12) << variant;  // 101 - 3/3
}

const std::string kTwoKfsRows =
    "0\t0\t0\t0\t0.735\t3.0\t101.0\t0.0297\r\n"
    "0.5\t0.2\t-0.15\t0.4333\t0.7315\t150.0\t150.0\t1.0\r\n";

TEST_F(MeasuredDataFiles, KfsReaderTakesTheUsualHeaderWithUnitsLine) {
  const fs::path file = write("usual.dat", kKfsHeader + kTwoKfsRows);
  EXPECT_EQ(infer_data_format(file), DataFormat::kKfs);
  expect_two_kfs_rows(read_kfs(file), "usual header");
}

TEST_F(MeasuredDataFiles, KfsReaderTakesPorenzahlAfterStarsWithoutUnitsLine) {
  // The variant of the database: one header line, "**" first, German for void ratio.
  const fs::path file =
      write("stars.dat", "** eps1  epsv  eps3  epsq  Porenzahl  q  p  eta\r\n" + kTwoKfsRows);
  EXPECT_EQ(infer_data_format(file), DataFormat::kKfs);
  expect_two_kfs_rows(read_kfs(file), "** and Porenzahl, no units");
  expect_two_kfs_rows(read_measured_curve(file), "** and Porenzahl, inferred");
}

TEST_F(MeasuredDataFiles, KfsReaderTakesPorenzahlWithUnitsLineAndNoStars) {
  const fs::path file = write("porenzahl.dat",
                              "eps1\tepsv\teps3\tepsq\tPorenzahl\tq\tp\teta\n"
                              "[%]\t[%]\t[%]\t[%]\t[-]\t[kPa]\t[kPa]\t[-]\n" +
                                  kTwoKfsRows);
  expect_two_kfs_rows(read_kfs(file), "Porenzahl with units");
}

TEST_F(MeasuredDataFiles, KfsReaderTakesVoidRatioAfterStarsWithUnitsLine) {
  const fs::path file = write("stars_units.dat", "**" + kKfsHeader + kTwoKfsRows);
  EXPECT_EQ(infer_data_format(file), DataFormat::kKfs);
  expect_two_kfs_rows(read_kfs(file), "** and Void ratio, with units");
}

TEST_F(MeasuredDataFiles, KfsReaderTakesVoidRatioWithoutUnitsLineOrBlankLine) {
  const fs::path file =
      write("no_units.dat", "eps1 epsv eps3 epsq Void ratio q p eta = q/p\n" + kTwoKfsRows);
  expect_two_kfs_rows(read_kfs(file), "Void ratio, no units");
}

TEST_F(MeasuredDataFiles, KfsReaderPlacesColumnsByNameInAnyOrder) {
  // The same rows with the columns reordered (q and p first, e last) and space-separated.
  const fs::path file = write("reordered.dat",
                              "** q p eps1 epsv eta eps3 epsq porenzahl\n"
                              "3.0 101.0 0 0 0.0297 0 0 0.735\n"
                              "150.0 150.0 0.5 0.2 1.0 -0.15 0.4333 0.7315\n");
  EXPECT_EQ(infer_data_format(file), DataFormat::kKfs);
  expect_two_kfs_rows(read_kfs(file), "reordered");
  // Without a void ratio column the curve is read and the void ratio is unknown.
  const fs::path no_e = write("no_e.dat", "eps1\tepsv\tq\tp\n0\t0\t3\t101\n0.5\t0.2\t150\t150\n");
  const MeasuredCurve m = read_kfs(no_e);
  ASSERT_EQ(m.curve.size(), 2u);
  EXPECT_NEAR(m.curve.sigma3_kPa[1], 100.0, 1e-12);
  EXPECT_FALSE(m.initial_void_ratio.has_value());
}

TEST_F(MeasuredDataFiles, KfsHeaderThatCannotBePlacedNamesFileLineAndExpectation) {
  const fs::path unknown =
      write("unknown.dat", "\n** eps1  epsv  eps3  epsq  Dichte  q  p  eta\n" + kTwoKfsRows);
  std::string e = error_of([&] { read_kfs(unknown); });
  EXPECT_TRUE(contains(e, unknown.string() + ":2: expected the Karlsruhe header 'eps1 epsv eps3 "
                                             "epsq Void ratio q p eta'"))
      << e;
  EXPECT_TRUE(contains(e, "'Porenzahl' for 'Void ratio'")) << e;
  EXPECT_TRUE(contains(e, "cannot place 'Dichte'")) << e;

  const fs::path twice = write("twice.dat", "eps1 epsv q q p\n0 0 1 1 50\n");
  e = error_of([&] { read_kfs(twice); });
  EXPECT_TRUE(contains(e, "twice.dat:1: expected the Karlsruhe header")) << e;
  EXPECT_TRUE(contains(e, "the column 'q' is named twice")) << e;

  const fs::path no_p = write("no_p.dat", "eps1 epsv eps3 epsq Porenzahl q eta\n0 0 0 0 1 1 1\n");
  e = error_of([&] { read_kfs(no_p); });
  EXPECT_TRUE(contains(e, "no_p.dat:1: expected the Karlsruhe header")) << e;
  EXPECT_TRUE(contains(e, "no column 'p'")) << e;

  // A row that does not match the header's columns names its line (header + units = 2 lines).
  const fs::path ragged = write("ragged.dat",
                                "** eps1 epsv eps3 epsq Porenzahl q p eta\n[%] [%] [%] [%] [-] "
                                "[kPa] [kPa] [-]\n0 0 0 0 0.7 1 50\n");
  e = error_of([&] { read_kfs(ragged); });
  EXPECT_TRUE(contains(e, "ragged.dat:3: expected 8 tab-separated columns")) << e;
  EXPECT_TRUE(contains(e, "got 7")) << e;
}

TEST_F(MeasuredDataFiles, CsvReaderTakesColumnsInAnyOrderWithExtras) {
  const fs::path file = write("run.csv",
                              "# a comment line\r\n"
                              "q_kPa, step ,sigma3_kPa,axial_strain,volumetric_strain\r\n"
                              "1.5,a,100,0,0\r\n"
                              "\r\n"
                              "80.25,b,100,0.01,0.002\r\n"
                              "120,c,100.5,0.02,-0.001\r\n");
  const MeasuredCurve m = read_csv_curve(file);
  const dem::Curve& c = m.curve;
  ASSERT_EQ(c.size(), 3u);
  EXPECT_NEAR(c.q_kPa[1], 80.25, 1e-12);
  EXPECT_NEAR(c.axial_strain[2], 0.02, 1e-15);
  EXPECT_NEAR(c.volumetric_strain[2], -0.001, 1e-15);
  ASSERT_EQ(c.sigma3_kPa.size(), 3u);
  EXPECT_NEAR(c.sigma3_kPa[2], 100.5, 1e-12);
  EXPECT_TRUE(c.sigma1_kPa.empty()) << "expected no sigma1 column, got " << c.sigma1_kPa.size();
  ASSERT_TRUE(m.initial_sigma3_kPa.has_value());
  EXPECT_NEAR(*m.initial_sigma3_kPa, 100.0, 1e-12);
  EXPECT_FALSE(m.initial_void_ratio.has_value());
}

TEST_F(MeasuredDataFiles, CsvReaderRejectsMalformedFilesNamingFileAndLine) {
  const fs::path missing = write("missing.csv", "axial_strain,q_kPa\n0,1\n");
  std::string e = error_of([&] { read_csv_curve(missing); });
  EXPECT_TRUE(contains(e, "missing.csv:1: missing required column 'volumetric_strain'")) << e;

  const fs::path ragged =
      write("ragged.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n0.1,0.01\n");
  e = error_of([&] { read_csv_curve(ragged); });
  EXPECT_TRUE(
      contains(e, "ragged.csv:3: expected 3 comma-separated columns (as the header), got 2"))
      << e;

  const fs::path text = write("text.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n0.1,x,2\n");
  e = error_of([&] { read_csv_curve(text); });
  EXPECT_TRUE(
      contains(e, "text.csv:3: column 'volumetric_strain': expected a finite number, got 'x'"))
      << e;

  const fs::path nan = write("nan.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,NaN\n");
  e = error_of([&] { read_csv_curve(nan); });
  EXPECT_TRUE(contains(e, "nan.csv:2: column 'q_kPa': expected a finite number, got 'NaN'")) << e;

  const fs::path empty = write("empty.csv", "\r\n\r\n");
  e = error_of([&] { read_csv_curve(empty); });
  EXPECT_TRUE(contains(e, "empty.csv: empty file")) << e;

  const fs::path header_only = write("header.csv", "axial_strain,volumetric_strain,q_kPa\n");
  e = error_of([&] { read_csv_curve(header_only); });
  EXPECT_TRUE(contains(e, "header.csv:1: expected data rows after the header, got none")) << e;
}

TEST_F(MeasuredDataFiles, FormatIsInferredOrForced) {
  const fs::path kfs = write("a.dat", kKfsHeader + kKfsRows);
  const fs::path csv_ext = write("b.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n");
  const fs::path csv_header = write("c.txt", "q_kPa,axial_strain,volumetric_strain\n1,0,0\n");
  const fs::path neither = write("d.txt", "hello world\n");
  EXPECT_EQ(infer_data_format(kfs), DataFormat::kKfs);
  EXPECT_EQ(infer_data_format(csv_ext), DataFormat::kCsv);
  EXPECT_EQ(infer_data_format(csv_header), DataFormat::kCsv);
  std::string e = error_of([&] { infer_data_format(neither); });
  EXPECT_TRUE(contains(e, "d.txt:1: cannot infer the format")) << e;

  EXPECT_EQ(read_measured_curve(kfs).curve.size(), 4u);
  EXPECT_EQ(read_measured_curve(csv_header).curve.size(), 1u);
  // Forcing csv onto a kfs file fails on its header.
  e = error_of([&] { read_measured_curve(kfs, DataFormat::kCsv); });
  EXPECT_TRUE(contains(e, "a.dat:1: missing required column 'axial_strain'")) << e;

  EXPECT_EQ(parse_data_format("kfs"), DataFormat::kKfs);
  EXPECT_EQ(parse_data_format("csv"), DataFormat::kCsv);
  EXPECT_THROW(parse_data_format("xlsx"), std::invalid_argument);
}

TEST_F(MeasuredDataFiles, ManifestLoadsTestsRelativeToItsFolder) {
  fs::create_directories(dir_ / "runs");
  write("runs/one.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n0.1,0.01,50\n");
  const fs::path absolute = write("two.dat", kKfsHeader + kKfsRows);
  const fs::path manifest = write("set/manifest.toml", "");  // folder first
  fs::create_directories(dir_ / "set");
  std::ofstream(manifest) << "name = \"demo\"\n"
                             "[[test]]\n"
                             "file = \"../runs/one.csv\"\n"
                             "confinement_kPa = 50.5\n"
                             "role = \"diagnose\"\n"
                             "initial_void_ratio = 0.8\n"
                             "[[test]]\n"
                             "file = \""
                          << absolute.string()
                          << "\"\n"
                             "format = \"kfs\"\n"
                             "confinement_kPa = 100\n"
                             "role = \"predict\"\n";
  const MeasuredSet set = read_manifest(manifest);
  EXPECT_EQ(set.name, "demo");
  ASSERT_EQ(set.tests.size(), 2u);
  const MeasuredTest& one = set.tests[0];
  EXPECT_EQ(one.path, (dir_ / "runs/one.csv").lexically_normal());
  EXPECT_EQ(one.format, DataFormat::kCsv);
  EXPECT_EQ(one.role, TestRole::kDiagnose);
  EXPECT_NEAR(one.confinement_kPa, 50.5, 1e-12);
  ASSERT_TRUE(one.initial_void_ratio.has_value());
  EXPECT_NEAR(*one.initial_void_ratio, 0.8, 1e-15);
  EXPECT_EQ(one.curve.size(), 2u);
  EXPECT_NEAR(one.curve.q_kPa[1], 50.0, 1e-12);
  const MeasuredTest& two = set.tests[1];
  EXPECT_EQ(two.format, DataFormat::kKfs);
  EXPECT_EQ(two.role, TestRole::kPredict);
  EXPECT_NEAR(two.confinement_kPa, 100.0, 1e-12) << "an integer TOML value is a pressure too";
  ASSERT_TRUE(two.initial_void_ratio.has_value()) << "expected e0 from the file's first row";
  EXPECT_NEAR(*two.initial_void_ratio, 0.735, 1e-15);
  ASSERT_TRUE(two.initial_sigma3_kPa.has_value());
  EXPECT_NEAR(*two.initial_sigma3_kPa, 100.0, 1e-12);
  EXPECT_EQ(two.curve.size(), 4u);
}

TEST_F(MeasuredDataFiles, ManifestErrorsNameTheKeyAndTheTestIndex) {
  write("ok.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n0.1,0.01,50\n");
  const std::string good =
      "[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = 100\nrole = \"calibrate\"\n";
  const auto error_for = [&](const std::string& name, const std::string& text) {
    const fs::path m = write(name, text);
    return error_of([&] { read_manifest(m); });
  };
  std::string e = error_for("unknown.toml", "name = \"x\"\n" + good + good + "colour = 1\n");
  EXPECT_TRUE(contains(e, "unknown.toml: test[1]: unknown key 'colour'")) << e;

  e = error_for("missing.toml",
                "name = \"x\"\n" + good + "[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = 100\n");
  EXPECT_TRUE(contains(e, "missing.toml: test[1]: missing key 'role'")) << e;

  e = error_for(
      "role.toml",
      "name = \"x\"\n[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = 100\nrole = \"fit\"\n");
  EXPECT_TRUE(contains(e,
                       "role.toml: test[0]: key 'role': expected calibrate, diagnose or "
                       "predict, got 'fit'"))
      << e;

  e = error_for(
      "zero.toml",
      "name = \"x\"\n[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = 0\nrole = \"predict\"\n");
  EXPECT_TRUE(contains(e,
                       "zero.toml: test[0]: key 'confinement_kPa': expected a positive "
                       "pressure in kPa, got 0"))
      << e;

  e = error_for("text.toml",
                "name = \"x\"\n[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = "
                "\"100\"\nrole = \"predict\"\n");
  EXPECT_TRUE(contains(e, "test[0]: key 'confinement_kPa': expected a number, got string")) << e;

  e = error_for("format.toml",
                "name = \"x\"\n[[test]]\nfile = \"ok.csv\"\nformat = \"xls\"\n"
                "confinement_kPa = 100\nrole = \"predict\"\n");
  EXPECT_TRUE(contains(e, "test[0]: key 'format': expected kfs or csv, got 'xls'")) << e;

  e = error_for("noname.toml", good);
  EXPECT_TRUE(contains(e, "noname.toml: missing key 'name'")) << e;

  e = error_for("top.toml", "name = \"x\"\nversion = 2\n" + good);
  EXPECT_TRUE(contains(e, "top.toml: unknown key 'version'")) << e;

  e = error_for("nofile.toml",
                "name = \"x\"\n[[test]]\nfile = \"gone.csv\"\nconfinement_kPa = "
                "100\nrole = \"predict\"\n");
  EXPECT_TRUE(contains(e, "nofile.toml: test[0]: key 'file': ")) << e;
  EXPECT_TRUE(contains(e, "gone.csv: cannot open")) << e;

  e = error_for("syntax.toml", "name = \n");
  EXPECT_TRUE(contains(e, "syntax.toml: cannot parse the TOML manifest")) << e;

  e = error_for("half.toml", "name = \"x\"\ne_min = 0.6\n" + good);
  EXPECT_TRUE(contains(e, "half.toml: keys 'e_min' and 'e_max': give both")) << e;

  e = error_for("order.toml", "name = \"x\"\ne_min = 0.9\ne_max = 0.6\n" + good);
  EXPECT_TRUE(contains(e, "order.toml: keys 'e_min' and 'e_max': expected 0 < e_min < e_max")) << e;
}

TEST_F(MeasuredDataFiles, ManifestGivesTheSandsLimitingVoidRatios) {
  write("ok.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n0.1,0.01,50\n");
  const fs::path m = write("limits.toml", "name = \"x\"\ne_min = 0.677\ne_max = 1.054\n"
                                          "[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = 100\n"
                                          "role = \"calibrate\"\ninitial_void_ratio = 0.735\n");
  const MeasuredSet set = read_manifest(m);
  ASSERT_TRUE(set.e_min && set.e_max);
  EXPECT_EQ(*set.e_min, 0.677);
  EXPECT_EQ(*set.e_max, 1.054);
}

// The lab's repeatability sds: defaults when absent, the manifest's when given, each in its range.
TEST_F(MeasuredDataFiles, ManifestGivesTheLabsRepeatabilityWithDefaultsAndRanges) {
  write("ok.csv", "axial_strain,volumetric_strain,q_kPa\n0,0,1\n0.1,0.01,50\n");
  const std::string test = "[[test]]\nfile = \"ok.csv\"\nconfinement_kPa = 100\nrole = \"calibrate\"\n";
  const MeasuredSet plain = read_manifest(write("plain.toml", "name = \"x\"\n" + test));
  EXPECT_DOUBLE_EQ(plain.repeatability.sd("E_MPa", 80), 4.0) << "5 % by default";
  EXPECT_DOUBLE_EQ(plain.repeatability.sd("phi_peak_deg", 40), 0.75);
  EXPECT_DOUBLE_EQ(plain.repeatability.sd("psi_deg", 10), 1.5);

  const MeasuredSet lab = read_manifest(write(
      "lab.toml", "name = \"x\"\n" + test + "[repeatability]\nE_relative = 0.1\npsi_deg = 2\n"));
  EXPECT_DOUBLE_EQ(lab.repeatability.sd("E_MPa", -80), 8.0) << "relative to |value|";
  EXPECT_DOUBLE_EQ(lab.repeatability.sd("psi_deg", 10), 2.0);
  EXPECT_DOUBLE_EQ(lab.repeatability.sd("q_residual_kPa", 300), 15.0) << "the default kept";
  EXPECT_THROW(lab.repeatability.sd("porosity", 0.4), std::invalid_argument);

  auto error_for = [&](const std::string& name, const std::string& table) {
    const fs::path m = write(name, "name = \"x\"\n" + test + "[repeatability]\n" + table);
    return error_of([&] { read_manifest(m); });
  };
  std::string e = error_for("zero.toml", "phi_peak_deg = 0\n");
  EXPECT_TRUE(contains(e, "zero.toml: [repeatability]: key 'phi_peak_deg': expected a repeatability sd in (0, 20], got 0")) << e;
  e = error_for("big.toml", "E_relative = 5\n");
  EXPECT_TRUE(contains(e, "key 'E_relative': expected a repeatability sd in (0, 1], got 5")) << e;
  e = error_for("nan.toml", "nu = nan\n");
  EXPECT_TRUE(contains(e, "key 'nu': expected a repeatability sd in (0, 0.5], got nan")) << e;
  e = error_for("typo.toml", "E_rel = 0.1\n");
  EXPECT_TRUE(contains(e, "[repeatability]: unknown key 'E_rel' (expected one of E_relative,")) << e;
}

TEST(MeasuredSetIndex, ATestsPositionInItsSetAndAForeignTestIsALogicError) {
  workflows::MeasuredSet set, other;
  set.name = "set A";
  set.tests.resize(3);
  other.tests.resize(1);
  EXPECT_EQ(set.index_of(&set.tests[0]), 0u);
  EXPECT_EQ(set.index_of(&set.tests[2]), 2u);
  try {
    set.index_of(&other.tests[0]);
    FAIL() << "a test of another set has no position here";
  } catch (const std::logic_error& e) {
    EXPECT_NE(std::string(e.what()).find("set A"), std::string::npos) << e.what();
  }
  EXPECT_THROW(set.index_of(set.tests.data() + 3), std::logic_error);  // one past the end
}

TEST(CurveErrors, HandExampleWithAConstantOffsetAndADoubledSlope) {
  // Measured on [0, 0.1]: q = 1000 eps, ev = 0.1 eps. Simulated on [0, 0.2]: q = 10 + 1000 eps,
  // ev = 0.2 eps. Overlap [0, 0.1] on 3 points: q differs by 10 everywhere, ev by 0, .005, .01.
  dem::Curve measured{{0.0, 0.1}, {0.0, 0.01}, {0.0, 100.0}, {}, {}};
  dem::Curve simulated{{0.0, 0.2}, {0.0, 0.04}, {10.0, 210.0}, {}, {}};
  const CurveErrors e = compare_curves(simulated, measured, ComparisonOptions{3});
  EXPECT_NEAR(e.nrmse_q, 10.0 / 100.0, 1e-14);
  EXPECT_NEAR(e.nrmse_ev, std::sqrt((0.0 + 25e-6 + 1e-4) / 3.0) / 0.01, 1e-14);
  EXPECT_NEAR(e.axial_strain_from, 0.0, 1e-15);
  EXPECT_NEAR(e.axial_strain_to, 0.1, 1e-15);
}

TEST(CurveErrors, HandExampleOnThePartialOverlapOfTwoSamplings) {
  // Measured q = 100, 300, 200 at eps 0.00, 0.02, 0.04; simulated q = 0 + 10000 eps on
  // [0.01, 0.05]. Overlap [0.01, 0.04] on 4 points (0.01, 0.02, 0.03, 0.04):
  //   q_meas = 200, 300, 250, 200;  q_sim = 100, 200, 300, 400;  dq = -100, -100, 50, 200.
  //   ev_meas = 0.5 q_meas * 1e-4 -> 0.010, 0.015, 0.0125, 0.010 (range 0.005); ev_sim = 0.
  dem::Curve measured{{0.0, 0.02, 0.04}, {0.005, 0.015, 0.010}, {100.0, 300.0, 200.0}, {}, {}};
  dem::Curve simulated{{0.01, 0.05}, {0.0, 0.0}, {100.0, 500.0}, {}, {}};
  const ResampledPair pair = resample_on_common_grid(simulated, measured, ComparisonOptions{4});
  ASSERT_EQ(pair.axial_strain.size(), 4u);
  EXPECT_NEAR(pair.axial_strain[2], 0.03, 1e-15);
  EXPECT_NEAR(pair.measured.q_kPa[2], 250.0, 1e-9);
  EXPECT_NEAR(pair.simulated.q_kPa[3], 400.0, 1e-9);
  const CurveErrors e = compare_curves(simulated, measured, ComparisonOptions{4});
  const double rms_q = std::sqrt((1e4 + 1e4 + 2500.0 + 4e4) / 4.0);
  EXPECT_NEAR(e.nrmse_q, rms_q / 300.0, 1e-12);
  const double rms_ev = std::sqrt((1e-4 + 2.25e-4 + 1.5625e-4 + 1e-4) / 4.0);
  EXPECT_NEAR(e.nrmse_ev, rms_ev / 0.005, 1e-12);
}

TEST(CurveErrors, IdenticalCurvesGiveZeroAndBackwardStepsAreSkipped) {
  dem::Curve a{{0.0, 0.01, 0.02, 0.03}, {0.0, 0.002, 0.001, -0.003}, {0.0, 100.0, 150.0, 140.0}, {}, {}};
  dem::Curve b = a;
  // A backward logging step in b: skipped, so b interpolates like a.
  b.axial_strain.insert(b.axial_strain.begin() + 2, 0.009);
  b.volumetric_strain.insert(b.volumetric_strain.begin() + 2, 0.5);
  b.q_kPa.insert(b.q_kPa.begin() + 2, 1e6);
  const CurveErrors e = compare_curves(a, b, ComparisonOptions{50});
  EXPECT_NEAR(e.nrmse_q, 0.0, 1e-14);
  EXPECT_NEAR(e.nrmse_ev, 0.0, 1e-14);

  dem::Curve far = a;
  for (double& eps : far.axial_strain) eps += 1.0;
  EXPECT_THROW(compare_curves(a, far), std::invalid_argument);
  EXPECT_THROW(compare_curves(a, a, ComparisonOptions{1}), std::invalid_argument);
  dem::Curve flat = a;
  for (double& ev : flat.volumetric_strain) ev = 0.0;
  EXPECT_THROW(compare_curves(a, flat), std::invalid_argument);
}

// --- the real Karlsruhe fine sand series -------------------------------------------------------

TEST(KarlsruheVeryDense, ManifestLoadsTheFiveTests) {
  const MeasuredSet set = read_manifest(kSource / "data/kfs-very-dense/manifest.toml");
  EXPECT_EQ(set.name, "kfs-very-dense");
  // The database's limiting void ratios (its README), which place each test's e0.
  ASSERT_TRUE(set.e_min && set.e_max);
  EXPECT_EQ(*set.e_min, 0.677);
  EXPECT_EQ(*set.e_max, 1.054);
  ASSERT_EQ(set.tests.size(), 5u);
  struct Expected {
    const char* file;
    double confinement_kPa;
    TestRole role;
    std::size_t rows;
    double e0;
  };
  const Expected expected[] = {{"TMD22.dat", 100, TestRole::kCalibrate, 404, 0.735},
                               {"TMD21.dat", 50, TestRole::kDiagnose, 399, 0.733},
                               {"TMD25.dat", 400, TestRole::kDiagnose, 418, 0.718},
                               {"TMD23.dat", 200, TestRole::kPredict, 403, 0.707},
                               {"TMD24.dat", 300, TestRole::kPredict, 415, 0.697}};
  for (std::size_t i = 0; i < 5; ++i) {
    const MeasuredTest& t = set.tests[i];
    EXPECT_EQ(t.path.filename(), expected[i].file) << "test[" << i << "]";
    EXPECT_EQ(t.format, DataFormat::kKfs);
    EXPECT_EQ(t.role, expected[i].role) << "test[" << i << "]";
    EXPECT_NEAR(t.confinement_kPa, expected[i].confinement_kPa, 1e-12);
    EXPECT_EQ(t.curve.size(), expected[i].rows)
        << t.file << ": expected " << expected[i].rows << " rows, got " << t.curve.size();
    ASSERT_TRUE(t.initial_void_ratio.has_value());
    EXPECT_NEAR(*t.initial_void_ratio, expected[i].e0, 1e-12);
    // Measured sigma3 at the start lies within 3 % of the nominal confinement.
    ASSERT_TRUE(t.initial_sigma3_kPa.has_value());
    EXPECT_NEAR(*t.initial_sigma3_kPa / t.confinement_kPa, 1.0, 0.03)
        << t.file << ": expected sigma3_0 ~ " << t.confinement_kPa << " kPa, got "
        << *t.initial_sigma3_kPa;
  }
}

TEST(KarlsruheVeryDense, Tmd22PeakAndMacroPropertiesMatchTheDerivedSummary) {
  const MeasuredCurve m = read_kfs(kSource / "data/kfs-very-dense/TMD22.dat");
  const dem::Curve& c = m.curve;
  ASSERT_EQ(c.size(), 404u);
  ASSERT_TRUE(m.initial_void_ratio.has_value());
  EXPECT_NEAR(*m.initial_void_ratio, 0.73509847, 1e-12);
  EXPECT_NEAR(*m.initial_sigma3_kPa, 99.2, 0.05);  // summary_derived.csv: sigma3_0 = 99.2
  EXPECT_NEAR(*std::max_element(c.q_kPa.begin(), c.q_kPa.end()), 410.5, 0.05);
  EXPECT_NEAR(c.axial_strain.back(), 0.2171, 1e-4);

  const MacroProperties p = extract_macro_properties(c);
  // summary_derived.csv: q_peak 410.5 kPa at eps1 6.36 %, epsv -3.58 %, phi_peak 42.1 deg,
  // psi_max 16.7 deg, E50 32.3 MPa (taken at the first row past q_peak/2; ours interpolates,
  // which lands about 2 % stiffer).
  EXPECT_NEAR(p.q_peak_kPa, 410.5, 0.01 * 410.5) << "got " << p.q_peak_kPa;
  EXPECT_NEAR(p.axial_strain_at_peak, 0.0636, 0.003) << "got " << p.axial_strain_at_peak;
  EXPECT_NEAR(p.volumetric_strain_at_peak, -0.0358, 0.002) << "got " << p.volumetric_strain_at_peak;
  EXPECT_NEAR(p.phi_peak_deg, 42.1, 0.3) << "expected phi_peak ~ 42.1 deg, got " << p.phi_peak_deg;
  EXPECT_NEAR(p.E_MPa / 32.3, 1.0, 0.04) << "expected E50 ~ 32.3 MPa, got " << p.E_MPa;
  EXPECT_NEAR(p.psi_deg / 16.7, 1.0, 0.05) << "expected psi ~ 16.7 deg, got " << p.psi_deg;
  EXPECT_NEAR(p.q_residual_kPa / 293.6, 1.0, 0.05) << "got " << p.q_residual_kPa;
}

// A curve digitised from a figure: `points` rows at evenly spaced axial strains from the first to
// the last, each the measured row nearest that strain (a digitiser clicks on the drawn curve).
dem::Curve digitised(const dem::Curve& c, std::size_t points) {
  dem::Curve out;
  const double from = c.axial_strain.front(), to = c.axial_strain.back();
  for (std::size_t k = 0; k < points; ++k) {
    const double at = from + (to - from) * double(k) / double(points - 1);
    std::size_t best = 0;
    for (std::size_t i = 1; i < c.size(); ++i)
      if (std::abs(c.axial_strain[i] - at) < std::abs(c.axial_strain[best] - at)) best = i;
    out.axial_strain.push_back(c.axial_strain[best]);
    out.volumetric_strain.push_back(c.volumetric_strain[best]);
    out.q_kPa.push_back(c.q_kPa[best]);
  }
  return out;
}

// The five very dense Karlsruhe tests digitised at 20 and 40 points: the properties the loop
// compares must stay within half of the loop's measurement sd of those of the full curves
// (E50 and q_residual 2.5 %, phi_peak 0.375 deg, psi 0.75 deg), or be marked unresolved. At 20
// points (1.1 % strain apart) the first row past the start is above q_peak/2 in every test.
TEST(KarlsruheVeryDense, CoarselyDigitisedCurvesKeepTheirMacroProperties) {
  const MeasuredSet set = read_manifest(kSource / "data/kfs-very-dense/manifest.toml");
  ASSERT_EQ(set.tests.size(), 5u);
  for (const MeasuredTest& t : set.tests) {
    MacroOptions o;  // as the loop reads a measured curve: at its manifest's confinement
    o.confinement_kPa = t.confinement_kPa;
    dem::Curve full = t.curve;
    full.sigma1_kPa.clear(), full.sigma3_kPa.clear();
    const MacroProperties f = extract_macro_properties(full, o);
    for (std::size_t points : {20, 40}) {
      const MacroProperties d = extract_macro_properties(digitised(full, points), o);
      const std::string where = t.file + " at " + std::to_string(points) + " points";
      EXPECT_TRUE(f.unresolved.empty()) << t.file << ": " << f.unresolved.begin()->second;
      if (points == 20) {
        EXPECT_EQ(d.unresolved.count("E_MPa"), 1u) << where;
      }
      if (d.unresolved.count("E_MPa") == 0) {  // the loop leaves an unresolved E50 out, says so
        EXPECT_NEAR(d.E_MPa / f.E_MPa, 1, 0.025) << where << ": E50 " << d.E_MPa << " vs " << f.E_MPa;
      }
      EXPECT_NEAR(d.phi_peak_deg, f.phi_peak_deg, 0.375) << where;
      EXPECT_NEAR(d.psi_deg, f.psi_deg, 0.75) << where;
      EXPECT_NEAR(d.q_residual_kPa / f.q_residual_kPa, 1, 0.025) << where;
    }
  }
}

}  // namespace
}  // namespace workflows
