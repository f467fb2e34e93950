#pragma once
// Shared set-ups for the viz tests: a scratch folder, a small servo-compacted sample that is
// being sheared (moving walls, so the dump must see the forces of the last step), and readers.
#include <omp.h>
#include <unistd.h>

#include <vtkPolyData.h>
#include <vtkSmartPointer.h>
#include <vtkXMLPolyDataReader.h>

#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include "dem/packing.hpp"
#include "dem/simulation.hpp"

namespace viz::test {

namespace fs = std::filesystem;

// A fresh folder under the system temp dir, removed at the end of the scope.
class ScratchDir {
 public:
  explicit ScratchDir(const std::string& name)
      : path_(fs::temp_directory_path() /
              ("demcal_test_viz_" + std::to_string(::getpid()) + "_" + name)) {
    fs::remove_all(path_);
    fs::create_directories(path_);
  }
  ~ScratchDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  ScratchDir(const ScratchDir&) = delete;
  ScratchDir& operator=(const ScratchDir&) = delete;
  const fs::path& path() const { return path_; }
  std::string str(const std::string& leaf = "") const { return (path_ / leaf).string(); }

 private:
  fs::path path_;
};

// Sets the OpenMP thread count for a scope. The viz tests run their small samples on one
// thread: results do not depend on it, and spinning threads on shared cores cost 10x.
class ThreadCount {
 public:
  explicit ThreadCount(int n) : saved_(omp_get_max_threads()) { omp_set_num_threads(n); }
  ~ThreadCount() { omp_set_num_threads(saved_); }
  ThreadCount(const ThreadCount&) = delete;
  ThreadCount& operator=(const ThreadCount&) = delete;

 private:
  int saved_;
};

// A cloud compacted by six servo walls, then sheared for a few hundred steps: axial walls at
// constant velocity, lateral walls servo-controlled (the triaxial set-up of workflows/).
inline dem::Simulation sheared_sample(std::int64_t particles = 250, std::int64_t compaction_steps = 4000,
                                      std::int64_t shear_steps = 300) {
  ThreadCount one(1);
  dem::CloudSpec cloud;
  cloud.particles = particles;
  cloud.mean_radius_m = 1e-3;
  cloud.radius_spread = 0.3;
  cloud.solid_fraction = 0.3;
  cloud.seed = 11;
  dem::Material material;
  double side_m = 0;
  dem::Particles p = dem::random_cloud(cloud, material.density_kg_m3, side_m);
  dem::WallBox box = dem::cubic_box(side_m);
  box.servo.max_speed_m_s = 0.5;
  for (dem::Wall& w : box.walls) {
    w.control = dem::WallControl::servo;
    w.target_stress_Pa = 50e3;
  }
  dem::EngineSettings engine;
  engine.damping = 0.5;
  dem::Simulation sim(std::move(p), box, material, engine);
  sim.run(compaction_steps);
  for (int side = 0; side < 2; ++side) {
    dem::Wall& w = sim.walls().walls[dem::WallBox::index(2, side)];
    w.control = dem::WallControl::velocity;
    w.velocity_m_s = side == 0 ? 0.02 : -0.02;
  }
  sim.run(shear_steps);
  return sim;
}

// Built once: the sample is shared (copied) by the tests that only read it.
inline const dem::Simulation& shared_sample() {
  static const dem::Simulation sim = sheared_sample();
  return sim;
}

inline vtkSmartPointer<vtkPolyData> read_vtp(const std::string& path) {
  vtkNew<vtkXMLPolyDataReader> reader;
  reader->SetFileName(path.c_str());
  reader->Update();
  if (reader->GetErrorCode() != 0) return nullptr;
  return reader->GetOutput();
}

// (timestep, file) of every DataSet of a .pvd, in file order.
inline std::vector<std::pair<double, std::string>> read_pvd(const std::string& path) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  const std::string text = s.str();
  static const std::regex dataset(R"rx(<DataSet\s+timestep="([^"]*)"[^>]*file="([^"]*)")rx");
  std::vector<std::pair<double, std::string>> out;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), dataset);
       it != std::sregex_iterator(); ++it)
    out.emplace_back(std::stod((*it)[1]), (*it)[2]);
  return out;
}

}  // namespace viz::test
