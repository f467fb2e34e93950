#pragma once
// Files written so that a reader never finds one half-written: under `path.tmp`, checked after
// the close (a full disk shows there, in the buffered writes), then renamed (atomic on POSIX
// within one file system). Every text and VTK output goes through here; HDF5 files through
// workflows::write_hdf5_atomically, which ends in commit_file.
#include <string>

namespace viz {

// Renames `tmp_path` onto `path`; throws naming `path` if that fails.
void commit_file(const std::string& tmp_path, const std::string& path);

// Writes `bytes` to `path` through `path.tmp`. On failure the temporary file is removed, `path`
// is left as it was, and the error names `path`.
void write_file_atomically(const std::string& path, const std::string& bytes);

}  // namespace viz
