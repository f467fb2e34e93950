#pragma once
// A full disk, without root: while a FileSizeLimit lives, every file this process (and a child
// it starts) writes is limited to `bytes` (RLIMIT_FSIZE). SIGXFSZ is ignored, so a write past it
// fails with EFBIG, as one on a full disk fails with ENOSPC.
#include <sys/resource.h>

#include <csignal>

namespace test {

struct FileSizeLimit {
  explicit FileSizeLimit(rlim_t bytes) {
    getrlimit(RLIMIT_FSIZE, &saved);
    previous_handler = std::signal(SIGXFSZ, SIG_IGN);
    rlimit limited = saved;
    limited.rlim_cur = bytes;
    setrlimit(RLIMIT_FSIZE, &limited);
  }
  ~FileSizeLimit() {
    setrlimit(RLIMIT_FSIZE, &saved);
    std::signal(SIGXFSZ, previous_handler);
  }
  FileSizeLimit(const FileSizeLimit&) = delete;
  FileSizeLimit& operator=(const FileSizeLimit&) = delete;

  rlimit saved{};
  void (*previous_handler)(int) = nullptr;
};

}  // namespace test
