#include "viz/vtk_writer.hpp"

#include "viz/files.hpp"

#include <vtkCellArray.h>
#include <vtkCellData.h>
#include <vtkDoubleArray.h>
#include <vtkFieldData.h>
#include <vtkIntArray.h>
#include <vtkNew.h>
#include <vtkPointData.h>
#include <vtkPoints.h>
#include <vtkPolyData.h>
#include <vtkSmartPointer.h>
#include <vtkTypeInt64Array.h>
#include <vtkUnsignedCharArray.h>
#include <vtkErrorCode.h>
#include <vtkXMLPolyDataReader.h>
#include <vtkXMLPolyDataWriter.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <limits>
#include <regex>
#include <set>
#include <sstream>
#include <stdexcept>

namespace viz {
namespace {

namespace fs = std::filesystem;
using dem::Vec3;

constexpr const char* kKinds[3] = {"particles", "forces", "walls"};

// Velocity a wall was moved with at the last step (update_walls moves fixed walls not at all).
double applied_wall_velocity(const dem::Wall& w) {
  return w.control == dem::WallControl::fixed ? 0.0 : w.velocity_m_s;
}

bool at_cap(double magnitude, double cap) {
  return cap > 0 && magnitude >= cap * (1 - kCapTolerance);
}

void write_polydata(vtkPolyData* poly, const std::string& path) {
  // VTK writes into memory and demcal writes the file: VTK's own file output reports success
  // after a short write (a full disk), and leaks on that path.
  vtkNew<vtkXMLPolyDataWriter> writer;
  writer->WriteToOutputStringOn();
  writer->SetInputData(poly);
  writer->SetDataModeToAppended();
  writer->EncodeAppendedDataOff();  // raw binary
  writer->SetCompressorTypeToZLib();
  writer->SetHeaderTypeToUInt64();
  if (writer->Write() != 1 || writer->GetErrorCode() != vtkErrorCode::NoError)
    throw std::runtime_error(path + ": VTK could not write it (VTK error code " +
                             std::to_string(writer->GetErrorCode()) + ")");
  write_file_atomically(path, writer->GetOutputString());
}

vtkSmartPointer<vtkPolyData> read_polydata(const std::string& path) {
  vtkNew<vtkXMLPolyDataReader> reader;
  reader->SetFileName(path.c_str());
  reader->Update();
  if (reader->GetErrorCode() != 0 || reader->GetOutput() == nullptr)
    throw std::runtime_error(path + ": VTK could not read it");
  return reader->GetOutput();
}

vtkSmartPointer<vtkDoubleArray> double_array(const char* name, int components, vtkIdType n) {
  auto a = vtkSmartPointer<vtkDoubleArray>::New();
  a->SetName(name);
  a->SetNumberOfComponents(components);
  a->SetNumberOfTuples(n);
  return a;
}

vtkSmartPointer<vtkIntArray> int_array(const char* name, vtkIdType n) {
  auto a = vtkSmartPointer<vtkIntArray>::New();
  a->SetName(name);
  a->SetNumberOfTuples(n);
  return a;
}

vtkSmartPointer<vtkUnsignedCharArray> flag_array(const char* name, vtkIdType n) {
  auto a = vtkSmartPointer<vtkUnsignedCharArray>::New();
  a->SetName(name);
  a->SetNumberOfTuples(n);
  return a;
}

void set_vec(vtkDoubleArray* a, vtkIdType i, const Vec3& v) { a->SetTuple3(i, v[0], v[1], v[2]); }

void add_field_data(vtkPolyData* poly, const dem::Simulation& sim, double axial_strain) {
  auto strain = double_array("axial_strain", 1, 1);
  strain->SetValue(0, axial_strain);
  auto time = double_array("time_s", 1, 1);
  time->SetValue(0, sim.time_s());
  vtkNew<vtkTypeInt64Array> step;
  step->SetName("step");
  step->InsertNextValue(sim.steps_done());
  poly->GetFieldData()->AddArray(strain);
  poly->GetFieldData()->AddArray(time);
  poly->GetFieldData()->AddArray(step);
}

vtkSmartPointer<vtkPolyData> particle_polydata(const dem::Simulation& sim,
                                               const ContactForces& contacts,
                                               const std::vector<std::pair<std::int64_t, Vec3>>& ref) {
  const dem::Particles& p = sim.particles();
  const vtkIdType n = static_cast<vtkIdType>(p.size());
  vtkNew<vtkPoints> points;
  points->SetDataTypeToDouble();
  points->SetNumberOfPoints(n);
  vtkNew<vtkCellArray> verts;
  verts->AllocateExact(n, n);
  auto radius = double_array("radius", 1, n);
  auto velocity = double_array("velocity", 3, n);
  auto angular = double_array("angular_velocity", 3, n);
  auto displacement = double_array("displacement", 3, n);
  auto rotation = double_array("rotation", 3, n);
  auto coordination = int_array("coordination", n);
  vtkNew<vtkTypeInt64Array> id;
  id->SetName("id");
  id->SetNumberOfTuples(n);
  for (vtkIdType i = 0; i < n; ++i) {
    points->SetPoint(i, p.position[i].data());
    verts->InsertNextCell(1, &i);
    radius->SetValue(i, p.radius[i]);
    set_vec(velocity, i, p.velocity[i]);
    set_vec(angular, i, p.angular_velocity[i]);
    set_vec(rotation, i, p.rotation[i]);
    coordination->SetValue(i, contacts.coordination[i]);
    id->SetValue(i, p.id[i]);
    Vec3 u = Vec3::Zero();
    const auto it = std::lower_bound(ref.begin(), ref.end(), p.id[i],
                                     [](const auto& e, std::int64_t key) { return e.first < key; });
    if (it != ref.end() && it->first == p.id[i]) u = p.position[i] - it->second;
    set_vec(displacement, i, u);
  }
  vtkNew<vtkPolyData> poly;
  poly->SetPoints(points);
  poly->SetVerts(verts);
  vtkPointData* pd = poly->GetPointData();
  pd->AddArray(radius);
  pd->AddArray(velocity);
  pd->AddArray(angular);
  pd->AddArray(displacement);
  pd->AddArray(rotation);
  pd->AddArray(coordination);
  pd->AddArray(id);
  pd->SetActiveScalars("radius");
  return poly;
}

// Lines with their own two end points, so that point data equal to the cell data can drive
// ParaView's Tube "Vary Radius" (shared centres would average neighbouring contacts).
vtkSmartPointer<vtkPolyData> force_polydata(const dem::Simulation& sim, const ContactForces& c) {
  const dem::Particles& p = sim.particles();
  const vtkIdType n = static_cast<vtkIdType>(c.size());
  vtkNew<vtkPoints> points;
  points->SetDataTypeToDouble();
  points->SetNumberOfPoints(2 * n);
  vtkNew<vtkCellArray> lines;
  lines->AllocateExact(n, 2 * n);
  auto normal = double_array("normal_force", 1, n);
  auto shear = double_array("shear_force", 3, n);
  auto rolling = double_array("rolling_moment", 1, n);
  auto sliding = flag_array("sliding", n);
  auto plastic = flag_array("rolling_plastic", n);
  auto wall = int_array("wall", n);
  auto normal_pt = double_array("normal_force", 1, 2 * n);
  auto wall_pt = int_array("wall", 2 * n);
  for (vtkIdType k = 0; k < n; ++k) {
    points->SetPoint(2 * k, p.position[c.a[k]].data());
    points->SetPoint(2 * k + 1, c.end[k].data());
    const vtkIdType ends[2] = {2 * k, 2 * k + 1};
    lines->InsertNextCell(2, ends);
    normal->SetValue(k, c.normal_force_N[k]);
    set_vec(shear, k, c.shear_force_N[k]);
    rolling->SetValue(k, c.rolling_moment_Nm[k]);
    sliding->SetValue(k, c.sliding[k]);
    plastic->SetValue(k, c.rolling_plastic[k]);
    wall->SetValue(k, c.wall[k]);
    for (vtkIdType e : ends) {
      normal_pt->SetValue(e, c.normal_force_N[k]);
      wall_pt->SetValue(e, c.wall[k]);
    }
  }
  vtkNew<vtkPolyData> poly;
  poly->SetPoints(points);
  poly->SetLines(lines);
  vtkCellData* cd = poly->GetCellData();
  cd->AddArray(normal);
  cd->AddArray(shear);
  cd->AddArray(rolling);
  cd->AddArray(sliding);
  cd->AddArray(plastic);
  cd->AddArray(wall);
  cd->SetActiveScalars("normal_force");
  poly->GetPointData()->AddArray(normal_pt);
  poly->GetPointData()->AddArray(wall_pt);
  poly->GetPointData()->SetActiveScalars("normal_force");
  return poly;
}

vtkSmartPointer<vtkPolyData> wall_polydata(const dem::Simulation& sim) {
  const dem::WallBox& box = sim.walls();
  vtkNew<vtkPoints> points;
  points->SetDataTypeToDouble();
  vtkNew<vtkCellArray> quads;
  auto stress = double_array("normal_stress_kPa", 1, 6);
  auto force = double_array("normal_force_N", 1, 6);
  auto contacts = int_array("contacts", 6);
  auto index = int_array("wall", 6);
  for (int w = 0; w < 6; ++w) {
    const dem::Wall& wall = box.walls[w];
    const int u = (wall.axis + 1) % 3, v = (wall.axis + 2) % 3;
    vtkIdType ids[4];
    const double us[4] = {box.low(u).position_m, box.high(u).position_m, box.high(u).position_m,
                          box.low(u).position_m};
    const double vs[4] = {box.low(v).position_m, box.low(v).position_m, box.high(v).position_m,
                          box.high(v).position_m};
    for (int c = 0; c < 4; ++c) {
      Vec3 x;
      x[wall.axis] = wall.position_m;
      x[u] = us[c];
      x[v] = vs[c];
      ids[c] = points->InsertNextPoint(x.data());
    }
    quads->InsertNextCell(4, ids);
    stress->SetValue(w, wall.normal_force_N / box.area_m2(wall.axis) / 1e3);
    force->SetValue(w, wall.normal_force_N);
    contacts->SetValue(w, wall.contacts);
    index->SetValue(w, w);
  }
  vtkNew<vtkPolyData> poly;
  poly->SetPoints(points);
  poly->SetPolys(quads);
  vtkCellData* cd = poly->GetCellData();
  cd->AddArray(stress);
  cd->AddArray(force);
  cd->AddArray(contacts);
  cd->AddArray(index);
  cd->SetActiveScalars("normal_stress_kPa");
  return poly;
}

std::string read_text(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

// Entries of one .pvd written by write_collections(): index -> strain.
std::vector<DumpEntry> parse_collection(const std::string& path, const std::string& kind) {
  const std::string text = read_text(path);
  static const std::regex dataset(R"(<DataSet\b([^>]*)>)");
  static const std::regex timestep(R"rx(\btimestep\s*=\s*"([^"]*)")rx");
  static const std::regex file(R"rx(\bfile\s*=\s*"([^"]*)")rx");
  const std::regex name(kind + R"(_(\d+)\.vtp)");
  std::vector<DumpEntry> out;
  for (auto it = std::sregex_iterator(text.begin(), text.end(), dataset);
       it != std::sregex_iterator(); ++it) {
    const std::string attributes = (*it)[1];
    std::smatch t, f, n;
    if (!std::regex_search(attributes, t, timestep) || !std::regex_search(attributes, f, file))
      throw std::runtime_error(path + ": a DataSet lacks timestep or file: " + it->str());
    const std::string file_name = f[1];
    if (!std::regex_match(file_name, n, name))
      throw std::runtime_error(path + ": unexpected file name \"" + file_name + "\"");
    DumpEntry e;
    try {
      e.axial_strain = std::stod(t[1]);
      e.index = std::stoll(n[1]);
    } catch (const std::exception&) {
      throw std::runtime_error(path + ": cannot read the entry " + it->str());
    }
    out.push_back(e);
  }
  return out;
}

std::string strain_text(double x) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", x);
  return buf;
}

}  // namespace

// ---- contacts --------------------------------------------------------------------------------

std::size_t ContactForces::pair_count() const {
  return static_cast<std::size_t>(std::count(wall.begin(), wall.end(), -1));
}

ContactForces contact_forces(const dem::Simulation& sim) {
  const dem::Particles& p = sim.particles();
  const dem::ContactLaw& law = sim.law();
  const dem::WallBox& box = sim.walls();
  // Configuration of the last force evaluation (see the header).
  const double dt = sim.steps_done() > 0 ? sim.time_step_s() : 0.0;
  auto evaluated = [&](std::int32_t i) -> Vec3 { return p.position[i] - dt * p.velocity[i]; };

  ContactForces c;
  c.coordination.assign(p.size(), 0);
  auto push = [&](std::int32_t a, std::int32_t b, std::int32_t wall, const Vec3& end, double fn,
                  const dem::ContactHistory& h, const dem::PairStiffness& k) {
    c.a.push_back(a);
    c.b.push_back(b);
    c.wall.push_back(wall);
    c.end.push_back(end);
    c.normal_force_N.push_back(fn);
    c.shear_force_N.push_back(h.shear_force);
    const double moment = h.rolling_moment.norm();
    c.rolling_moment_Nm.push_back(moment);
    c.sliding.push_back(at_cap(h.shear_force.norm(), fn * k.tan_mu) ? 1 : 0);
    c.rolling_plastic.push_back(k.kr > 0 && at_cap(moment, fn * k.roll_cap_arm) ? 1 : 0);
  };

  const dem::PairList& pairs = sim.pairs();
  for (std::size_t q = 0; q < pairs.size(); ++q) {
    const std::int32_t a = pairs.a[q], b = pairs.b[q];
    const double reach = p.radius[a] + p.radius[b];
    const double dist2 = (evaluated(b) - evaluated(a)).squaredNorm();
    if (dist2 >= reach * reach) continue;  // the engine's own test
    const double overlap = reach - std::sqrt(dist2);
    const dem::PairStiffness k = law.pair(p.radius[a], p.radius[b]);
    push(a, b, -1, p.position[b], k.kn * overlap, pairs.history[q], k);
    ++c.coordination[a];
    ++c.coordination[b];
  }

  const dem::WallContactList& wl = sim.wall_contacts();
  for (std::size_t e = 0; e < wl.size(); ++e) {
    const std::int32_t i = wl.particle[e];
    const dem::Wall& w = box.walls[wl.wall[e]];
    const double wall_at_evaluation = w.position_m - dt * applied_wall_velocity(w);
    const double gap = w.inward_sign() * (evaluated(i)[w.axis] - wall_at_evaluation);
    if (gap >= p.radius[i]) continue;
    const dem::PairStiffness k = law.wall(p.radius[i], box.friction_tan);
    Vec3 on_wall = p.position[i];
    on_wall[w.axis] = w.position_m;
    push(i, -1, wl.wall[e], on_wall, k.kn * (p.radius[i] - gap), wl.history[e], k);
  }
  return c;
}

// ---- dumper ----------------------------------------------------------------------------------

VtkDumper::VtkDumper(std::string folder) : folder_(std::move(folder)) {
  if (folder_.empty()) throw std::invalid_argument("VtkDumper: empty folder name");
  std::error_code ec;
  fs::create_directories(folder_, ec);
  if (ec || !fs::is_directory(folder_))
    throw std::runtime_error(folder_ + ": cannot create the VTK folder (" + ec.message() + ")");
  read_collections();
  read_reference();
}

std::string VtkDumper::step_path(const std::string& kind, std::int64_t index) const {
  char buf[32];
  std::snprintf(buf, sizeof buf, "_%04lld.vtp", static_cast<long long>(index));
  return (fs::path(folder_) / (kind + buf)).string();
}

void VtkDumper::read_collections() {
  // Keep the entries listed in every .pvd present whose three files exist: a crash between the
  // renames of the three collections leaves them one entry apart.
  bool any = false;
  std::vector<DumpEntry> kept;
  for (const char* kind : kKinds) {
    const std::string path = (fs::path(folder_) / (std::string(kind) + ".pvd")).string();
    if (!fs::exists(path)) continue;
    std::vector<DumpEntry> listed = parse_collection(path, kind);
    if (!any) {
      kept = listed;
      any = true;
      continue;
    }
    std::erase_if(kept, [&](const DumpEntry& e) {
      return std::none_of(listed.begin(), listed.end(),
                          [&](const DumpEntry& l) { return l.index == e.index; });
    });
  }
  std::erase_if(kept, [&](const DumpEntry& e) {
    return std::any_of(std::begin(kKinds), std::end(kKinds),
                       [&](const char* kind) { return !fs::exists(step_path(kind, e.index)); });
  });
  std::stable_sort(kept.begin(), kept.end(), [](const DumpEntry& x, const DumpEntry& y) {
    return x.axial_strain < y.axial_strain;
  });
  entries_ = kept;

  // Never reuse a number found on disk, listed or not.
  const std::regex numbered(R"((particles|forces|walls)_(\d+)\.vtp)");
  for (const auto& f : fs::directory_iterator(folder_)) {
    std::smatch m;
    const std::string name = f.path().filename().string();
    if (std::regex_match(name, m, numbered))
      next_index_ = std::max<std::int64_t>(next_index_, std::stoll(m[2]) + 1);
  }
}

void VtkDumper::read_reference() {
  const std::string path = (fs::path(folder_) / "reference.vtp").string();
  if (!fs::exists(path)) return;
  vtkSmartPointer<vtkPolyData> poly = read_polydata(path);
  vtkDataArray* id = poly->GetPointData()->GetArray("id");
  if (id == nullptr || poly->GetNumberOfPoints() != id->GetNumberOfTuples())
    throw std::runtime_error(path + ": no id array matching its points");
  reference_.clear();
  for (vtkIdType i = 0; i < poly->GetNumberOfPoints(); ++i) {
    double x[3];
    poly->GetPoint(i, x);
    reference_.emplace_back(static_cast<std::int64_t>(id->GetComponent(i, 0)),
                            Vec3(x[0], x[1], x[2]));
  }
  std::sort(reference_.begin(), reference_.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });
}

void VtkDumper::set_reference(const dem::Particles& particles) {
  reference_.clear();
  vtkNew<vtkPoints> points;
  points->SetDataTypeToDouble();
  vtkNew<vtkTypeInt64Array> id;
  id->SetName("id");
  for (std::size_t i = 0; i < particles.size(); ++i) {
    reference_.emplace_back(particles.id[i], particles.position[i]);
    points->InsertNextPoint(particles.position[i].data());
    id->InsertNextValue(particles.id[i]);
  }
  std::sort(reference_.begin(), reference_.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });
  vtkNew<vtkPolyData> poly;
  poly->SetPoints(points);
  poly->GetPointData()->AddArray(id);
  write_polydata(poly, (fs::path(folder_) / "reference.vtp").string());
}

void VtkDumper::write_files(const dem::Simulation& sim, const std::string& suffix,
                            double axial_strain) {
  const ContactForces contacts = contact_forces(sim);
  vtkSmartPointer<vtkPolyData> polys[3] = {particle_polydata(sim, contacts, reference_),
                                           force_polydata(sim, contacts), wall_polydata(sim)};
  for (int k = 0; k < 3; ++k) {
    add_field_data(polys[k], sim, axial_strain);
    write_polydata(polys[k], (fs::path(folder_) / (kKinds[k] + suffix)).string());
  }
}

void VtkDumper::write_collections() const {
  for (const char* kind : kKinds) {
    const std::string path = (fs::path(folder_) / (std::string(kind) + ".pvd")).string();
    std::ostringstream out;
    out << "<?xml version=\"1.0\"?>\n"
           "<VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n"
           "  <Collection>\n";
    for (const DumpEntry& e : entries_)
      out << "    <DataSet timestep=\"" << strain_text(e.axial_strain)
          << "\" group=\"\" part=\"0\" file=\""
          << fs::path(step_path(kind, e.index)).filename().string() << "\"/>\n";
    out << "  </Collection>\n</VTKFile>\n";
    write_file_atomically(path, out.str());
  }
}

std::int64_t VtkDumper::dump(const dem::Simulation& sim, double axial_strain) {
  if (!std::isfinite(axial_strain))
    throw std::invalid_argument("VtkDumper::dump: axial strain is not finite");
  std::vector<DumpEntry> dropped;
  for (const DumpEntry& e : entries_)
    if (e.axial_strain >= axial_strain) dropped.push_back(e);
  std::erase_if(entries_, [&](const DumpEntry& e) { return e.axial_strain >= axial_strain; });

  const std::int64_t index = next_index_++;
  char suffix[32];
  std::snprintf(suffix, sizeof suffix, "_%04lld.vtp", static_cast<long long>(index));
  write_files(sim, suffix, axial_strain);
  entries_.push_back({axial_strain, index});
  write_collections();
  // Only now that no collection lists them.
  for (const DumpEntry& e : dropped)
    for (const char* kind : kKinds) {
      std::error_code ec;
      fs::remove(step_path(kind, e.index), ec);
    }
  return index;
}

void VtkDumper::dump_named(const dem::Simulation& sim, const std::string& name,
                           double axial_strain) {
  static const std::regex safe(R"([A-Za-z][A-Za-z0-9-]*)");  // never a series number
  if (!std::regex_match(name, safe))
    throw std::invalid_argument("VtkDumper::dump_named: name \"" + name +
                                "\" must be a letter followed by letters, digits or '-'");
  write_files(sim, "_" + name + ".vtp", axial_strain);
}

// ---- observer --------------------------------------------------------------------------------

Observer observer(std::shared_ptr<VtkDumper> dumper, ObserverOptions options) {
  if (!dumper) throw std::invalid_argument("viz::observer: no dumper");
  if (!(options.every_strain > 0) || !std::isfinite(options.every_strain))
    throw std::invalid_argument("viz::observer: every_strain = " +
                                strain_text(options.every_strain) + " must be > 0");
  struct State {
    bool started = false;
    double next_mark = -std::numeric_limits<double>::infinity();
    double last_dump = std::numeric_limits<double>::quiet_NaN();
    double q_max = -std::numeric_limits<double>::infinity();
    double last_peak = -std::numeric_limits<double>::infinity();
  };
  auto state = std::make_shared<State>();
  constexpr double kSlack = 1e-12;  // the triaxial loop records rows up to this early
  return [dumper, options, state](const dem::Simulation& sim, const dem::Curve& curve,
                                  bool final) {
    if (curve.size() == 0) return;
    State& s = *state;
    const double eps = curve.axial_strain.back();
    if (!s.started) {
      // A resumed shear hands over the rows before it: a peak among them stays the peak.
      s.started = true;
      if (curve.q_kPa.size() > 1)
        s.q_max = *std::max_element(curve.q_kPa.begin(), curve.q_kPa.end() - 1);
    }
    if (eps + kSlack >= s.next_mark || (final && eps != s.last_dump)) {
      dumper->dump(sim, eps);
      s.last_dump = eps;
      s.next_mark =
          (std::floor((eps + kSlack) / options.every_strain) + 1) * options.every_strain;
    }
    if (options.peak && curve.q_kPa.size() == curve.size() && curve.q_kPa.back() > s.q_max) {
      s.q_max = curve.q_kPa.back();
      if (final || eps - s.last_peak >= 0.25 * options.every_strain) {
        dumper->dump_named(sim, "peak", eps);
        s.last_peak = eps;
      }
    }
  };
}

}  // namespace viz
