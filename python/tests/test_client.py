"""The client against a daemon of its own: a method for every route the daemon's
OpenAPI document lists (and the routes answer through them), the ``set_goal``
docstring's examples, and ``examples/first-run.ipynb`` (committed without
outputs) run cell by cell against the daemon."""

import inspect
import json
import os
import time

import pytest

from brittlestar import ApiError, Client
from conftest import REPO, wait_until


def ready(c):
    s = c.status()
    return s if s["link"]["state"] == "up" and s["pose"] and s["calibration"]["state"] == "ok" else None


def retried(call, within=10):
    """``call()``, again while it answers 404 (no camera frame yet)."""
    t0 = time.monotonic()
    while True:
        try:
            return call()
        except ApiError as e:
            if e.status != 404 or time.monotonic() - t0 > within:
                raise
            time.sleep(0.2)


def test_every_route_has_a_method_and_answers(daemon):
    c = Client(daemon.url)
    wait_until(lambda: ready(c), 30, "link up, calibrated, a pose")
    doc = c.openapi()
    served = {(m.upper(), p) for p, ops in doc["paths"].items() for m in ops
              if m in ("get", "put", "post", "delete", "patch")}
    assert len(served) >= 27, served
    missing = sorted(served - set(Client.ROUTES))
    assert not missing, f"routes without a Client method: {missing}"
    for route, name in Client.ROUTES.items():
        assert callable(getattr(c, name, None)), f"{route}: no Client.{name}"
        assert inspect.getdoc(getattr(c, name)), f"Client.{name} has no docstring"
    # The reads answer through their methods.
    assert c.healthz()["ok"] is True
    assert c.readyz()["ok"] is True
    assert "brittlestar" in c.metrics()
    assert c.primitives() and c.primitives()[0]["name"]
    assert c.planner()["kind"] in ("greedy", "learned")
    assert c.set_planner("greedy")["kind"] == "greedy"
    assert c.experiment()["waiting_for_ready"] is False
    assert c.set_experiment(True, experiment="py", trial="py-t0")["waiting_for_ready"] is True
    c.experiment_ready()
    c.set_experiment(False)
    assert isinstance(c.goals()["goals"], list)
    for no_trial_yet in (c.trial, c.cancel_trial):
        with pytest.raises(ApiError) as e:
            no_trial_yet()
        assert e.value.status == 404
    assert retried(c.tune_colors_frame_png)[:8] == b"\x89PNG\r\n\x1a\n"
    px = retried(lambda: c.tune_colors_pixel(5, 5))
    assert (px["x"], px["y"]) == (5, 5) and len(px["hsv"]) == 3
    assert retried(c.frame_jpeg)[:2] == b"\xff\xd8"
    assert "<html" in c.page().lower() and "<html" in c.fleet_page().lower()
    try:
        c.fleet_rigs()
    except ApiError as e:
        assert e.status == 404  # Zenoh off on this daemon
    placed = c.sim_reset(-0.1, 0.0, theta_deg=30.0, seed=3)
    assert placed["ok"] and abs(placed["x_m"] + 0.1) < 1e-6
    wait_until(lambda: (lambda s: s if s and abs(s["pose"]["x_m"] + 0.1) < 0.02 else None)(ready(c)),
               30, "the robot seen where the reset put it")


def test_the_set_goal_docstring_examples_work(daemon):
    c = Client(daemon.url)
    s = wait_until(lambda: ready(c), 30, "a pose")
    x, y = s["pose"]["x_m"] + 0.05, s["pose"]["y_m"]
    # As the docstring shows them (a point; a point with its own tolerance).
    a = c.set_goal(x, y)
    assert a["goal_id"]
    b = c.set_goal(x, y, tolerance_m=0.05, tag="wide")
    assert b["goal_id"] > a["goal_id"]
    assert c.goal()["active"]["id"] == b["goal_id"]
    c.clear_goal()
    wait_until(lambda: c.status()["state"] in ("idle", "reached"), 20, "the goal cleared")
    with pytest.raises(ApiError) as e:
        c.set_goal(x, y, tolerance_m=0.001)  # tighter than the planner's: 422
    assert e.value.status == 422


def test_the_notebook_has_no_outputs_and_runs(daemon):
    path = os.path.join(REPO, "examples", "first-run.ipynb")
    assert os.path.getsize(path) < 20_000, "keep the example notebook small"
    nb = json.load(open(path))
    assert nb["nbformat"] == 4
    code = [cell for cell in nb["cells"] if cell["cell_type"] == "code"]
    assert code
    for cell in code:
        assert cell["outputs"] == [] and cell["execution_count"] is None, \
            "commit the notebook without outputs"
    os.environ["BRITTLESTAR_URL"] = daemon.url
    os.environ["BRITTLESTAR_RECORDINGS"] = str(daemon.recordings)
    os.environ.setdefault("MPLBACKEND", "Agg")
    scope = {}
    try:
        for i, cell in enumerate(code):
            exec(compile("".join(cell["source"]), f"first-run.ipynb cell {i}", "exec"), scope)
    finally:
        del os.environ["BRITTLESTAR_URL"], os.environ["BRITTLESTAR_RECORDINGS"]
    run = scope["run"]
    assert len(run.poses) >= 3
    assert len(run.goals) >= 1
    assert list(run.smas.columns[:8]) == ["t_s", "seq", "mask", "lease_ms", "applied",
                                          "refused", "result", "n_on"]
    assert (run.smas["n_on"] > 0).any(), "the goal's primitives switched SMAs on"
