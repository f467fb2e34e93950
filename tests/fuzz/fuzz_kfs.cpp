// libFuzzer target for the Karlsruhe .dat reader: workflows::read_kfs and format inference.
#include "tests/fuzz/fuzz_target.hpp"

DEMCAL_FUZZ_TARGET(demcal_fuzz::kfs_input)
