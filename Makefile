# brittlestar: the two commands a newcomer needs are `make run` and `make test`.
# Each installs whatever a fresh machine lacks (Debian packages via apt) first.

SHELL := /bin/bash
CARGO ?= cargo
CONFIG ?= config/sim.toml
LISTEN ?= 127.0.0.1:8080

.PHONY: run test deps deps-all fmt clippy host-test python-test qemu-test firmware bench module-check \
        flash-onboard flash-central mutants fuzz

## The daemon on the simulator.
run: deps
	$(CARGO) run --release --bin brittlestar -- run --config $(CONFIG) --listen $(LISTEN)

# Runs one stage of `make test` and prints its duration (STAGE_LOG: also to a file).
STAGE := scripts/stage.sh

# Clippy's lints and the test build in one compile. `cargo clippy` is `cargo check`
# with clippy's driver wrapping rustc for the workspace's own crates (that is all
# these two variables say; CLIPPY_ARGS is how cargo-clippy passes `-D warnings` to
# it). Wrapping the test build instead compiles every dependency once, fully,
# rather than once in check mode for clippy and again for the tests: on a clean
# clone that was 722 s of clippy before the host tests. The lint set is the same as
# `make clippy` (`--all-targets`: lib, bins, tests, benches), and a lint fails the
# build. host-test runs under the same environment, so nothing is rebuilt.
LINTED := env RUSTC_WORKSPACE_WRAPPER=clippy-driver CLIPPY_ARGS=-D__CLIPPY_HACKERY__warnings__CLIPPY_HACKERY__

## Everything CI checks: format, module cycles, lints (with the test build), firmware images,
## host tests, Python tests, QEMU tests, schemathesis.
## Each stage prints its duration (`stage NAME: N s`).
test:
	@$(STAGE) deps $(MAKE) --no-print-directory deps-all
	@$(STAGE) fmt $(CARGO) fmt --all --check
	@$(STAGE) module-check $(MAKE) --no-print-directory module-check
	@$(STAGE) lint-build $(LINTED) $(CARGO) test --workspace --all-targets --no-run
	@$(STAGE) firmware $(MAKE) --no-print-directory firmware
	@$(STAGE) host-test $(LINTED) $(MAKE) --no-print-directory host-test
	@$(STAGE) python $(MAKE) --no-print-directory python-test
	@$(STAGE) qemu-test $(MAKE) --no-print-directory qemu-test
	@$(STAGE) schemathesis scripts/schemathesis.sh

## The dependency graph among the crate's top-level modules; fails on a cycle
## through config, http, daemon, link, sim, primitives, control, status or metrics.
module-check:
	python3 scripts/module-graph.py

host-test:
	$(CARGO) test --workspace

## The protocol, onboard and central self-tests on a Cortex-M4 under QEMU.
qemu-test:
	scripts/qemu-test.sh

## The Python package's tests (python/tests) against the daemon binary that
## host-test built (target/debug/brittlestar), in the venv `deps-all` made. The
## Zenoh test must run, not skip: `zenoh` is a default feature.
PY_VENV ?= $(HOME)/.cache/brittlestar/py-venv
python-test:
	BRITTLESTAR_BIN=$(CURDIR)/target/debug/brittlestar BRITTLESTAR_REQUIRE_ZENOH=1 $(PY_VENV)/bin/python -m pytest -q python/tests

## Both nRF52832 images (thumbv7em-none-eabihf), with their flash and RAM use.
firmware:
	scripts/firmware.sh build

## Flash with probe-rs (documented in docs/firmware.md; not run in CI).
flash-onboard:
	scripts/firmware.sh flash-onboard

flash-central:
	scripts/firmware.sh flash-central

bench:
	$(CARGO) bench

## Mutation testing (cargo-mutants) of the safety crate, firmware/protocol and the
## onboard state machine; prints each crate's score. Manual, not part of `make test`
## (about an hour on one core; docs/testing.md). MUTANTS_JOBS=2 for two builds at once.
mutants:
	scripts/mutants.sh

deps:
	@scripts/install-deps.sh host

deps-all:
	@scripts/install-deps.sh host firmware browser deploy python

fmt:
	$(CARGO) fmt --all

clippy:
	$(CARGO) clippy --workspace --all-targets -- -D warnings

## Fuzzing (cargo-fuzz, nightly) of the decoder, the HTTP bodies, the config and
## library loaders and experiment files, FUZZ_SECONDS (600) per target; prints a
## table. Manual, not part of `make test` (docs/testing.md, "Fuzzing"); the corpora
## run on stable in `make test` (tests/it/fuzz_corpus.rs).
fuzz:
	scripts/fuzz.sh
