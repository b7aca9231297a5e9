#!/usr/bin/env bash
# Fuzzing (`make fuzz`, docs/testing.md "Fuzzing"): every cargo-fuzz target in fuzz/
# (the protocol decoder, the goal, mission and tune-colors bodies, the config and
# primitive-library loaders, experiment files) for FUZZ_SECONDS each, from the
# corpus in the repository, and a table of each target's runs, speed and outcome.
#
# Usage: scripts/fuzz.sh [TARGET...]   (default: all of `cargo fuzz list`)
#   FUZZ_SECONDS  time per target (default 600: the issue's 10 minutes)
#   FUZZ_JOBS     targets at once (default 1; 2 on an otherwise idle 2-core machine)
#   FUZZ_MERGE=1  afterwards, merge what was found (minimised) into fuzz/corpus/
#
# New inputs go to target/fuzz-corpus/TARGET, never into the repository's corpus
# (unless FUZZ_MERGE=1). A crash, hang (-timeout, 10 s an input) or out-of-memory
# (-rss_limit_mb, 2048) leaves its input in fuzz/artifacts/TARGET/ and the script
# exits 1; add it to fuzz/corpus/TARGET/ once fixed, and the stable corpus test
# (tests/it/fuzz_corpus.rs) keeps it fixed. Needs a nightly toolchain (installed
# with rustup when missing) and cargo-fuzz (installed from crates.io when missing).
# Not part of `make test`: the instrumented build alone is ~15 minutes on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."

FUZZ_VERSION=0.13.2
if ! rustup toolchain list | grep -q '^nightly'; then
  echo "fuzz: installing the nightly toolchain" >&2
  rustup toolchain install nightly --profile minimal
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz: installing cargo-fuzz $FUZZ_VERSION from crates.io" >&2
  cargo install --locked cargo-fuzz --version "$FUZZ_VERSION"
fi

secs="${FUZZ_SECONDS:-600}"
jobs="${FUZZ_JOBS:-1}"
cd fuzz
targets=("$@")
[ ${#targets[@]} -gt 0 ] || mapfile -t targets < <(cargo +nightly fuzz list)
# `-s none`: the targets are safe Rust (the parsers never reach OpenCV's C++), so
# AddressSanitizer would only halve the speed; overflow checks and debug
# assertions stay on (`-a`), so an arithmetic overflow is a crash.
echo "fuzz: building ${#targets[*]} targets (nightly, -s none -a)" >&2
cargo +nightly fuzz build -s none -a
work=../target/fuzz-corpus
mkdir -p "$work" logs
run_one() {
  local t=$1
  mkdir -p "$work/$t" "corpus/$t" "artifacts/$t"
  cargo +nightly fuzz run -s none -a "$t" "$work/$t" "corpus/$t" -- \
    -max_total_time="$secs" -timeout=10 -rss_limit_mb=2048 -max_len=65536 \
    -print_final_stats=1 > "logs/$t.log" 2>&1
  echo $? > "logs/$t.rc"
}
rm -f logs/*.rc
running=0
for t in "${targets[@]}"; do
  run_one "$t" &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then wait -n || true; running=$((running - 1)); fi
done
wait || true

fail=0
printf '%-12s %10s %9s %8s %6s  %s\n' target runs "exec/s" corpus secs outcome
for t in "${targets[@]}"; do
  rc=$(cat "logs/$t.rc" 2>/dev/null || echo 99)
  runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$' || echo '?')
  eps=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "logs/$t.log" | grep -o '[0-9]*$' || echo '?')
  cov=$(grep -o 'corp: [0-9]*' "logs/$t.log" | tail -1 | grep -o '[0-9]*$' || echo '?')
  if [ "$rc" = 0 ]; then outcome="0 crashes, hangs or OOM"; else
    outcome="FAILED (exit $rc): $(grep -m1 -E 'panicked|ERROR: libFuzzer|deadly signal|timeout|out-of-memory' "logs/$t.log" || echo "see fuzz/logs/$t.log")"
    fail=1
  fi
  printf '%-12s %10s %9s %8s %6s  %s\n' "$t" "$runs" "$eps" "$cov" "$secs" "$outcome"
  if [ "${FUZZ_MERGE:-0}" = 1 ] && [ "$rc" = 0 ]; then
    # libFuzzer's merge: adds to the first directory each input of the others
    # that reaches code the first does not.
    cargo +nightly fuzz run -s none -a "$t" "corpus/$t" "$work/$t" -- -merge=1 \
      > "logs/$t.merge.log" 2>&1 || echo "fuzz: merge of $t failed (logs/$t.merge.log)" >&2
  fi
done
exit $fail
