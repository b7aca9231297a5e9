#!/usr/bin/env bash
# Schemathesis against the real daemon on the simulator, with a bearer token on:
# coverage, fuzzing and stateful phases with every check (`--checks all`),
# bounded to about a minute. Usage:
#   scripts/schemathesis.sh [BRITTLESTAR_BINARY]   (default target/debug/brittlestar)
# Env: ST_MAX_EXAMPLES (default 25), ST_MAX_TIME (default 60 s), ST_SEED (default 1).
# The pinned schemathesis lives in its own venv under ~/.cache/brittlestar; the
# daemon listens on port 0 and the script reads the bound address from its stdout.
# Exits with schemathesis' status (non-zero on any failure).
set -euo pipefail
cd "$(dirname "$0")/.."
VERSION=4.32.5
VENV="${HOME}/.cache/brittlestar/schemathesis-venv"
BIN="${1:-target/debug/brittlestar}"
if ! "$VENV/bin/schemathesis" --version 2>/dev/null | grep -q " $VERSION\$"; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q "schemathesis==$VERSION"
fi
[ -x "$BIN" ] || cargo build --workspace --bin brittlestar

tmp=$(mktemp -d /tmp/bs-schemathesis.XXXXXX)
daemon=
cleanup() {
  if [ -n "$daemon" ]; then kill -TERM "$daemon" 2>/dev/null || true; wait "$daemon" 2>/dev/null || true; fi
  rm -rf "$tmp"
}
trap cleanup EXIT
# config/sim.toml with a 640x480 camera and its files in $tmp.
cp config/primitives.toml "$tmp/"
sed -e "s|^dir = \"../recordings\"|dir = \"$tmp/recordings\"|" \
    -e "s|^learned_state_file = .*|learned_state_file = \"$tmp/learned.json\"|" \
    -e '/^\[camera\]/,/^\[/ { s|^width_px = 1280|width_px = 640|; s|^height_px = 720|height_px = 480|; s|^fx_px = 1000.0|fx_px = 500.0|; s|^fy_px = 1000.0|fy_px = 500.0| }' \
    config/sim.toml > "$tmp/sim.toml"
TOKEN=schemathesis-token
BRITTLESTAR_TOKEN=$TOKEN "$BIN" run --config "$tmp/sim.toml" --listen 127.0.0.1:0 \
  > "$tmp/stdout" 2> "$tmp/daemon.log" &
daemon=$!
addr=
for _ in $(seq 1 600); do
  addr=$(sed -n 's|^brittlestar listening on http://||p' "$tmp/stdout" | head -1)
  [ -n "$addr" ] && break
  kill -0 "$daemon" 2>/dev/null || { cat "$tmp/daemon.log" >&2; exit 2; }
  sleep 0.1
done
[ -n "$addr" ] || { echo "schemathesis.sh: the daemon did not listen" >&2; exit 2; }
# Until the robot is up (a 409 "not ready" would only hide the real answers).
for _ in $(seq 1 300); do
  curl -sf "http://$addr/readyz" >/dev/null && break
  sleep 0.2
done
status=0
"$VENV/bin/schemathesis" --config-file scripts/schemathesis.toml run "http://$addr/openapi.json" \
  --checks all \
  --phases coverage,fuzzing,stateful \
  --max-examples "${ST_MAX_EXAMPLES:-25}" \
  --max-time "${ST_MAX_TIME:-60}" \
  --seed "${ST_SEED:-1}" \
  --request-timeout 5 \
  --header "Authorization: Bearer $TOKEN" \
  --no-color \
  || status=$?
kill -0 "$daemon" 2>/dev/null || { echo "schemathesis.sh: the daemon died" >&2; tail -20 "$tmp/daemon.log" >&2; status=1; }
exit $status
