#!/bin/bash
# The daemon's resources alone (issue 15, "Resources"; docs/soak.md): the simulator
# as its own process (640x480 @ 30 fps from the config), random goals for SECONDS,
# then the daemon's CPU (% of one core, from /proc/PID/stat utime+stime), RSS
# (VmRSS with RssAnon / RssFile, and PSS / private from smaps_rollup) and its own
# frame-to-mask latency quantiles (GET /metrics).
#
# usage: scripts/measure-resources.sh BIN [CONFIG_DIR|-] [SECONDS] [PORT]
#   BIN         a release `brittlestar` (cargo build --release --bin brittlestar)
#   CONFIG_DIR  a directory with soak.toml + primitives.toml (e.g. one that
#               `brittlestar soak --keep` left behind); `-` or none: made from
#               config/sim.toml (run from the repository root) the way the soak
#               makes its own (640x480, frame stream, files in the temp directory)
# Env: MEASURE_DIR (default /tmp/bs-measure-$PORT), MEASURE_ENV (extra env for the
# daemon only, e.g. "MALLOC_ARENA_MAX=2").
set -u
BIN=$1 SRC=${2:--} SECS=${3:-120} PORT=${4:-18181}
d=${MEASURE_DIR:-/tmp/bs-measure-$PORT}
rm -rf "$d"; mkdir -p "$d/recordings"
if [ "$SRC" = "-" ]; then
  cp config/primitives.toml "$d/"
  python3 - config/sim.toml "$d" > "$d/m.toml" <<'PY'
import sys
src, d = sys.argv[1], sys.argv[2]
section = ""
for line in open(src).read().splitlines():
    t = line.strip()
    if t.startswith("["):
        section = t
    key = t.split("=")[0].strip()
    repl = {
        ("[link]", "port"): f'port = "{d}/robot.tty"',
        ("[vision.capture]", "source"): f'source = {{ kind = "frame_stream", path = "{d}/sim-camera.sock" }}',
        ("[primitives]", "include"): f'include = "{d}/primitives.toml"',
        ("[recorder]", "dir"): f'dir = "{d}/recordings"',
        ("[recorder]", "max_total_mib"): "max_total_mib = 256",
        ("[planner]", "learned_state_file"): f'learned_state_file = "{d}/learned-primitives.json"',
        ("[camera]", "width_px"): "width_px = 640",
        ("[camera]", "height_px"): "height_px = 480",
        ("[camera]", "fx_px"): "fx_px = 500.0",
        ("[camera]", "fy_px"): "fy_px = 666.6666666666666",
    }.get((section, key))
    print(repl if repl is not None else line)
PY
else
  cp "$SRC/primitives.toml" "$d/"
  sed -e "s#$SRC/camera.sock#$d/sim-camera.sock#; s#$SRC#$d#g" "$SRC/soak.toml" > "$d/m.toml"
fi
grep -n "frame_stream\|robot.tty\|^fps\|width_px = \|height_px = " "$d/m.toml" | head
echo "load average at start: $(cut -d' ' -f1-3 /proc/loadavg)"
"$BIN" sim --config "$d/m.toml" --link "$d/robot.tty" --frames "$d/sim-camera.sock" > "$d/sim.log" 2>&1 &
SIM=$!
sleep 3
env ${MEASURE_ENV:-} "$BIN" run --listen 127.0.0.1:$PORT --config "$d/m.toml" > "$d/daemon.log" 2>&1 &
DAE=$!
URL=http://127.0.0.1:$PORT
for _ in $(seq 60); do curl -sf $URL/status | grep -q '"state":"up"' && break; sleep 1; done
sleep 5
cpu() { awk '{print $14+$15}' /proc/$1/stat; }
t0=$(date +%s.%N); c0=$(cpu $DAE); s0=$(cpu $SIM)
end=$(( $(date +%s) + SECS )); n=0
while [ "$(date +%s)" -lt $end ]; do
  st=$(curl -sf $URL/status)
  # A new goal whenever none is being sought (idle, or the last one reached or
  # ended: a reached goal stays in /status until the next one).
  if echo "$st" | grep -qE '"state":"(idle|reached)"'; then
    x=$(python3 -c "import random;print(round(random.uniform(-0.3,0.3),3))")
    y=$(python3 -c "import random;print(round(random.uniform(-0.15,0.15),3))")
    curl -sf -X PUT $URL/goal -H 'content-type: application/json' -d "{\"x_m\":$x,\"y_m\":$y}" >/dev/null && n=$((n+1))
  fi
  grep -E "^(VmRSS|RssAnon|RssFile)" /proc/$DAE/status | tr -s ' ' | tr '\n' ' ' >> "$d/rss.log"; echo >> "$d/rss.log"
  sleep 2
done
t1=$(date +%s.%N); c1=$(cpu $DAE); s1=$(cpu $SIM)
tck=$(getconf CLK_TCK)
echo "goals set: $n"
echo "load average at end: $(cut -d' ' -f1-3 /proc/loadavg)"
python3 -c "print('daemon CPU %.1f %% of a core, sim CPU %.1f %%' % ((($c1-$c0)/$tck)/($t1-$t0)*100, (($s1-$s0)/$tck)/($t1-$t0)*100))"
grep -E "^(VmRSS|RssAnon|RssFile|RssShmem|VmHWM|Threads)" /proc/$DAE/status
grep -E "^(Rss|Pss|Private_Clean|Private_Dirty|Shared_Clean)" /proc/$DAE/smaps_rollup
for t in /proc/$DAE/task/*; do echo "thread $(cat $t/comm) cpu_ticks $(awk '{print $14+$15}' $t/stat)"; done | sort -k4 -n -r | head -12
cp /proc/$DAE/smaps "$d/smaps.txt" 2>/dev/null
curl -sf $URL/metrics | grep -E "_quantile_seconds\{|frame_to_mask_latency_seconds_(count|bucket)|camera_frames_total|masks_sent_total|primitives_run_total"
echo "first/last rss samples:"; head -1 "$d/rss.log"; tail -1 "$d/rss.log"
kill -TERM $DAE; wait $DAE; echo "daemon exit $?"; kill $SIM; wait $SIM 2>/dev/null
