// libFuzzer target for the TOML run config: workflows::parse_config (with `--set` overrides after
// a NUL byte), then the accepted config's round trip through to_json / config_from_json.
#include "tests/fuzz/fuzz_target.hpp"

DEMCAL_FUZZ_TARGET(demcal_fuzz::config_input)
