#!/usr/bin/env bash
# Runs one stage of `make test` and prints how long it took:
#   scripts/stage.sh NAME COMMAND [ARGS...]
# prints `stage NAME: 12.3 s ok` (or `FAILED (exit N)`) to stderr and, when
# STAGE_LOG names a file (.ci/run sets it), appends the same line there for the
# summary at the end of the run. When the stage fails, the lines of its output
# that say why (cargo's errors, a full disk, a killed compiler, a failed test)
# go to STAGE_LOG as well, so the summary's tail names the cause even when only
# the tail of a long log is kept. Exits with the command's status.
set -uo pipefail
if [ $# -lt 2 ]; then
  echo "usage: scripts/stage.sh NAME COMMAND [ARGS...]" >&2
  exit 2
fi
name=$1
shift
start=$(date +%s.%N)
out=$(mktemp)
# The output is shown as it comes and kept for the failure's summary.
"$@" 2>&1 | tee "$out"
status=${PIPESTATUS[0]}
end=$(date +%s.%N)
verdict=ok
[ "$status" -eq 0 ] || verdict="FAILED (exit $status)"
line=$(awk -v n="$name" -v a="$start" -v b="$end" -v v="$verdict" \
  'BEGIN { printf "stage %-10s %8.1f s  %s", n ":", b - a, v }')
echo "$line" >&2
if [ -n "${STAGE_LOG:-}" ]; then
  echo "$line" >>"$STAGE_LOG"
  if [ "$status" -ne 0 ]; then
    why=$(grep -E 'error(\[E[0-9]+\])?:|No space left|signal: [0-9]+|SIGKILL|panicked at|^test .* FAILED|^FAILED|failures:|Killed|could not|failed to' "$out" | tail -n 20)
    [ -n "$why" ] || why=$(tail -n 20 "$out")
    printf '%s\n' "$why" | sed 's/^/    | /' >>"$STAGE_LOG"
  fi
fi
rm -f "$out"
exit "$status"
