#!/usr/bin/env bash
# Runs each libFuzzer target for a bounded time (make fuzz):
#   tests/fuzz/run.sh BUILD_DIR [SECONDS [TARGET...]]     targets: config kfs csv sample
# Seeds: tests/fuzz/corpus/<target>/ and tests/fuzz/regressions/<target>/ (read only); what the
# fuzzer learns goes to BUILD_DIR/fuzz-corpus/<target>/, crashing inputs to
# BUILD_DIR/fuzz-findings/<target>/. Exits 1 if any target found a crash, leak, UB or timeout.
set -uo pipefail
build=${1:?usage: run.sh BUILD_DIR [SECONDS [TARGET...]]}
seconds=${2:-60}
shift $(( $# < 2 ? $# : 2 ))
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=(config kfs csv sample)
here=$(cd "$(dirname "$0")" && pwd)
# One thread per fuzzer (also set in LLVMFuzzerInitialize); HDF5 must not lock the temp files.
export OMP_NUM_THREADS=1 OMP_WAIT_POLICY=passive HDF5_USE_FILE_LOCKING=FALSE
# A request beyond ASan's 1 TB cap returns null as malloc does in production (libhdf5 asks for
# petabytes on some corrupt files and handles the null); what reaches 1 GB is still a finding
# (-malloc_limit_mb below), and demcal's own vectors throw std::bad_alloc.
export ASAN_OPTIONS="${ASAN_OPTIONS:+$ASAN_OPTIONS:}allocator_may_return_null=1"

status=0
for t in "${targets[@]}"; do
  fuzzer=$build/tests/fuzz/fuzz_$t
  [ -x "$fuzzer" ] || { echo "fuzz: $fuzzer is missing (make fuzz-build)" >&2; exit 2; }
  corpus=$build/fuzz-corpus/$t
  findings=$build/fuzz-findings/$t
  log=$build/fuzz-findings/$t.log
  mkdir -p "$corpus" "$findings"
  # Regression inputs as seeds too, less those of known open bugs (they would stop the run at
  # once, every time): links in BUILD_DIR/fuzz-seeds/<target>/.
  seeds=("$here/corpus/$t" "$build/fuzz-seeds/$t")
  rm -rf "$build/fuzz-seeds/$t" && mkdir -p "$build/fuzz-seeds/$t"
  skipped=0
  for f in "$here/regressions/$t"/*; do
    [ -f "$f" ] || continue
    if awk -v k="$t/$(basename "$f")" '$1 == k { found = 1 } END { exit !found }' \
         "$here/regressions/KNOWN_OPEN"; then
      skipped=$((skipped + 1))
    else
      ln -s "$f" "$build/fuzz-seeds/$t/"
    fi
  done
  [ $skipped -gt 0 ] && echo "fuzz_$t: $skipped known open input(s) not re-fed (regressions/KNOWN_OPEN)"
  start=$(date +%s)
  # -timeout: a single input taking this long is a hang (a finding); -rss_limit_mb and
  # -malloc_limit_mb: a small input must not make the reader allocate gigabytes.
  "$fuzzer" -dict="$here/dict/$t.dict" -max_total_time="$seconds" -timeout=20 \
    -rss_limit_mb=2048 -malloc_limit_mb=1024 -print_final_stats=1 \
    -artifact_prefix="$findings/" "$corpus" "${seeds[@]}" > "$log" 2>&1
  rc=$?
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  cov=$(grep -oE 'cov: [0-9]+' "$log" | tail -1)
  if [ $rc -eq 0 ]; then
    echo "fuzz_$t: no finding in $(( $(date +%s) - start )) s (${runs:-?} inputs, ${cov:-cov: ?})"
  else
    status=1
    echo "fuzz_$t: FINDING (exit $rc) after $(( $(date +%s) - start )) s; input(s) in $findings/,"
    echo "  log $log; reproduce with: $fuzzer $findings/<file>"
    grep -E '^(==[0-9]+==ERROR|SUMMARY|demcal fuzz finding|.*runtime error)' "$log" | head -5 |
      sed 's/^/  /'
  fi
done
exit $status
