// VtkDumper: what a dump writes, read back with VTK's own XML reader, and how the .pvd series
// survives a resumed run.
#include <gtest/gtest.h>

#include <vtkCellArray.h>
#include <vtkCellData.h>
#include <vtkDataArray.h>
#include <vtkFieldData.h>
#include <vtkPointData.h>

#include <cmath>
#include <fstream>

#include "viz/vtk_writer.hpp"
#include "viz_test_support.hpp"

namespace viz {
namespace {

using dem::Vec3;
namespace fs = std::filesystem;

vtkDataArray* checked_array(vtkFieldData* data, const char* name, int components,
                            vtkIdType tuples) {
  vtkDataArray* a = data->GetArray(name);
  EXPECT_NE(a, nullptr) << "array " << name << " missing";
  if (a == nullptr) return nullptr;
  EXPECT_EQ(a->GetNumberOfComponents(), components) << "array " << name;
  EXPECT_EQ(a->GetNumberOfTuples(), tuples) << "array " << name;
  return a;
}

double field_value(vtkPolyData* poly, const char* name) {
  vtkDataArray* a = poly->GetFieldData()->GetArray(name);
  return a ? a->GetComponent(0, 0) : std::nan("");
}

std::string file_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

std::vector<double> strains(const std::vector<DumpEntry>& entries) {
  std::vector<double> out;
  for (const DumpEntry& e : entries) out.push_back(e.axial_strain);
  return out;
}

TEST(VtkDumper, ParticleFileHoldsEverySphereWithItsState) {
  test::ScratchDir dir("particles");
  const dem::Simulation& sim = test::shared_sample();
  const dem::Particles& p = sim.particles();
  VtkDumper dumper(dir.str("vtk"));
  // Reference: the current positions shifted by a known amount per id, stored in reverse order
  // (displacements are matched by id, not by index).
  dem::Particles ref = p;
  std::vector<std::size_t> reverse(p.size());
  for (std::size_t i = 0; i < p.size(); ++i) {
    reverse[i] = p.size() - 1 - i;
    ref.position[i] -= Vec3(1e-6 * double(p.id[i]), -2e-6, 0);
  }
  ref.permute(reverse);
  dumper.set_reference(ref);
  EXPECT_EQ(dumper.dump(sim, 0.0123), 0);

  vtkSmartPointer<vtkPolyData> poly = test::read_vtp(dumper.step_path("particles", 0));
  ASSERT_NE(poly, nullptr);
  const vtkIdType n = static_cast<vtkIdType>(p.size());
  ASSERT_EQ(poly->GetNumberOfPoints(), n);
  EXPECT_EQ(poly->GetNumberOfVerts(), n);
  vtkPointData* pd = poly->GetPointData();
  vtkDataArray* radius = checked_array(pd, "radius", 1, n);
  vtkDataArray* velocity = checked_array(pd, "velocity", 3, n);
  vtkDataArray* angular = checked_array(pd, "angular_velocity", 3, n);
  vtkDataArray* displacement = checked_array(pd, "displacement", 3, n);
  vtkDataArray* rotation = checked_array(pd, "rotation", 3, n);
  vtkDataArray* coordination = checked_array(pd, "coordination", 1, n);
  vtkDataArray* id = checked_array(pd, "id", 1, n);
  ASSERT_TRUE(radius && velocity && angular && displacement && rotation && coordination && id);
  double z_sum = 0;
  for (vtkIdType i = 0; i < n; ++i) {
    double x[3];
    poly->GetPoint(i, x);
    for (int c = 0; c < 3; ++c) {
      EXPECT_EQ(x[c], p.position[i][c]);
      EXPECT_EQ(velocity->GetComponent(i, c), p.velocity[i][c]);
      EXPECT_EQ(angular->GetComponent(i, c), p.angular_velocity[i][c]);
      EXPECT_EQ(rotation->GetComponent(i, c), p.rotation[i][c]);
    }
    EXPECT_EQ(radius->GetComponent(i, 0), p.radius[i]);
    EXPECT_EQ(id->GetComponent(i, 0), double(p.id[i]));
    EXPECT_NEAR(displacement->GetComponent(i, 0), 1e-6 * double(p.id[i]), 1e-15);
    EXPECT_NEAR(displacement->GetComponent(i, 1), -2e-6, 1e-15);
    EXPECT_NEAR(displacement->GetComponent(i, 2), 0.0, 1e-15);
    z_sum += coordination->GetComponent(i, 0);
  }
  EXPECT_EQ(z_sum, 2.0 * double(contact_forces(sim).pair_count()));
  EXPECT_EQ(field_value(poly, "axial_strain"), 0.0123);
  EXPECT_EQ(field_value(poly, "step"), double(sim.steps_done()));
  EXPECT_EQ(field_value(poly, "time_s"), sim.time_s());
}

TEST(VtkDumper, ForceFileHasOneLinePerContactAndTheTopWallBalancesSigma1) {
  test::ScratchDir dir("forces");
  const dem::Simulation& sim = test::shared_sample();
  VtkDumper dumper(dir.str("vtk"));
  dumper.dump(sim, 0.0);

  std::int64_t pairs = 0, wall_contacts = 0;
  for (const dem::ContactHistory& h : sim.pairs().history) pairs += h.normal.squaredNorm() > 0;
  for (const dem::Wall& w : sim.walls().walls) wall_contacts += w.contacts;
  ASSERT_GT(pairs, 0);
  ASSERT_GT(sim.walls().walls[5].contacts, 0);

  vtkSmartPointer<vtkPolyData> poly = test::read_vtp(dumper.step_path("forces", 0));
  ASSERT_NE(poly, nullptr);
  const vtkIdType lines = pairs + wall_contacts;
  ASSERT_EQ(poly->GetNumberOfLines(), lines);
  ASSERT_EQ(poly->GetNumberOfCells(), lines);
  EXPECT_EQ(poly->GetNumberOfPoints(), 2 * lines);
  vtkCellData* cd = poly->GetCellData();
  vtkDataArray* fn = checked_array(cd, "normal_force", 1, lines);
  checked_array(cd, "shear_force", 3, lines);
  checked_array(cd, "rolling_moment", 1, lines);
  vtkDataArray* sliding = checked_array(cd, "sliding", 1, lines);
  vtkDataArray* plastic = checked_array(cd, "rolling_plastic", 1, lines);
  vtkDataArray* wall = checked_array(cd, "wall", 1, lines);
  vtkDataArray* fn_points = checked_array(poly->GetPointData(), "normal_force", 1, 2 * lines);
  ASSERT_TRUE(fn && sliding && plastic && wall && fn_points);

  double per_wall[6] = {0, 0, 0, 0, 0, 0};
  std::int64_t pair_lines = 0;
  for (vtkIdType k = 0; k < lines; ++k) {
    const int w = static_cast<int>(wall->GetComponent(k, 0));
    ASSERT_GE(w, -1);
    ASSERT_LT(w, 6);
    if (w < 0) ++pair_lines;
    else per_wall[w] += fn->GetComponent(k, 0);
    EXPECT_GT(fn->GetComponent(k, 0), 0.0);
    EXPECT_EQ(fn_points->GetComponent(2 * k, 0), fn->GetComponent(k, 0));
    EXPECT_EQ(fn_points->GetComponent(2 * k + 1, 0), fn->GetComponent(k, 0));
    const double s = sliding->GetComponent(k, 0), r = plastic->GetComponent(k, 0);
    EXPECT_TRUE(s == 0 || s == 1);
    EXPECT_TRUE(r == 0 || r == 1);
  }
  EXPECT_EQ(pair_lines, pairs);
  for (int w = 0; w < 6; ++w) {
    const double measured = sim.walls().walls[w].normal_force_N;
    EXPECT_NEAR(per_wall[w], measured, 1e-9 * measured) << "wall " << w;
  }
  // Top wall (axis 2, side 1): sigma1 x area, as the curve records it.
  const dem::WallBox& box = sim.walls();
  const double sigma_top_Pa = box.walls[5].normal_force_N / box.area_m2(2);
  EXPECT_NEAR(per_wall[5], sigma_top_Pa * box.area_m2(2), 1e-9 * per_wall[5]);
  // Compressed sample at 50 kPa-ish: the balance is not trivially zero.
  EXPECT_GT(sigma_top_Pa, 1e3);
}

TEST(VtkDumper, WallFileHasSixQuadsWithTheirNormalStress) {
  test::ScratchDir dir("walls");
  const dem::Simulation& sim = test::shared_sample();
  VtkDumper dumper(dir.str("vtk"));
  dumper.dump(sim, 0.0);
  vtkSmartPointer<vtkPolyData> poly = test::read_vtp(dumper.step_path("walls", 0));
  ASSERT_NE(poly, nullptr);
  ASSERT_EQ(poly->GetNumberOfPolys(), 6);
  vtkDataArray* stress = checked_array(poly->GetCellData(), "normal_stress_kPa", 1, 6);
  vtkDataArray* index = checked_array(poly->GetCellData(), "wall", 1, 6);
  ASSERT_TRUE(stress && index);
  const dem::WallBox& box = sim.walls();
  for (vtkIdType w = 0; w < 6; ++w) {
    const dem::Wall& wall = box.walls[w];
    EXPECT_EQ(index->GetComponent(w, 0), double(w));
    EXPECT_NEAR(stress->GetComponent(w, 0), wall.normal_force_N / box.area_m2(wall.axis) / 1e3,
                1e-12 * std::abs(stress->GetComponent(w, 0)));
    vtkCell* quad = poly->GetCell(w);
    ASSERT_EQ(quad->GetNumberOfPoints(), 4);
    double area_check[2][2] = {{1e300, -1e300}, {1e300, -1e300}};
    for (int c = 0; c < 4; ++c) {
      double x[3];
      poly->GetPoint(quad->GetPointId(c), x);
      EXPECT_EQ(x[wall.axis], wall.position_m);
      for (int j = 0; j < 2; ++j) {
        const int axis = (wall.axis + 1 + j) % 3;
        area_check[j][0] = std::min(area_check[j][0], x[axis]);
        area_check[j][1] = std::max(area_check[j][1], x[axis]);
      }
    }
    const double area = (area_check[0][1] - area_check[0][0]) * (area_check[1][1] - area_check[1][0]);
    EXPECT_NEAR(area, box.area_m2(wall.axis), 1e-12 * area);
  }
}

TEST(VtkDumper, FilesAreAppendedRawZlibAndNoTemporaryIsLeft) {
  test::ScratchDir dir("format");
  VtkDumper dumper(dir.str("vtk"));
  dumper.dump(test::shared_sample(), 0.0);
  for (const char* kind : {"particles", "forces", "walls"}) {
    const std::string text = file_text(dumper.step_path(kind, 0));
    EXPECT_NE(text.find("compressor=\"vtkZLibDataCompressor\""), std::string::npos) << kind;
    EXPECT_NE(text.find("<AppendedData encoding=\"raw\">"), std::string::npos) << kind;
    EXPECT_NE(text.find("format=\"appended\""), std::string::npos) << kind;
  }
  for (const auto& f : fs::directory_iterator(dumper.folder()))
    EXPECT_EQ(f.path().string().find(".tmp"), std::string::npos) << f.path();
}

TEST(VtkDumper, CollectionsListEveryStepInOrderWithStrainAsTime) {
  test::ScratchDir dir("series");
  VtkDumper dumper(dir.str("vtk"));
  const std::vector<double> eps = {0.0, 0.01, 0.02, 1.0 / 3.0};
  for (double e : eps) dumper.dump(test::shared_sample(), e);
  for (const char* kind : {"particles", "forces", "walls"}) {
    const auto listed = test::read_pvd(dir.str(std::string("vtk/") + kind + ".pvd"));
    ASSERT_EQ(listed.size(), eps.size()) << kind;
    for (std::size_t k = 0; k < eps.size(); ++k) {
      EXPECT_EQ(listed[k].first, eps[k]) << kind << " entry " << k << " (17 digits round-trip)";
      EXPECT_EQ(listed[k].second,
                fs::path(dumper.step_path(kind, std::int64_t(k))).filename().string());
      EXPECT_TRUE(fs::exists(dir.str("vtk/" + listed[k].second)));
    }
  }
}

TEST(VtkDumper, ResumedDumperKeepsEarlierStepsAndReplacesThoseAtOrAfterTheNewStrain) {
  test::ScratchDir dir("resume");
  const dem::Simulation& sim = test::shared_sample();
  {
    VtkDumper first(dir.str("vtk"));
    first.set_reference(sim.particles());
    for (double e : {0.0, 0.01, 0.02, 0.03}) first.dump(sim, e);
  }
  VtkDumper resumed(dir.str("vtk"));
  EXPECT_TRUE(resumed.has_reference());
  ASSERT_EQ(strains(resumed.entries()), (std::vector<double>{0.0, 0.01, 0.02, 0.03}));

  // The resumed run restarts from a checkpoint at 0.02: the steps at 0.02 and 0.03 go.
  EXPECT_EQ(resumed.dump(sim, 0.02), 4) << "numbers are never reused";
  resumed.dump(sim, 0.025);
  EXPECT_EQ(strains(resumed.entries()), (std::vector<double>{0.0, 0.01, 0.02, 0.025}));
  EXPECT_FALSE(fs::exists(resumed.step_path("particles", 2)));
  EXPECT_FALSE(fs::exists(resumed.step_path("forces", 3)));
  const auto listed = test::read_pvd(dir.str("vtk/walls.pvd"));
  ASSERT_EQ(listed.size(), 4u);
  EXPECT_EQ(listed[0].second, "walls_0000.vtp");
  EXPECT_EQ(listed[1].second, "walls_0001.vtp");
  EXPECT_EQ(listed[2].second, "walls_0004.vtp");
  EXPECT_EQ(listed[3].second, "walls_0005.vtp");
  EXPECT_EQ(listed[3].first, 0.025);

  // A third process sees the same series.
  VtkDumper again(dir.str("vtk"));
  EXPECT_EQ(strains(again.entries()), strains(resumed.entries()));
}

TEST(VtkDumper, ResumeDropsAStepThatWasNotCompletelyWritten) {
  test::ScratchDir dir("crash");
  const dem::Simulation& sim = test::shared_sample();
  {
    VtkDumper first(dir.str("vtk"));
    for (double e : {0.0, 0.01, 0.02}) first.dump(sim, e);
    fs::remove(first.step_path("forces", 2));  // as if interrupted before forces were renamed
  }
  // And walls.pvd one entry behind (interrupted between the renames of the collections).
  {
    const std::string path = dir.str("vtk/walls.pvd");
    std::string text = file_text(path);
    const auto at = text.find("<DataSet timestep=\"0.01\"");
    ASSERT_NE(at, std::string::npos);
    text.erase(at, text.find('\n', at) - at + 1);
    std::ofstream(path, std::ios::trunc) << text;
  }
  VtkDumper resumed(dir.str("vtk"));
  EXPECT_EQ(strains(resumed.entries()), (std::vector<double>{0.0}));
  resumed.dump(sim, 0.005);
  EXPECT_EQ(test::read_pvd(dir.str("vtk/forces.pvd")).size(), 2u);
  EXPECT_EQ(resumed.entries().back().index, 3);
}

TEST(VtkDumper, DumpingDoesNotChangeTheRun) {
  test::ThreadCount one(1);
  dem::Simulation plain = test::shared_sample();
  dem::Simulation dumped = test::shared_sample();
  test::ScratchDir dir("identity");
  VtkDumper dumper(dir.str("vtk"));
  dumper.set_reference(dumped.particles());
  for (int chunk = 0; chunk < 8; ++chunk) {
    plain.run(50);
    dumped.run(50);
    dumper.dump(dumped, 0.001 * chunk);
    dumper.dump_named(dumped, "peak", 0.001 * chunk);
  }
  ASSERT_EQ(dumper.entries().size(), 8u);
  const dem::Particles &a = plain.particles(), &b = dumped.particles();
  for (std::size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a.position[i], b.position[i]) << "sphere " << i << " moved differently";
    ASSERT_EQ(a.velocity[i], b.velocity[i]) << "sphere " << i;
    ASSERT_EQ(a.angular_velocity[i], b.angular_velocity[i]) << "sphere " << i;
  }
  for (int w = 0; w < 6; ++w)
    ASSERT_EQ(plain.walls().walls[w].position_m, dumped.walls().walls[w].position_m);
}

TEST(VtkDumper, NamedSnapshotsStayOutOfTheSeries) {
  test::ScratchDir dir("named");
  VtkDumper dumper(dir.str("vtk"));
  dumper.dump_named(test::shared_sample(), "peak", 0.02);
  EXPECT_TRUE(dumper.entries().empty());
  for (const char* kind : {"particles", "forces", "walls"})
    EXPECT_TRUE(fs::exists(dir.str(std::string("vtk/") + kind + "_peak.vtp"))) << kind;
  EXPECT_THROW(dumper.dump_named(test::shared_sample(), "0001", 0.0), std::invalid_argument);
  EXPECT_THROW(dumper.dump_named(test::shared_sample(), "../x", 0.0), std::invalid_argument);
}

}  // namespace
}  // namespace viz
