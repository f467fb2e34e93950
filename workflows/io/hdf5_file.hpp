#pragma once
// A thin RAII layer over the HDF5 C API: groups, double/int datasets, string and number
// attributes. Errors throw std::runtime_error naming the file and the object.
#include <hdf5.h>

#include <cstdint>
#include <string>
#include <vector>

namespace workflows {

class H5File {
 public:
  enum class Mode { create, read, read_write };
  H5File(const std::string& path, Mode mode);
  ~H5File();
  H5File(const H5File&) = delete;
  H5File& operator=(const H5File&) = delete;

  const std::string& path() const { return path_; }
  // Writes out what HDF5 still holds in memory and closes the file; throws if that fails (a
  // full disk shows here: small writes are cached until the close). The destructor closes
  // without checking, for files read or abandoned.
  void close();
  bool exists(const std::string& object) const;
  void create_group(const std::string& group);
  void remove(const std::string& object);

  // rows x cols, row-major; cols = 1 writes a 1-D dataset.
  void write(const std::string& name, const std::vector<double>& data, std::size_t cols = 1);
  void write(const std::string& name, const std::vector<std::int64_t>& data, std::size_t cols = 1);
  std::vector<double> read_doubles(const std::string& name, std::size_t* cols = nullptr) const;
  std::vector<std::int64_t> read_ints(const std::string& name, std::size_t* cols = nullptr) const;

  void set_attribute(const std::string& object, const std::string& name, const std::string& value);
  void set_attribute(const std::string& object, const std::string& name, double value);
  std::string string_attribute(const std::string& object, const std::string& name) const;
  double number_attribute(const std::string& object, const std::string& name) const;
  // A number attribute that must be a whole number in [low, high] (a count, an index): anything
  // else (NaN, a fraction, out of range) is an error naming the file, attribute and range.
  std::int64_t whole_number_attribute(const std::string& object, const std::string& name,
                                      std::int64_t low, std::int64_t high) const;
  bool has_attribute(const std::string& object, const std::string& name) const;

 private:
  [[noreturn]] void fail(const std::string& what) const;
  hid_t file_ = -1;
  std::string path_;
};

}  // namespace workflows
