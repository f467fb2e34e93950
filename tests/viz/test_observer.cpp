// viz::observer: when the shear observer dumps (every_strain marks, first and final rows) and
// which state the "peak" snapshot holds.
#include <gtest/gtest.h>

#include <vtkFieldData.h>

#include <cmath>

#include "viz/vtk_writer.hpp"
#include "viz_test_support.hpp"

namespace viz {
namespace {

namespace fs = std::filesystem;

// Feeds the observer the rows of a curve one by one, as the triaxial loop does.
void replay(const Observer& obs, const dem::Simulation& sim, const std::vector<double>& eps,
            const std::vector<double>& q, std::size_t first_row = 0) {
  dem::Curve c;
  for (std::size_t k = 0; k < eps.size(); ++k) {
    c.axial_strain.push_back(eps[k]);
    c.q_kPa.push_back(q[k]);
    c.volumetric_strain.push_back(0.0);
    if (k >= first_row) obs(sim, c, k + 1 == eps.size());
  }
}

double peak_strain(const std::string& folder) {
  vtkSmartPointer<vtkPolyData> poly = test::read_vtp(folder + "/particles_peak.vtp");
  if (!poly) return std::nan("");
  return poly->GetFieldData()->GetArray("axial_strain")->GetComponent(0, 0);
}

// Rows every 0.1 % of strain; q rises to its peak at row `peak_row` and then falls.
void peaked_curve(std::size_t rows, std::size_t peak_row, std::vector<double>& eps,
                  std::vector<double>& q) {
  for (std::size_t k = 0; k < rows; ++k) {
    eps.push_back(0.001 * double(k));
    const double d = double(k) - double(peak_row);
    q.push_back(500.0 - 0.5 * d * d);
  }
}

TEST(Observer, DumpsAtEveryStrainMarkAndTheFinalRow) {
  test::ScratchDir dir("observer_marks");
  auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
  std::vector<double> eps, q;
  peaked_curve(48, 31, eps, q);  // final row at 4.7 %, not on a mark
  replay(observer(dumper, {.every_strain = 0.01, .peak = false}), test::shared_sample(), eps, q);
  std::vector<double> got;
  for (const DumpEntry& e : dumper->entries()) got.push_back(e.axial_strain);
  const std::vector<double> expected = {eps[0], eps[10], eps[20], eps[30], eps[40], eps[47]};
  EXPECT_EQ(got, expected);
  EXPECT_FALSE(fs::exists(dir.str("vtk/particles_peak.vtp")));
}

TEST(Observer, FinalRowOnAMarkIsDumpedOnce) {
  test::ScratchDir dir("observer_final");
  auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
  std::vector<double> eps, q;
  peaked_curve(21, 31, eps, q);  // 0 .. 2 %
  replay(observer(dumper, {.every_strain = 0.01, .peak = false}), test::shared_sample(), eps, q);
  ASSERT_EQ(dumper->entries().size(), 3u);
  EXPECT_EQ(dumper->entries().back().axial_strain, eps.back());
}

TEST(Observer, PeakSnapshotIsWithinAQuarterIntervalBeforeThePeak) {
  test::ScratchDir dir("observer_peak");
  auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
  std::vector<double> eps, q;
  peaked_curve(51, 31, eps, q);
  replay(observer(dumper, {.every_strain = 0.01, .peak = true}), test::shared_sample(), eps, q);
  // New maxima at every row up to 3.1 %; snapshots need 0.25 % between them: rows 0, 3, ...,
  // 30, so the snapshot is at 3.0 %, one row before the true peak.
  const double got = peak_strain(dumper->folder());
  EXPECT_EQ(got, eps[30]);
  EXPECT_LE(eps[31] - got, 0.25 * 0.01 + 1e-12);
  EXPECT_EQ(dumper->entries().size(), 6u) << "the peak snapshot is not part of the series";
}

TEST(Observer, FinalRowThatIsTheMaximumBecomesThePeak) {
  test::ScratchDir dir("observer_rising");
  auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
  std::vector<double> eps, q;
  peaked_curve(21, 40, eps, q);  // still rising at the final row (2 %)
  replay(observer(dumper, {.every_strain = 0.01}), test::shared_sample(), eps, q);
  EXPECT_EQ(peak_strain(dumper->folder()), eps[20]) << "row 20 is 0.2 % after the snapshot at 1.8 %";
}

TEST(Observer, ResumedShearKeepsAnEarlierPeakAndOverwritesLaterSteps) {
  test::ScratchDir dir("observer_resume");
  std::vector<double> eps, q;
  peaked_curve(51, 12, eps, q);  // peak at 1.2 %
  {
    auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
    replay(observer(dumper, {.every_strain = 0.01}), test::shared_sample(), eps, q);
  }
  ASSERT_EQ(peak_strain(dir.str("vtk")), eps[12]);
  // Interrupted; resumed from a checkpoint at 2.5 % with the curve up to there.
  auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
  ASSERT_EQ(dumper->entries().size(), 6u);
  replay(observer(dumper, {.every_strain = 0.01}), test::shared_sample(), eps, q, 25);
  EXPECT_EQ(peak_strain(dir.str("vtk")), eps[12]) << "the resumed rows never exceed the old peak";
  std::vector<double> got;
  for (const DumpEntry& e : dumper->entries()) got.push_back(e.axial_strain);
  EXPECT_EQ(got, (std::vector<double>{eps[0], eps[10], eps[20], eps[25], eps[30], eps[40], eps[50]}));
}

TEST(Observer, RejectsAnIntervalThatIsNotPositive) {
  test::ScratchDir dir("observer_bad");
  auto dumper = std::make_shared<VtkDumper>(dir.str("vtk"));
  EXPECT_THROW(observer(dumper, {.every_strain = 0.0}), std::invalid_argument);
  EXPECT_THROW(observer(nullptr, {}), std::invalid_argument);
}

}  // namespace
}  // namespace viz
