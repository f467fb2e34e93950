#pragma once
// The libFuzzer side of an entry point: a std::exception with a message is a handled bad input;
// a Finding, a non-std exception or an empty message aborts, and libFuzzer saves the input.
// Crashes, leaks and undefined behaviour are caught by ASan/UBSan (-fno-sanitize-recover).
#include <omp.h>

#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>
#include <string_view>

#include "tests/fuzz/fuzz_entry_points.hpp"

namespace demcal_fuzz {

template <class Entry>
int run_one(Entry entry, const std::uint8_t* data, std::size_t size) {
  try {
    entry(std::string_view(reinterpret_cast<const char*>(data), size));
  } catch (const Finding& f) {
    std::fprintf(stderr, "demcal fuzz finding: %s\n", f.what.c_str());
    std::abort();
  } catch (const std::exception& e) {
    if (e.what() == nullptr || *e.what() == '\0') {
      std::fprintf(stderr, "demcal fuzz finding: exception without a message\n");
      std::abort();
    }
    if (std::getenv("DEMCAL_FUZZ_VERBOSE")) std::fprintf(stderr, "handled: %s\n", e.what());
  }
  return 0;
}

}  // namespace demcal_fuzz

// One thread: the inputs are tiny, and a deterministic schedule keeps a crash reproducible.
#define DEMCAL_FUZZ_TARGET(entry)                                                     \
  extern "C" int LLVMFuzzerInitialize(int*, char***) {                                \
    omp_set_num_threads(1);                                                           \
    return 0;                                                                         \
  }                                                                                   \
  extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) { \
    return demcal_fuzz::run_one(entry, data, size);                                   \
  }
