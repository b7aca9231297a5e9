"""A lab's first hour, scripted (issue 31), with only what the docs name: start the
daemon on the simulator (``brittlestar run``), reach a goal with the Python client,
open the run with ``read_run`` and with Foxglove's own published schema classes
(the camera image, the pose and the SMA states all decoded), replay it with
``brittlestar replay`` and get every pose back bit for bit (PNG frames, as
docs/recording.md says for an exact replay), then run a 3-trial experiment file
twice from a fresh learned state and get the same trials, starts, planner and
outcomes in ``results.csv`` (the measured times and errors of a real-time daemon
move by hundredths; see the bounds at the end)."""

import csv
import importlib
import io
import json
import os
import subprocess

from PIL import Image

from brittlestar import Client, iter_decoded, read_run
from conftest import REPO, sim_config, spawn_daemon, wait_until

BIN = os.environ.get("BRITTLESTAR_BIN", os.path.join(REPO, "target", "debug", "brittlestar"))

EXPERIMENT = """
name = "first-hour"
description = "Three short stationary goals from seeded starts."
seed = 11
learned_state = "fresh"

[[trial]]
kind = "stationary"
distance_m = 0.08
bearing_deg = 0.0
start_m = [-0.1, 0.0]
repeats = 3
timeout_s = 120
"""


def official(schema_name):
    """Foxglove's published message class for ``foxglove.X``."""
    short = schema_name.split(".", 1)[1]
    return getattr(importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2"), short)


def png_config(tmp):
    text = sim_config(tmp)
    assert 'image_format = "jpeg"' in text
    return text.replace('image_format = "jpeg"', 'image_format = "png"', 1)


def test_a_labs_first_hour(tmp_path):
    cfg = tmp_path / "lab.toml"
    cfg.write_text(png_config(tmp_path))

    # 1. The daemon on the simulator, and a goal reached through the client.
    proc, url = spawn_daemon(tmp_path, cfg)
    try:
        c = Client(url)
        s = wait_until(lambda: (lambda s: s if s["link"]["state"] == "up" and s["pose"] else None)(c.status()),
                       30, "link up and a pose")
        x0, y0 = s["pose"]["x_m"], s["pose"]["y_m"]
        goal = (round(x0 + 0.08, 3), round(y0, 3))
        c.set_goal(*goal, tag="first-goal")
        wait_until(lambda: any(g.get("tag") == "first-goal" and g.get("outcome") == "reached"
                               for g in c.goals().get("goals", [])), 120, "the goal reached")
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0

    runs = sorted(p for p in (tmp_path / "recordings").iterdir() if p.is_dir())
    run = max(runs, key=lambda p: (p / "run.mcap").stat().st_size)

    # 2. pandas tables.
    r = read_run(run)
    assert len(r.poses) >= 5 and r.poses["x_m"].notna().all()
    assert len(r.primitives) >= 1 and r.primitives["measured_norm_m"].notna().any()
    assert abs(r.goals["x_m"].iloc[-1] - goal[0]) < 1e-9
    assert (r.smas["n_on"] > 0).any() and (r.smas["n_on"].iloc[-1] == 0)

    # 3. Foxglove's own classes: the camera, the pose and the SMA states.
    seen = {}
    for topic, schema, message, decoded in iter_decoded(run):
        if schema.encoding == "protobuf":
            m = official(schema.name)()
            m.ParseFromString(message.data)
            seen.setdefault(topic, []).append(m)
        elif topic == "/robot/smas":
            seen.setdefault(topic, []).append(decoded)
    img = seen["/camera/image"][0]
    assert img.format == "png"
    with Image.open(io.BytesIO(img.data)) as im:
        assert im.size[0] > 0 and im.size[1] > 0
    pose = seen["/robot/pose_in_frame"][-1]
    assert abs(pose.pose.position.x - r.poses["x_m"].iloc[-1]) < 0.05
    limbs = seen["/robot/limbs"]
    assert any(e.spheres for u in limbs for e in u.entities), "springs drawn on /robot/limbs"
    smas = seen["/robot/smas"]
    assert any(d["on_count"] > 0 for d in smas) and smas[-1]["on_count"] == 0
    assert all(sum(d[f"sma_{i}"] << i for i in range(20)) == d["mask"] for d in smas)

    # 4. Replay: the same poses, bit for bit.
    out = subprocess.run([BIN, "replay", str(run)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert summary["poses_compared"] >= 5, summary
    assert summary["poses_identical"] == summary["poses_compared"], summary
    assert summary["max_pose_change_mm"] == 0.0, summary

    # 5. The same experiment twice from a fresh state: the same results.
    xfile = tmp_path / "first-hour.toml"
    xfile.write_text(EXPERIMENT)
    chk = subprocess.run([BIN, "experiment", "--validate", str(xfile), "--config", str(cfg)],
                         capture_output=True, text=True, timeout=60)
    assert chk.returncode == 0 and "runs 3" in chk.stdout, chk.stdout + chk.stderr
    tables = []
    for k in (1, 2):
        d = tmp_path / f"x{k}"
        res = subprocess.run([BIN, "experiment", str(xfile), "--config", str(cfg), "--out", str(d)],
                             capture_output=True, text=True, timeout=900, cwd=str(tmp_path))
        assert res.returncode == 0, res.stderr[-3000:]
        with open(d / "results.csv") as f:
            tables.append(list(csv.DictReader(f)))
    a, b = tables
    assert len(a) == 3 and len(b) == 3, (a, b)
    # What the file and its seeds fix is the same, column for column: the trials,
    # their seeded starts and headings, the goals, the planner that ran them, the
    # learned start they stated, and the outcome. The daemon on the simulator runs
    # in real time, so what was measured (times, errors, path efficiency) moves
    # with the scheduling of its loop by a few hundredths of a second and
    # millimetres (docs/experiments.md, "Reproducible runs"), within the bounds
    # below.
    fixed = ["trial", "repeat", "kind", "planner", "tag", "outcome", "success",
             "seed", "start_theta_deg", "learned_state"]
    for x, y in zip(a, b):
        assert {k: x[k] for k in fixed} == {k: y[k] for k in fixed}, (x, y)
        assert x["outcome"] == "reached" and x["learned_state"] == "fresh", x
        for k in ("start_x_m", "start_y_m", "goal_x_m", "goal_y_m"):
            assert abs(float(x[k]) - float(y[k])) < 2e-3, (k, x, y)
        assert abs(int(x["primitives"]) - int(y["primitives"])) <= 1, (x, y)
        assert abs(float(x["time_s"]) - float(y["time_s"])) < 3.0, (x, y)
        assert float(x["final_error_m"]) <= 0.03 and float(y["final_error_m"]) <= 0.03, (x, y)
