// libFuzzer target for the CSV curve reader: workflows::read_csv_curve and format inference.
#include "tests/fuzz/fuzz_target.hpp"

DEMCAL_FUZZ_TARGET(demcal_fuzz::csv_input)
