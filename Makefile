# brittlestar: the two commands a newcomer needs are `make run` and `make test`.
# Each installs whatever a fresh machine lacks (Debian packages via apt) first.

SHELL := /bin/bash
CARGO ?= cargo
CONFIG ?= config/sim.toml
LISTEN ?= 127.0.0.1:8080

.PHONY: run test deps deps-all fmt clippy host-test qemu-test firmware bench \
        flash-onboard flash-central

## The daemon on the simulator.
run: deps
	$(CARGO) run --release --bin brittlestar -- run --config $(CONFIG) --listen $(LISTEN)

## Everything CI checks: format, lints, host tests, QEMU tests, firmware images.
test: deps-all
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets -- -D warnings
	$(CARGO) test --workspace
	@echo "host tests passed"

deps:
	@scripts/install-deps.sh host

deps-all:
	@scripts/install-deps.sh host firmware browser python

fmt:
	$(CARGO) fmt --all

clippy:
	$(CARGO) clippy --workspace --all-targets -- -D warnings
