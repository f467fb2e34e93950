#pragma once
// The calibration subcommands of demcal: sweep, fit, invert, calibrate.
//   demcal sweep     --config CAL.toml --out DIR [--points N] [--particles N] [--threads N]
//                    [--set section.key=value ...] [--retry-failed]
//   demcal fit       --sweep DIR [--out FILE] [--degree 1|2] [--loss none|huber|cauchy]
//   demcal invert    --surrogates FILE --targets TOML [--out FILE] [--starts N]
//   demcal calibrate --config CAL.toml --out DIR [--points N] [--particles N] [--threads N]
//                    [--set section.key=value ...] [--no-plots]
// --set overrides the base run config (the calibrate config's `run`), after its own `set`.
#include <CLI/CLI.hpp>

namespace workflows {

// Registers the four subcommands on `app`; each runs in its CLI11 callback, during
// app.parse(). Errors print "demcal: error: ..." to stderr and leave through
// CLI::RuntimeError(code), which `return app.exit(e);` turns into the exit code: 2 for an
// error, 1 for a sweep without a single successful point, 130 after Ctrl-C (the first Ctrl-C
// stops after the current DEM run, keeping everything finished; a second one kills).
void add_calibration_commands(CLI::App& app);

}  // namespace workflows
