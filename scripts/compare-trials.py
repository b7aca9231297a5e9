#!/usr/bin/env python3
"""Re-measure primitive libraries side by side on one running daemon.

Each library is played through `POST /trial` (the daemon's own loader, safety
validation, executor and supervisor; measured by its camera), several trials of
back-to-back iterations each, and the mean speed along the planner's model is
printed per library. On a simulated daemon every trial starts at the tank's
centre (`POST /sim/reset`), at headings 0, 90, 180, 270 degrees; on a rig the
operator places the robot (the script waits for Enter).

A search's own "best" is the maximum of noisy evaluations and so optimistic; this
gives every candidate the same fresh measurement (docs/learning.md).

    scripts/compare-trials.py --url http://127.0.0.1:8080 \\
        config/primitives.toml config/primitives-learned.toml rig-gait.toml

Standard library only. Exit 2 when the daemon refuses a library or a trial ends
other than `completed`.
"""

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.request


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", required=True, help="the daemon, http://HOST:PORT")
    ap.add_argument("--token", default=os.environ.get("BRITTLESTAR_TOKEN"),
                    help="bearer token (default: $BRITTLESTAR_TOKEN)")
    ap.add_argument("--primitive", default="lead0", help="which primitive to play")
    ap.add_argument("--trials", type=int, default=4, help="trials per library")
    ap.add_argument("--iterations", type=int, default=5, help="iterations per trial (1-5)")
    ap.add_argument("libraries", nargs="+", help="primitive library TOML files")
    a = ap.parse_args()

    def call(method, path, body=None):
        data = json.dumps(body).encode() if body is not None else None
        headers = {"content-type": "application/json"}
        if a.token:
            headers["authorization"] = f"Bearer {a.token}"
        req = urllib.request.Request(a.url.rstrip("/") + path, data=data, method=method,
                                     headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=30) as r:
                return r.status, json.loads(r.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    for _ in range(600):
        st, s = call("GET", "/status")
        if st == 200 and s.get("pose") and s["link"]["state"] == "up":
            break
        time.sleep(0.2)
    else:
        print(f"{a.url}: no pose or link after 120 s", file=sys.stderr)
        return 2
    simulated = call("POST", "/sim/reset", {"x_m": 0.0, "y_m": 0.0, "theta_deg": 0.0})[0] == 200

    rows = []
    for path in a.libraries:
        with open(path) as f:
            text = f.read()
        speeds, dirs = [], []
        for k in range(a.trials):
            if simulated:
                st, r = call("POST", "/sim/reset", {"x_m": 0.0, "y_m": 0.0, "theta_deg": 90.0 * k})
                if st != 200:
                    print(f"POST /sim/reset: {st} {r}", file=sys.stderr)
                    return 2
                time.sleep(1.0)
            else:
                input(f"{path}, trial {k + 1}: place the robot, then press Enter ")
            body = {"library": text, "primitives": [a.primitive], "iterations": a.iterations}
            st, r = call("POST", "/trial", body)
            if st != 202:
                print(f"{path}: POST /trial refused: {st} {r.get('error') if r else r}",
                      file=sys.stderr)
                return 2
            while True:
                time.sleep(0.5)
                _, v = call("GET", "/trial")
                if v["state"] != "running":
                    break
            if v["state"] != "completed":
                print(f"{path}: the trial ended {v['state']}: {v.get('reason')}", file=sys.stderr)
                return 2
            p = v["primitives"][0]
            speeds.append(p["speed_cm_s"])
            dirs.append(abs(p["direction_error_deg"]))
            print(f"{path} trial {k + 1}: {p['speed_cm_s']:.3f} cm/s, {p['mean_cm']:.2f} cm, "
                  f"direction {p['direction_error_deg']:+.1f} deg", flush=True)
        rows.append((path, sum(speeds) / len(speeds), min(speeds), max(speeds),
                     sum(dirs) / len(dirs)))
    print()
    base = rows[0][1]
    for path, mean, lo, hi, d in rows:
        print(f"{path:<44} {mean:.3f} cm/s ({lo:.3f}-{hi:.3f}), {mean / base:.2f}x the first, "
              f"|direction| {d:.1f} deg, {a.trials} trials x {a.iterations}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
