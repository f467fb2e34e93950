# Thin wrapper: every target installs what is missing, configures and builds first.
BUILD ?= build
JOBS  ?= $(shell nproc)
CMAKE_FLAGS ?=

.PHONY: all deps configure build test demo bench bench-scaling loop-twins clean

all: build

deps:
	@bash .ci/install-deps

configure: deps
	@cmake -S . -B $(BUILD) -G Ninja $(CMAKE_FLAGS) > /dev/null

build: configure
	@cmake --build $(BUILD) -j $(JOBS)

test: build
	@cd $(BUILD) && ctest --output-on-failure -j $(JOBS) --timeout 900

demo: build
	@bash workflows/cli/demo.sh $(BUILD)

# Five timed segments each: the median and the range (one run on a VM varies by +-20 %). Each
# run alternates the engine on a fresh sample, the same sample saved and loaded back from HDF5,
# and the bare kernel of the law on its fixed contacts: `loaded_over_fresh` and
# `engine_over_kernel` in the JSON (dem/README.md).
bench: build
	@$(BUILD)/workflows/demcal bench --particles 10000 --steps 2000 --threads 1 --repeats 5 --kernel \
	  --save-sample $(BUILD)/bench-sample-10000.h5
	@$(BUILD)/workflows/demcal bench --particles 10000 --steps 2000 --threads 2 --repeats 5 --kernel \
	  --save-sample $(BUILD)/bench-sample-10000.h5

# Cost against size (README): each size in its own process, then a Markdown table on stdout.
# Every size is prepared alike and quickly (README); 100 000 spheres still take several minutes,
# BENCH_SIZES=1000,10000 for a quicker look.
BENCH_SIZES   ?= 1000,10000,100000
BENCH_STEPS   ?= 2000
BENCH_THREADS ?= 1
BENCH_REPEATS ?= 3
bench-scaling: build
	@$(BUILD)/workflows/demcal bench --sizes $(BENCH_SIZES) --steps $(BENCH_STEPS) \
	  --threads $(BENCH_THREADS) --repeats $(BENCH_REPEATS)

clean:
	rm -rf $(BUILD)

# --- Sanitizers and fuzzing (separate build trees; `make test` is untouched) -----------------
# At most 2 jobs: these builds are heavy and the machines are small and shared.
SANITIZE_BUILD ?= build-sanitize
FUZZ_BUILD     ?= build-fuzz
FUZZ_SECONDS   ?= 60
SLOW_JOBS      ?= $(shell n=$$(nproc); echo $$(( n < 2 ? n : 2 )))
SANITIZER_ENV  := ASAN_OPTIONS=detect_leaks=1 \
                  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
                  LSAN_OPTIONS=suppressions=$(CURDIR)/tests/lsan.supp:print_suppressions=0

.PHONY: test-sanitize fuzz fuzz-build

# ASan + UBSan with GCC, -O1 with assertions on; builds and runs the ctest suite but the
# whole-workflow DEM tests, which run about 40x slower instrumented (hours for the loop twins).
# OpenMPI's own leaks in the MPI test are suppressed (tests/lsan.supp). SANITIZE_EXCLUDE= runs
# everything.
SANITIZE_EXCLUDE ?= ^(Loop|Triaxial|CalibrationDem)\.
test-sanitize: deps
	@cmake -S . -B $(SANITIZE_BUILD) -G Ninja -DCMAKE_C_COMPILER=gcc -DCMAKE_CXX_COMPILER=g++ \
	  -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-O1 -g" -DDEMCAL_SANITIZE=ON > /dev/null
	@$(SANITIZER_ENV) cmake --build $(SANITIZE_BUILD) -j $(SLOW_JOBS)
	@cd $(SANITIZE_BUILD) && $(SANITIZER_ENV) ctest --output-on-failure -j $(SLOW_JOBS) --timeout 1800 \
	  $(if $(SANITIZE_EXCLUDE),-E '$(SANITIZE_EXCLUDE)')

# libFuzzer targets (clang 14) for the config loader, the measured-data readers and the HDF5
# sample reader, with ASan + UBSan; only the libraries they need are compiled.
fuzz-build: deps
	@bash .ci/install-deps --fuzz
	@cmake -S . -B $(FUZZ_BUILD) -G Ninja -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ \
	  -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-O1 -g" -DDEMCAL_SANITIZE=ON \
	  -DDEMCAL_FUZZ=ON > /dev/null
	@cmake --build $(FUZZ_BUILD) -j $(SLOW_JOBS) --target demcal_fuzzers

# Runs each fuzzer for FUZZ_SECONDS; fails on the first crash, leak or UB report.
fuzz: fuzz-build
	@$(SANITIZER_ENV) bash tests/fuzz/run.sh $(FUZZ_BUILD) $(FUZZ_SECONDS)

# The loop's twins at a size of choice (tests/workflows/loop/test_loop.cpp, LoopTwins): data of a
# hidden effect made on a cloud of twice the loop's size and another seed, and YADE's Hertz-Mindlin
# curves (data/yade-hertz); each planted effect must be chosen with after <= 0.7 base_refit, the
# base law must give none. Hours at 1000 spheres. Each twin's loop (loop.json, report/) is kept in
# TWIN_OUT/<twin>; TWIN_FILTER picks twins (e.g. '*Yade*'); TWIN_RESUME=1 goes on from the DEM
# runs a stopped twin kept there instead of emptying it.
TWIN_SPHERES ?= 1000
TWIN_OUT     ?= $(BUILD)/loop-twins
TWIN_FILTER  ?= *
TWIN_RESUME  ?=
loop-twins: build
	@DEMCAL_TWIN_SPHERES=$(TWIN_SPHERES) DEMCAL_TWIN_OUT=$(abspath $(TWIN_OUT)) \
	  DEMCAL_TWIN_RESUME=$(TWIN_RESUME) OMP_WAIT_POLICY=passive \
	  $(BUILD)/tests/test_workflows \
	  --gtest_also_run_disabled_tests --gtest_filter='LoopTwins.$(TWIN_FILTER)'
