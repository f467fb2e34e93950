#pragma once
// The version every output file records: `git describe --always --dirty --tags` of the source
// tree at the last build (not at configure time), or v<project version>-nogit outside git.
namespace workflows {
const char* demcal_version();
}  // namespace workflows
