# Thin wrapper: every target installs what is missing, configures and builds first.
BUILD ?= build
JOBS  ?= $(shell nproc)
CMAKE_FLAGS ?=

.PHONY: all deps configure build test demo bench clean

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
	@bash workflows/demo.sh $(BUILD)

bench: build
	@$(BUILD)/demcal bench --particles 10000 --steps 2000 --threads 1
	@$(BUILD)/demcal bench --particles 10000 --steps 2000 --threads 2

clean:
	rm -rf $(BUILD)
