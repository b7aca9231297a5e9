#!/usr/bin/env bash
# Runs one stage of `make test` and prints how long it took:
#   scripts/stage.sh NAME COMMAND [ARGS...]
# prints `stage NAME: 12.3 s ok` (or `FAILED (exit N)`) to stderr and, when
# STAGE_LOG names a file (.ci/run sets it), appends the same line there for the
# summary at the end of the run. Exits with the command's status.
set -uo pipefail
if [ $# -lt 2 ]; then
  echo "usage: scripts/stage.sh NAME COMMAND [ARGS...]" >&2
  exit 2
fi
name=$1
shift
start=$(date +%s.%N)
"$@"
status=$?
end=$(date +%s.%N)
verdict=ok
[ "$status" -eq 0 ] || verdict="FAILED (exit $status)"
line=$(awk -v n="$name" -v a="$start" -v b="$end" -v v="$verdict" \
  'BEGIN { printf "stage %-10s %8.1f s  %s", n ":", b - a, v }')
echo "$line" >&2
if [ -n "${STAGE_LOG:-}" ]; then
  echo "$line" >>"$STAGE_LOG"
fi
exit "$status"
