// Writes the hand-made bad sample files of tests/fuzz/regressions/sample/ from a real sample
// (tests/fuzz/corpus/sample/sample-60.h5): each copy breaks one thing the reader must survive.
//   build-fuzz/tests/fuzz/make_sample_regressions SEED.h5 OUT_DIR
// Plain HDF5 C API, so that the files do not depend on demcal's own writer.
#include <hdf5.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iterator>
#include <limits>
#include <stdexcept>
#include <string>
#include <vector>

namespace fs = std::filesystem;

namespace {

void check(bool ok, const std::string& what) {
  if (!ok) throw std::runtime_error("make_sample_regressions: " + what);
}

std::string bytes_of(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// Replaces attribute `name` of `object` by one of `count` doubles, all `value` (count 0: scalar).
void put_attribute(hid_t f, const char* object, const char* name, double value, hsize_t count = 0) {
  if (H5Aexists_by_name(f, object, name, H5P_DEFAULT) > 0)
    H5Adelete_by_name(f, object, name, H5P_DEFAULT);
  const hid_t space = count ? H5Screate_simple(1, &count, nullptr) : H5Screate(H5S_SCALAR);
  const hid_t attr = H5Acreate_by_name(f, object, name, H5T_NATIVE_DOUBLE, space, H5P_DEFAULT,
                                       H5P_DEFAULT, H5P_DEFAULT);
  const std::vector<double> values(count ? count : 1, value);
  check(attr >= 0 && H5Awrite(attr, H5T_NATIVE_DOUBLE, values.data()) >= 0,
        std::string("cannot write attribute ") + name);
  H5Aclose(attr);
  H5Sclose(space);
}

// Replaces attribute `name` of `object` by a string.
void put_string_attribute(hid_t f, const char* object, const char* name, const std::string& s) {
  if (H5Aexists_by_name(f, object, name, H5P_DEFAULT) > 0)
    H5Adelete_by_name(f, object, name, H5P_DEFAULT);
  const hid_t type = H5Tcopy(H5T_C_S1);
  H5Tset_size(type, s.size());
  const hid_t space = H5Screate(H5S_SCALAR);
  const hid_t attr =
      H5Acreate_by_name(f, object, name, type, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  check(attr >= 0 && H5Awrite(attr, type, s.data()) >= 0, std::string("cannot write ") + name);
  H5Aclose(attr);
  H5Sclose(space);
  H5Tclose(type);
}

std::vector<double> read_doubles(hid_t f, const char* name) {
  const hid_t set = H5Dopen2(f, name, H5P_DEFAULT);
  check(set >= 0, std::string("missing dataset ") + name);
  const hid_t space = H5Dget_space(set);
  std::vector<double> v(std::size_t(H5Sget_simple_extent_npoints(space)));
  check(H5Dread(set, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) >= 0, name);
  H5Sclose(space);
  H5Dclose(set);
  return v;
}

// Overwrites dataset `name` (same shape) with `v`.
void write_doubles(hid_t f, const char* name, const std::vector<double>& v) {
  const hid_t set = H5Dopen2(f, name, H5P_DEFAULT);
  check(set >= 0 && H5Dwrite(set, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()) >= 0,
        std::string("cannot write dataset ") + name);
  H5Dclose(set);
}

// Replaces dataset `name` by a 1-D one of `v` (any length, or empty).
void replace_doubles(hid_t f, const char* name, const std::vector<double>& v) {
  H5Ldelete(f, name, H5P_DEFAULT);
  const hsize_t n = v.size();
  const hid_t space = H5Screate_simple(1, &n, nullptr);
  const hid_t set =
      H5Dcreate2(f, name, H5T_NATIVE_DOUBLE, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  check(set >= 0 && (v.empty() || H5Dwrite(set, H5T_NATIVE_DOUBLE, H5S_ALL, H5S_ALL, H5P_DEFAULT,
                                           v.data()) >= 0),
        std::string("cannot replace dataset ") + name);
  H5Dclose(set);
  H5Sclose(space);
}

// Copies the seed to `out` and lets `edit` change the copy.
void variant(const fs::path& seed, const fs::path& out, const std::function<void(hid_t)>& edit) {
  fs::copy_file(seed, out, fs::copy_options::overwrite_existing);
  const hid_t f = H5Fopen(out.c_str(), H5F_ACC_RDWR, H5P_DEFAULT);
  check(f >= 0, "cannot open " + out.string());
  edit(f);
  H5Fclose(f);
  std::printf("%s\n", out.c_str());
}

}  // namespace

int main(int argc, char** argv) try {
  check(argc == 3, "usage: make_sample_regressions SEED.h5 OUT_DIR");
  const fs::path seed = argv[1], dir = argv[2];
  fs::create_directories(dir);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const char* positions = "/state/particles/position_m";
  const char* radii = "/state/particles/radius_m";

  // Truncated files: a writer killed part-way, a copy cut short.
  const std::string bytes = bytes_of(seed);
  std::ofstream(dir / "truncated-half.h5", std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  std::ofstream(dir / "truncated-superblock.h5", std::ios::binary) << bytes.substr(0, 64);

  // Attributes: NaN and out-of-range numbers where integers are expected; arrays and strings
  // where a scalar number is expected.
  variant(seed, dir / "steps-nan.h5", [&](hid_t f) { put_attribute(f, "/state", "steps", nan); });
  variant(seed, dir / "steps-huge.h5",
          [&](hid_t f) { put_attribute(f, "/state", "steps", 1e300); });
  variant(seed, dir / "format-version-array.h5",
          [&](hid_t f) { put_attribute(f, "/state", "format_version", 1.0, 64); });
  variant(seed, dir / "format-version-string.h5",
          [&](hid_t f) { put_string_attribute(f, "/state", "format_version", "one"); });
  variant(seed, dir / "friction-nan.h5",
          [&](hid_t f) { put_attribute(f, "/state", "friction_deg", nan); });
  variant(seed, dir / "servo-speed-zero.h5",
          [&](hid_t f) { put_attribute(f, "/state/walls", "servo_max_speed_m_s", 0.0); });
  variant(seed, dir / "incomplete.h5",
          [&](hid_t f) { H5Adelete_by_name(f, "/state", "complete", H5P_DEFAULT); });

  // Datasets: no particles, a huge or negative radius, and particles far apart (a neighbour grid
  // of ~1e15 cells if nothing bounds it).
  variant(seed, dir / "no-particles.h5", [&](hid_t f) { replace_doubles(f, radii, {}); });
  variant(seed, dir / "radius-huge.h5", [&](hid_t f) {
    std::vector<double> r = read_doubles(f, radii);
    r[0] = 1e300;
    write_doubles(f, radii, r);
  });
  variant(seed, dir / "particles-far-apart.h5", [&](hid_t f) {
    std::vector<double> x = read_doubles(f, positions);
    for (int c = 0; c < 3; ++c) x[c] = 250.0;  // particle 0 at 250 m: 1e5 cells along each axis
    write_doubles(f, positions, x);
  });
  variant(seed, dir / "walls-nan.h5", [&](hid_t f) {
    const char* walls =
        "/state/walls/position_m,control,velocity_m_s,target_Pa,force_N,integral_m_s";
    std::vector<double> w = read_doubles(f, walls);
    for (int k = 0; k < 6; ++k) w[6 * k] = nan;  // the positions; the controls stay valid
    write_doubles(f, walls, w);
  });
  return 0;
} catch (const std::exception& e) {
  std::fprintf(stderr, "%s\n", e.what());
  return 1;
}
