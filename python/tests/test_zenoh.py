"""Two daemons on the simulator as rigs on Zenoh (loopback endpoints, multicast
scouting off, ports chosen free), and a subscriber written with Eclipse Zenoh's
own Python binding (``eclipse-zenoh``, the same Zenoh as the daemon's crate):
it sees both rigs' poses on ``brittlestar/*/pose`` and their status query."""

import json
import os
import signal
import socket
import subprocess
import time

import pytest
import zenoh

from conftest import REPO, sim_config, spawn_daemon


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_rig(tmp, name, listen, connect):
    extra = (
        "\n[zenoh]\nenabled = true\n"
        f'rig = "{name}"\n'
        f'listen = ["tcp/127.0.0.1:{listen}"]\n'
        f"connect = {json.dumps([f'tcp/127.0.0.1:{p}' for p in connect])}\n"
        "multicast_scouting = false\n"
        'token = "python-test"\n'
    )
    cfg = tmp / f"{name}.toml"
    cfg.write_text(sim_config(tmp / name, extra))
    proc, _url = spawn_daemon(tmp, cfg)
    return proc


def require_zenoh_build():
    """Skips when the daemon binary was built without the `zenoh` cargo feature
    (it says so and exits at once), unless BRITTLESTAR_REQUIRE_ZENOH is set, as
    `make python-test` sets it: there a missing feature is a failure, not a skip."""
    binary = os.environ.get("BRITTLESTAR_BIN", os.path.join(REPO, "target", "debug", "brittlestar"))
    probe = subprocess.run([binary, "fleet", "--no-scouting", "--wait-ms", "0"],
                           capture_output=True, text=True, timeout=30)
    if "without the `zenoh` cargo feature" in probe.stderr:
        if os.environ.get("BRITTLESTAR_REQUIRE_ZENOH"):
            pytest.fail("BRITTLESTAR_REQUIRE_ZENOH is set but the daemon was built without "
                        "the `zenoh` cargo feature (a default feature: was it built with "
                        "--no-default-features?)")
        pytest.skip("the daemon was built without the `zenoh` cargo feature")


@pytest.fixture(scope="module")
def two_rigs(tmp_path_factory):
    require_zenoh_build()
    tmp = tmp_path_factory.mktemp("zenoh")
    pa, pb = free_port(), free_port()
    procs = [start_rig(tmp, "py-a", pa, [])]
    procs.append(start_rig(tmp, "py-b", pb, [pa]))
    yield pa, pb
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def session(ports):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{p}" for p in ports]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def test_a_python_subscriber_sees_both_rigs_poses(two_rigs):
    pa, pb = two_rigs
    with session([pa, pb]) as s:
        sub = s.declare_subscriber("brittlestar/*/pose")
        poses = {}
        deadline = time.monotonic() + 45
        while len(poses) < 2 and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.02)
                continue
            doc = json.loads(sample.payload.to_bytes())
            assert str(sample.key_expr) == f"brittlestar/{doc['rig']}/pose"
            assert doc["frame_id"] == "world" and isinstance(doc["stamp_ns"], int)
            assert all(isinstance(doc[k], float) for k in ("x_m", "y_m", "theta_deg"))
            poses[doc["rig"]] = doc
        assert sorted(poses) == ["py-a", "py-b"], f"poses from {sorted(poses)}"

        replies = list(s.get("brittlestar/py-a/status", timeout=5.0))
        docs = [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
        assert docs and docs[0]["tank"]["max_m"], replies
