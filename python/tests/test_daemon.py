"""The Python client against the real daemon on the simulator, then the run it
recorded: every channel decoded with the ``mcap`` reader (JSON and protobuf), each
JSON channel validated against its JSON schema and each Foxglove channel against
Foxglove's own published protobuf schema (``foxglove-schemas-protobuf``), and
``read_run``'s DataFrames."""

import importlib
import json
import os
import subprocess
import sys

import jsonschema
import pytest
from google.protobuf.json_format import MessageToDict

from brittlestar import ApiError, Client, iter_decoded, read_run
from conftest import wait_until


def test_client_status_goal_events_stop_resume(daemon):
    c = Client(daemon.url)
    s = wait_until(lambda: (lambda s: s if s["link"]["state"] == "up" and s["pose"] else None)(c.status()),
                   30, "link up and a pose")
    assert s["state"] in ("idle", "reached", "seeking")
    with pytest.raises(ApiError) as e:
        c.set_goal(5.0, 5.0)  # outside the tank
    assert 400 <= e.value.status < 500 and e.value.error
    c.set_goal(0.15, 0.05)
    assert c.goal() is not None
    # The event stream pushes status documents; one shows the goal.
    seen = None
    for doc in c.events(timeout=20):
        if doc.get("goal"):
            seen = doc
            break
    assert seen is not None
    wait_until(lambda: c.status().get("primitives_run", 0) >= 2, 45, "two primitives")
    c.stop()
    # The latch is set when /stop answers; on_mask is what the robot acknowledged,
    # so it reaches 0 when the all-off's ack is in (well within a second).
    wait_until(lambda: (lambda s: s if s["safety"]["estop"] and s["safety"]["on_mask"] == 0 else None)(c.status()),
               10, "e-stop with every SMA off")
    c.resume()
    wait_until(lambda: not c.status()["safety"]["estop"], 10, "e-stop released")


def foxglove_class(schema_name):
    """Foxglove's published message class for ``foxglove.X``."""
    short = schema_name.split(".", 1)[1]
    mod = importlib.import_module(f"foxglove_schemas_protobuf.{short}_pb2")
    return getattr(mod, short)


def test_every_channel_decodes_and_validates(daemon):
    assert daemon.terminate() == 0
    runs = [p for p in daemon.recordings.iterdir() if p.is_dir()]
    assert runs, "no run recorded"
    # The goal's run (the e-stop ends it; a resume may start another, short one).
    run = max(runs, key=lambda p: (p / "run.mcap").stat().st_size)
    counts = {}
    validators = {}
    for topic, schema, message, decoded in iter_decoded(run):
        counts[topic] = counts.get(topic, 0) + 1
        if schema.encoding == "jsonschema":
            v = validators.get(schema.id)
            if v is None:
                s = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(s)
                v = validators[schema.id] = jsonschema.Draft202012Validator(s)
            v.validate(decoded)
        else:
            assert schema.encoding == "protobuf" and schema.name.startswith("foxglove."), schema.name
            official = foxglove_class(schema.name)()
            official.ParseFromString(message.data)
            assert MessageToDict(official) == MessageToDict(decoded), topic
            assert decoded.DESCRIPTOR.full_name == schema.name
    print("messages per channel:", counts)
    for topic in ["/run", "/robot/pose", "/goal", "/primitives", "/primitives/start",
                  "/link/masks", "/vision/frame",
                  "/camera/image", "/camera/calibration", "/camera/annotations", "/tf",
                  "/robot/pose_in_frame", "/scene", "/robot/limbs", "/robot/smas"]:
        assert counts.get(topic, 0) >= 1, f"{topic} missing: {counts}"
    # One constant frame id on the images, in the configured format.
    frames = {d.frame_id for t, _, _, d in iter_decoded(run) if t == "/camera/image"}
    formats = {d.format for t, _, _, d in iter_decoded(run) if t == "/camera/image"}
    assert frames == {"camera"} and len(formats) == 1 and formats <= {"png", "jpeg"}

    r = read_run(run)
    assert len(r.poses) >= 5 and r.poses["x_m"].notna().all()
    assert len(r.primitives) >= 1
    assert {"name", "measured_norm_m", "predicted_norm_m"} <= set(r.primitives.columns)
    assert "start" in set(r.events["kind"]) and "end" in set(r.events["kind"])
    # The goal and the SMA states as tables.
    assert len(r.goals) >= 1
    assert abs(r.goals["x_m"].iloc[0] - 0.15) < 1e-9 and abs(r.goals["y_m"].iloc[0] - 0.05) < 1e-9
    assert len(r.smas) >= 2 and (r.smas["n_on"] > 0).any()
    for _, row in r.smas.iterrows():
        bits = [i for i in range(20) if row[f"sma{i}"]]
        assert sum(1 << i for i in bits) == row["mask"] and len(bits) == row["n_on"]


def test_fig4b_example_draws_a_box_plot_with_the_installed_package(daemon, installed, tmp_path):
    runs = [p for p in daemon.recordings.iterdir() if p.is_dir()]
    run = max(runs, key=lambda p: (p / "run.mcap").stat().st_size)
    out = tmp_path / "fig4b.png"
    here = os.path.dirname(os.path.abspath(__file__))
    example = os.path.join(os.path.dirname(os.path.dirname(here)), "examples", "fig4b.py")
    # Run as a user would, outside the checkout, with only the installed package on
    # the path; then say which package the example imported.
    code = (
        "import runpy, sys\n"
        f"sys.argv = [{example!r}, {str(run)!r}, '--out', {str(out)!r}]\n"
        f"runpy.run_path({example!r}, run_name='__main__')\n"
        "print(sys.modules['brittlestar'].__file__)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(installed), "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, "-c", code], cwd=str(tmp_path), env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    imported = r.stdout.strip().splitlines()[-1]
    assert imported.startswith(str(installed)), f"fig4b.py imported {imported}"
    assert out.stat().st_size > 1000
