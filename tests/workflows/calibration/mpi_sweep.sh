#!/usr/bin/env bash
# Two MPI ranks share one sweep and rank 0 alone writes the store: it ends complete (a rerun on
# one process finds every point and evaluates none), both ranks evaluated, one summary printed.
# Usage: mpi_sweep.sh DEMCAL MPIEXEC [MPIEXEC_ARGS...]
set -euo pipefail
demcal=$1
shift
dir=$(mktemp -d "${TMPDIR:-/tmp}/demcal_test_mpi_sweep.XXXXXX")
trap 'rm -rf "$dir"' EXIT
cat > "$dir/sweep.toml" <<'TOML'
set = ["sample.particles=250", "sample.seed=3", "triaxial.max_axial_strain=0.02",
       "engine.threads=1"]
[design]
kind = "lhs"
points = 4
seed = 1
[parameters.kn_Pa]
low = 4e8
high = 4e9
scale = "log"
TOML
fail() { echo "FAIL: $*"; echo "--- mpi run: stdout"; cat "$dir/mpi.out"; echo "--- stderr";
         cat "$dir/mpi.err"; exit 1; }
"$@" "$demcal" sweep --config "$dir/sweep.toml" --out "$dir/out" > "$dir/mpi.out" 2> "$dir/mpi.err" \
  || fail "mpirun exited with $?"
grep -q "2 MPI ranks share the points" "$dir/mpi.err" || fail "not run over 2 ranks"
grep -q "sweep (rank 1) \[1/2\] point" "$dir/mpi.err" || fail "rank 1 evaluated nothing"
[ "$(grep -c "^4 points: 4 ok" "$dir/mpi.out")" = 1 ] || fail "expected one summary, 4 ok"
"$demcal" sweep --config "$dir/sweep.toml" --out "$dir/out" > "$dir/one.out" 2> "$dir/one.err"
grep -q "4 of 4 points already in" "$dir/one.err" || { cat "$dir/one.err"; fail "store incomplete"; }
echo "ok: 2 ranks, 4 points, one store"
