#include "viz/files.hpp"

#include <filesystem>
#include <fstream>
#include <stdexcept>

namespace viz {

void commit_file(const std::string& tmp_path, const std::string& path) {
  std::error_code ec;
  std::filesystem::rename(tmp_path, path, ec);
  if (ec) throw std::runtime_error(path + ": cannot write (" + ec.message() + ")");
}

void write_file_atomically(const std::string& path, const std::string& bytes) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out.write(bytes.data(), std::streamsize(bytes.size()));
    out.close();
    if (!out) {
      std::error_code ec;
      std::filesystem::remove(tmp, ec);  // a full disk gets its space back
      throw std::runtime_error(path + ": cannot write (disk full or not writable?)");
    }
  }
  commit_file(tmp, path);
}

}  // namespace viz
