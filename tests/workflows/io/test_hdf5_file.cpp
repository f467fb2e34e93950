// The HDF5 layer reads only what fits what it expects: one number, one string, a 1-D or 2-D
// numeric dataset; anything else is an error naming the file, the object and what was expected.
// The files are written with the plain C API, as another tool (h5py, a corrupt copy) might.
#include <gtest/gtest.h>
#include <hdf5.h>
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <limits>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "workflows/io/hdf5_file.hpp"

namespace workflows {
namespace {

namespace fs = std::filesystem;

class Hdf5File : public ::testing::Test {
 protected:
  void SetUp() override {
    file_ = H5Fcreate(path_.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(file_, 0) << path_;
  }
  void TearDown() override {
    if (file_ >= 0) H5Fclose(file_);
    std::error_code ec;
    fs::remove(path_, ec);
  }

  // Attribute `name` of the root: `values` of `type`, `count` of them (0: a scalar).
  void put(const char* name, hid_t type, const void* values, hsize_t count = 0) {
    const hid_t space = count ? H5Screate_simple(1, &count, nullptr) : H5Screate(H5S_SCALAR);
    const hid_t attr = H5Acreate2(file_, name, type, space, H5P_DEFAULT, H5P_DEFAULT);
    ASSERT_GE(attr, 0) << name;
    ASSERT_GE(H5Awrite(attr, type, values), 0) << name;
    H5Aclose(attr);
    H5Sclose(space);
  }
  // A variable-length string type of the given character set, as h5py writes strings.
  static hid_t variable_string(H5T_cset_t cset) {
    const hid_t type = H5Tcopy(H5T_C_S1);
    H5Tset_size(type, H5T_VARIABLE);
    H5Tset_cset(type, cset);
    return type;
  }
  // Closes the writer's handle and opens the file with the reader under test.
  H5File reopen() {
    H5Fclose(file_);
    file_ = -1;
    return H5File(path_.string(), H5File::Mode::read);
  }
  // The message of the runtime_error that `read` throws, or "" if it does not throw.
  template <class Read>
  static std::string error_of(Read read) {
    try {
      read();
    } catch (const std::runtime_error& e) {
      return e.what();
    }
    return "";
  }

  const fs::path path_ =
      fs::temp_directory_path() / ("demcal_test_hdf5_" + std::to_string(::getpid()) + ".h5");
  hid_t file_ = -1;
};

TEST_F(Hdf5File, NumberAttributeMustBeOneNumber) {
  const std::vector<double> many(64, 1.0);
  put("array", H5T_NATIVE_DOUBLE, many.data(), many.size());
  put("one_element", H5T_NATIVE_DOUBLE, many.data(), 1);
  const std::int64_t steps = 42;
  put("integer", H5T_NATIVE_INT64, &steps);
  const hid_t text = H5Tcopy(H5T_C_S1);
  H5Tset_size(text, 3);
  put("text", text, "one");
  H5Tclose(text);
  const H5File f = reopen();

  const std::string array = error_of([&] { f.number_attribute("/", "array"); });
  EXPECT_NE(array.find(path_.string() + ": attribute array of / holds 64 values, expected one "
                                        "number"),
            std::string::npos)
      << array;
  const std::string string = error_of([&] { f.number_attribute("/", "text"); });
  EXPECT_NE(string.find("attribute text of / is not a number"), std::string::npos) << string;
  EXPECT_EQ(f.number_attribute("/", "one_element"), 1.0);
  EXPECT_EQ(f.number_attribute("/", "integer"), 42.0);
}

// A count or an index read from a number attribute: the range is checked on the double, so NaN,
// a fraction, a negative or an out-of-int64 value is an error naming the file, attribute and range.
TEST_F(Hdf5File, WholeNumberAttributeMustLieInItsRange) {
  for (const auto& [name, value] : std::vector<std::pair<const char*, double>>{
           {"nan", std::numeric_limits<double>::quiet_NaN()},
           {"inf", std::numeric_limits<double>::infinity()},
           {"negative", -1.0},
           {"fraction", 2.5},
           {"huge", 1e19},
           {"past_high", 11.0},
           {"ten", 10.0}})
    put(name, H5T_NATIVE_DOUBLE, &value);
  const std::int64_t steps = 42;
  put("integer", H5T_NATIVE_INT64, &steps);
  const H5File f = reopen();

  for (const char* name : {"nan", "inf", "negative", "fraction", "huge", "past_high"}) {
    const std::string e = error_of([&] { f.whole_number_attribute("/", name, 0, 10); });
    EXPECT_NE(e.find(path_.string() + ": attribute " + name + " of / = "), std::string::npos) << e;
    EXPECT_NE(e.find(" is not a whole number in [0, 10]"), std::string::npos) << e;
  }
  const std::string huge = error_of([&] { f.whole_number_attribute("/", "huge", 0, 10); });
  EXPECT_NE(huge.find("attribute huge of / = 1e+19 is not"), std::string::npos) << huge;
  EXPECT_EQ(f.whole_number_attribute("/", "ten", 0, 10), 10);
  EXPECT_EQ(f.whole_number_attribute("/", "integer", 0, 100), 42);
}

TEST_F(Hdf5File, StringAttributeMustBeOneString) {
  const hid_t fixed = H5Tcopy(H5T_C_S1);
  H5Tset_size(fixed, 4);
  put("strings", fixed, "abcdefghijkl", 3);
  H5Tclose(fixed);
  const double number = 1;
  put("number", H5T_NATIVE_DOUBLE, &number);
  const H5File f = reopen();

  const std::string strings = error_of([&] { f.string_attribute("/", "strings"); });
  EXPECT_NE(strings.find("attribute strings of / holds 3 values, expected one string"),
            std::string::npos)
      << strings;
  const std::string not_string = error_of([&] { f.string_attribute("/", "number"); });
  EXPECT_NE(not_string.find("attribute number of / is not a string"), std::string::npos)
      << not_string;
}

TEST_F(Hdf5File, VariableLengthStringsReadAsTheirText) {
  for (const H5T_cset_t cset : {H5T_CSET_ASCII, H5T_CSET_UTF8}) {
    const hid_t type = variable_string(cset);
    const char* kind = "demcal prepared sample";
    const char* empty = "";
    put(cset == H5T_CSET_ASCII ? "ascii" : "utf8", type, &kind);
    put(cset == H5T_CSET_ASCII ? "ascii_empty" : "utf8_empty", type, &empty);
    H5Tclose(type);
  }
  const H5File f = reopen();
  for (const char* name : {"ascii", "utf8"}) {
    EXPECT_EQ(f.string_attribute("/", name), "demcal prepared sample") << name;
    EXPECT_EQ(f.string_attribute("/", std::string(name) + "_empty"), "") << name;
  }
}

TEST_F(Hdf5File, DatasetMustHoldNumbers) {
  const hid_t text = H5Tcopy(H5T_C_S1);
  H5Tset_size(text, 8);
  const hsize_t n = 2;
  const hid_t space = H5Screate_simple(1, &n, nullptr);
  const hid_t set = H5Dcreate2(file_, "names", text, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT);
  ASSERT_GE(set, 0);
  ASSERT_GE(H5Dwrite(set, text, H5S_ALL, H5S_ALL, H5P_DEFAULT, "radius_mvelocity"), 0);
  H5Dclose(set);
  H5Sclose(space);
  H5Tclose(text);
  const H5File f = reopen();
  const std::string e = error_of([&] { f.read_doubles("names"); });
  EXPECT_NE(e.find("dataset names does not hold numbers"), std::string::npos) << e;
}

TEST_F(Hdf5File, OwnAttributesAndDatasetsRoundTrip) {
  H5Fclose(file_);
  file_ = -1;
  {
    H5File f(path_.string(), H5File::Mode::create);
    f.set_attribute("/state", "kind", "sample");
    f.set_attribute("/state", "empty", "");
    f.set_attribute("/state", "format_version", 2.0);
    f.write("/state/x", std::vector<double>{1, 2, 3, 4, 5, 6}, 3);
  }
  const H5File f(path_.string(), H5File::Mode::read);
  EXPECT_EQ(f.string_attribute("/state", "kind"), "sample");
  EXPECT_EQ(f.string_attribute("/state", "empty"), "");
  EXPECT_EQ(f.number_attribute("/state", "format_version"), 2.0);
  std::size_t cols = 0;
  EXPECT_EQ(f.read_doubles("/state/x", &cols), (std::vector<double>{1, 2, 3, 4, 5, 6}));
  EXPECT_EQ(cols, 3u);
}

}  // namespace
}  // namespace workflows
