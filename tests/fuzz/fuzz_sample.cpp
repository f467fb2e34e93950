// libFuzzer target for the HDF5 sample reader: workflows::load_sample, then three steps of the
// loaded sample; no HDF5 object may stay open afterwards.
#include "tests/fuzz/fuzz_target.hpp"

DEMCAL_FUZZ_TARGET(demcal_fuzz::sample_input)
