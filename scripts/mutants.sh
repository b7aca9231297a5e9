#!/usr/bin/env bash
# Mutation testing (`make mutants`, docs/testing.md): runs cargo-mutants on the
# crates that hold the safety and protocol rules, each on its own (`--package`, so
# a mutant rebuilds that crate and its tests, never the daemon), and prints each
# crate's caught / missed / unviable / timeout counts and its score.
#
# Usage: scripts/mutants.sh [CRATE...]   (default: safety protocol onboard)
#   MUTANTS_JOBS   parallel builds (default 1; the machine is shared: keep it at 1 or 2)
#   MUTANTS_ARGS   more cargo-mutants arguments (e.g. "--file safety/src/lib.rs")
#   MUTANTS_OUT    where the reports go (default target/mutants/CRATE/mutants.out)
#
# Not part of `make test` (CI's budget): a manual target. Exits 1 when a crate is
# below its target (95 % of viable mutants killed for safety and onboard, 90 % for
# protocol), 2 when cargo-mutants could not run.
set -euo pipefail
cd "$(dirname "$0")/.."

MUTANTS_VERSION=27.1.0
if ! cargo mutants --version >/dev/null 2>&1; then
  echo "mutants: installing cargo-mutants $MUTANTS_VERSION from crates.io" >&2
  cargo install --locked cargo-mutants --version "$MUTANTS_VERSION"
fi

jobs="${MUTANTS_JOBS:-1}"
out_root="${MUTANTS_OUT:-target/mutants}"
crates=("$@")
[ ${#crates[@]} -gt 0 ] || crates=(safety protocol onboard)
mkdir -p "$out_root"
runs="$out_root/.runs"
rm -f "$runs"

# The self-test tables (`selftest.rs`) are test code behind a feature, and the
# onboard image (`main.rs`, `chip/`) is not compiled on the host: a mutant there
# cannot be caught by a host test, so they are not mutated.
for c in "${crates[@]}"; do
  case "$c" in
    safety) pkg=brittlestar-safety target=95 excl=() ;;
    protocol) pkg=brittlestar-protocol target=90 excl=(--exclude 'firmware/protocol/src/selftest.rs') ;;
    onboard)
      pkg=brittlestar-onboard target=95
      excl=(--exclude 'firmware/onboard/src/selftest.rs' --exclude 'firmware/onboard/src/main.rs'
        --exclude 'firmware/onboard/src/chip/**') ;;
    *) echo "mutants: unknown crate '$c' (safety, protocol, onboard)" >&2; exit 2 ;;
  esac
  out="$out_root/$c"
  mkdir -p "$out"
  echo "mutants: $pkg (-j $jobs), report in $out/mutants.out" >&2
  # Exit 2 is "some mutants were missed" and 3 "some timed out": the score below
  # decides. Anything else (4: the unmutated tests fail) is an error.
  set +e
  # shellcheck disable=SC2086
  cargo mutants --package "$pkg" --jobs "$jobs" --output "$out" --no-shuffle \
    "${excl[@]}" ${MUTANTS_ARGS:-}
  status=$?
  set -e
  if [ "$status" -ne 0 ] && [ "$status" -ne 2 ] && [ "$status" -ne 3 ]; then
    echo "mutants: cargo-mutants failed on $pkg (exit $status)" >&2
    exit 2
  fi
  echo "$c $pkg $target $out/mutants.out/outcomes.json" >> "$runs"
done

# The score: killed (caught, or timed out: the tests noticed by never ending) over
# viable (every mutant that built). Unviable mutants (did not compile) do not count.
status=0
python3 - "$runs" <<'EOF' || status=$?
import json, sys
below = False
seen = {}
for line in open(sys.argv[1]):
    name, pkg, target, path = line.split()
    seen[name] = (pkg, float(target), path)
print(f"{'crate':<22} {'caught':>6} {'missed':>6} {'unviable':>8} {'timeout':>7} {'score':>7} target")
for name, (pkg, target, path) in seen.items():
    o = json.load(open(path))
    caught, missed, unviable, timeout = o["caught"], o["missed"], o["unviable"], o["timeout"]
    viable = caught + missed + timeout
    score = 100.0 * (caught + timeout) / viable if viable else 100.0
    ok = score >= target
    below |= not ok
    print(f"{pkg:<22} {caught:>6} {missed:>6} {unviable:>8} {timeout:>7} {score:>6.1f}% >= {target:.0f}% {'ok' if ok else 'BELOW'}")
    for m in o["outcomes"]:
        if m.get("summary") == "MissedMutant":
            s = m["scenario"]["Mutant"]
            print(f"  missed: {s['name']}")
sys.exit(1 if below else 0)
EOF
rm -f "$runs"
exit "$status"
