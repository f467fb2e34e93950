#include "workflows/io/hdf5_file.hpp"

#include <limits>
#include <sstream>
#include <stdexcept>
#include <string>

#include "workflows/io/whole_number.hpp"

namespace workflows {
namespace {

struct Silence {
  Silence() {
    // No clean-up at exit: after a failed close (a full disk) HDF5's own crashed in
    // H5F__close_cb; every file is closed by its H5File before.
    H5dont_atexit();
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);  // HDF5's error stack: we report our own
  }
};
const Silence silence;

struct Handle {
  hid_t id;
  herr_t (*close)(hid_t);
  ~Handle() {
    if (id >= 0) close(id);
  }
};

template <class T>
hid_t native_type() {
  if constexpr (std::is_same_v<T, double>) return H5T_NATIVE_DOUBLE;
  else return H5T_NATIVE_INT64;
}

bool is_number(hid_t type) {
  const H5T_class_t c = H5Tget_class(type);
  return c == H5T_INTEGER || c == H5T_FLOAT;
}

// Values an attribute holds: 1 for a scalar, the element count for an array, 0 for a null
// dataspace, negative if unreadable.
hssize_t values_in(hid_t attr) {
  Handle space{H5Aget_space(attr), H5Sclose};
  return space.id < 0 ? -1 : H5Sget_simple_extent_npoints(space.id);
}

template <class T>
void write_impl(hid_t file, const std::string& name, const std::vector<T>& data, std::size_t cols,
                const H5File& self) {
  if (H5Lexists(file, name.c_str(), H5P_DEFAULT) > 0) H5Ldelete(file, name.c_str(), H5P_DEFAULT);
  const hsize_t dims[2] = {cols ? data.size() / cols : 0, cols};
  Handle space{H5Screate_simple(cols == 1 ? 1 : 2, dims, nullptr), H5Sclose};
  Handle lcpl{H5Pcreate(H5P_LINK_CREATE), H5Pclose};
  H5Pset_create_intermediate_group(lcpl.id, 1);
  Handle set{H5Dcreate2(file, name.c_str(), native_type<T>(), space.id, lcpl.id, H5P_DEFAULT,
                        H5P_DEFAULT),
             H5Dclose};
  bool written = set.id >= 0 && (data.empty() || H5Dwrite(set.id, native_type<T>(), H5S_ALL,
                                                          H5S_ALL, H5P_DEFAULT, data.data()) >= 0);
  if (set.id >= 0) {  // the close writes the dataset's cached data out
    written = H5Dclose(set.id) >= 0 && written;
    set.id = -1;
  }
  if (!written)
    throw std::runtime_error(self.path() + ": cannot write dataset " + name +
                             " (disk full or file not writable?)");
}

template <class T>
std::vector<T> read_impl(hid_t file, const std::string& name, std::size_t* cols,
                         const H5File& self) {
  Handle set{H5Dopen2(file, name.c_str(), H5P_DEFAULT), H5Dclose};
  if (set.id < 0) throw std::runtime_error(self.path() + ": missing dataset " + name);
  Handle space{H5Dget_space(set.id), H5Sclose};
  const int rank = H5Sget_simple_extent_ndims(space.id);
  hsize_t dims[2] = {0, 1};
  if (rank < 1 || rank > 2 || H5Sget_simple_extent_dims(space.id, dims, nullptr) < 0)
    throw std::runtime_error(self.path() + ": dataset " + name + " has an unexpected shape");
  if (rank == 1) dims[1] = 1;
  Handle type{H5Dget_type(set.id), H5Tclose};
  if (!is_number(type.id))
    throw std::runtime_error(self.path() + ": dataset " + name + " does not hold numbers");
  // rows * cols must not wrap around: the buffer below would be too small for H5Dread.
  if (dims[1] != 0 && dims[0] > std::numeric_limits<std::size_t>::max() / sizeof(T) / dims[1])
    throw std::runtime_error(self.path() + ": dataset " + name + " claims " +
                             std::to_string(dims[0]) + " x " + std::to_string(dims[1]) +
                             " values, more than memory can hold (corrupt file?)");
  std::vector<T> out(dims[0] * dims[1]);
  if (!out.empty() &&
      H5Dread(set.id, native_type<T>(), H5S_ALL, H5S_ALL, H5P_DEFAULT, out.data()) < 0)
    throw std::runtime_error(self.path() + ": cannot read dataset " + name + " (corrupt file?)");
  if (cols) *cols = dims[1];
  return out;
}

}  // namespace

H5File::H5File(const std::string& path, Mode mode) : path_(path) {
  if (mode == Mode::create) {
    file_ = H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    if (file_ < 0) fail("cannot create the file (folder missing or not writable?)");
  } else {
    if (H5Fis_hdf5(path.c_str()) <= 0) fail("not an HDF5 file, or missing");
    file_ = H5Fopen(path.c_str(), mode == Mode::read ? H5F_ACC_RDONLY : H5F_ACC_RDWR, H5P_DEFAULT);
    if (file_ < 0) fail("cannot open the file (corrupt?)");
  }
}

H5File::~H5File() {
  if (file_ >= 0) H5Fclose(file_);
}

void H5File::close() {
  if (file_ < 0) return;
  const bool flushed = H5Fflush(file_, H5F_SCOPE_LOCAL) >= 0;
  const bool closed = H5Fclose(file_) >= 0;
  file_ = -1;
  if (!flushed || !closed) fail("cannot write the file out (disk full or not writable?)");
}

void H5File::fail(const std::string& what) const { throw std::runtime_error(path_ + ": " + what); }

bool H5File::exists(const std::string& object) const {
  // Check each level: H5Lexists fails on a missing intermediate group.
  std::size_t pos = 0;
  while ((pos = object.find('/', pos + 1)) != std::string::npos)
    if (H5Lexists(file_, object.substr(0, pos).c_str(), H5P_DEFAULT) <= 0) return false;
  return H5Lexists(file_, object.c_str(), H5P_DEFAULT) > 0;
}

void H5File::create_group(const std::string& group) {
  if (exists(group)) return;
  Handle lcpl{H5Pcreate(H5P_LINK_CREATE), H5Pclose};
  H5Pset_create_intermediate_group(lcpl.id, 1);
  Handle g{H5Gcreate2(file_, group.c_str(), lcpl.id, H5P_DEFAULT, H5P_DEFAULT), H5Gclose};
  if (g.id < 0) fail("cannot create group " + group);
}

void H5File::remove(const std::string& object) {
  if (exists(object)) H5Ldelete(file_, object.c_str(), H5P_DEFAULT);
}

void H5File::write(const std::string& name, const std::vector<double>& data, std::size_t cols) {
  write_impl(file_, name, data, cols, *this);
}
void H5File::write(const std::string& name, const std::vector<std::int64_t>& data,
                   std::size_t cols) {
  write_impl(file_, name, data, cols, *this);
}
std::vector<double> H5File::read_doubles(const std::string& name, std::size_t* cols) const {
  return read_impl<double>(file_, name, cols, *this);
}
std::vector<std::int64_t> H5File::read_ints(const std::string& name, std::size_t* cols) const {
  return read_impl<std::int64_t>(file_, name, cols, *this);
}

void H5File::set_attribute(const std::string& object, const std::string& name,
                           const std::string& value) {
  if (!exists(object) && object != "/") create_group(object);
  if (H5Aexists_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT) > 0)
    H5Adelete_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT);
  Handle type{H5Tcopy(H5T_C_S1), H5Tclose};
  H5Tset_size(type.id, value.empty() ? 1 : value.size());
  H5Tset_strpad(type.id, H5T_STR_NULLPAD);
  Handle space{H5Screate(H5S_SCALAR), H5Sclose};
  Handle attr{H5Acreate_by_name(file_, object.c_str(), name.c_str(), type.id, space.id,
                                H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
              H5Aclose};
  const std::string stored = value.empty() ? std::string(1, '\0') : value;
  if (attr.id < 0 || H5Awrite(attr.id, type.id, stored.data()) < 0)
    fail("cannot write attribute " + name + " of " + object);
}

void H5File::set_attribute(const std::string& object, const std::string& name, double value) {
  if (!exists(object) && object != "/") create_group(object);
  if (H5Aexists_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT) > 0)
    H5Adelete_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT);
  Handle space{H5Screate(H5S_SCALAR), H5Sclose};
  Handle attr{H5Acreate_by_name(file_, object.c_str(), name.c_str(), H5T_NATIVE_DOUBLE, space.id,
                                H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
              H5Aclose};
  if (attr.id < 0 || H5Awrite(attr.id, H5T_NATIVE_DOUBLE, &value) < 0)
    fail("cannot write attribute " + name + " of " + object);
}

bool H5File::has_attribute(const std::string& object, const std::string& name) const {
  if (object != "/" && !exists(object)) return false;
  return H5Aexists_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT) > 0;
}

std::string H5File::string_attribute(const std::string& object, const std::string& name) const {
  Handle attr{H5Aopen_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT),
              H5Aclose};
  if (attr.id < 0) fail("missing attribute " + name + " of " + object);
  Handle type{H5Aget_type(attr.id), H5Tclose};
  if (H5Tget_class(type.id) != H5T_STRING)
    fail("attribute " + name + " of " + object + " is not a string");
  // H5Aread writes every element: one string fits the buffer, an array of them would overflow it.
  if (const hssize_t n = values_in(attr.id); n != 1)
    fail("attribute " + name + " of " + object + " holds " + std::to_string(n) +
         " values, expected one string");
  if (H5Tis_variable_str(type.id) > 0) {  // as h5py writes them: HDF5 allocates the text
    char* text = nullptr;                 // stays null for an empty string
    if (H5Aread(attr.id, type.id, &text) < 0)
      fail("cannot read attribute " + name + " of " + object);
    const std::string value = text ? text : "";
    H5free_memory(text);
    return value;
  }
  const std::size_t size = H5Tget_size(type.id);
  if (size == 0) fail("cannot read the size of attribute " + name + " of " + object);
  std::string value(size, '\0');
  if (H5Aread(attr.id, type.id, value.data()) < 0)
    fail("cannot read attribute " + name + " of " + object);
  while (!value.empty() && value.back() == '\0') value.pop_back();
  return value;
}

double H5File::number_attribute(const std::string& object, const std::string& name) const {
  Handle attr{H5Aopen_by_name(file_, object.c_str(), name.c_str(), H5P_DEFAULT, H5P_DEFAULT),
              H5Aclose};
  if (attr.id < 0) fail("missing attribute " + name + " of " + object);
  Handle type{H5Aget_type(attr.id), H5Tclose};
  if (!is_number(type.id)) fail("attribute " + name + " of " + object + " is not a number");
  // H5Aread writes every element: an array would overflow the one double.
  if (const hssize_t n = values_in(attr.id); n != 1)
    fail("attribute " + name + " of " + object + " holds " + std::to_string(n) +
         " values, expected one number");
  double value = 0;
  if (H5Aread(attr.id, H5T_NATIVE_DOUBLE, &value) < 0)
    fail("cannot read attribute " + name + " of " + object);
  return value;
}

std::int64_t H5File::whole_number_attribute(const std::string& object, const std::string& name,
                                            std::int64_t low, std::int64_t high) const {
  const double x = number_attribute(object, name);
  if (const auto n = whole_number_in(x, low, high)) return *n;
  std::ostringstream s;
  s << "attribute " << name << " of " << object << " = " << x << " is not a whole number in ["
    << low << ", " << high << "] (corrupt file?)";
  fail(s.str());
}

}  // namespace workflows
