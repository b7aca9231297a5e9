#!/usr/bin/env bash
# Runs two stages of `make test` at once, through scripts/stage.sh:
#   scripts/side-by-side.sh BG_NAME 'BG_COMMAND' FG_NAME FG_COMMAND [ARGS...]
# The background stage's output goes to a file and is printed when both have ended,
# so the two do not interleave. Why: on 2 cores a clean `cargo clippy` leaves a core
# idle for minutes while single crates (opencv's bindings) compile, and the firmware
# build (its own toolchain and target dir) fills it. Exits non-zero if either fails;
# a failing foreground stage stops the background one.
set -uo pipefail
if [ $# -lt 4 ]; then
  echo "usage: scripts/side-by-side.sh BG_NAME 'BG_COMMAND' FG_NAME FG_COMMAND [ARGS...]" >&2
  exit 2
fi
here=$(dirname "$0")
bg_name=$1 bg_cmd=$2 fg_name=$3
shift 3
log=$(mktemp)
setsid "$here/stage.sh" "$bg_name" bash -c "$bg_cmd" >"$log" 2>&1 &
bg=$!
stop_bg() { kill -- -"$bg" 2>/dev/null; }
trap 'stop_bg; rm -f "$log"' EXIT
"$here/stage.sh" "$fg_name" "$@"
fg_status=$?
if [ "$fg_status" -ne 0 ]; then
  stop_bg
fi
wait "$bg"
bg_status=$?
echo "---- output of stage $bg_name (ran beside $fg_name) ----" >&2
cat "$log" >&2
echo "---- end of stage $bg_name ----" >&2
[ "$fg_status" -eq 0 ] || exit "$fg_status"
exit "$bg_status"
