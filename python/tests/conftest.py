"""Starts the real daemon on the simulator (``target/debug/brittlestar run``, or
``$BRITTLESTAR_BIN``) on port 0 with a copy of ``config/sim.toml`` that records into
the test's temporary directory."""

import os
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.dirname(HERE))  # the package, without installing it


def tree(root):
    """Every path under ``root`` (what a build may leave behind), caches aside."""
    out = set()
    for d, dirs, files in os.walk(root):
        dirs[:] = [x for x in dirs if x not in ("__pycache__", ".pytest_cache")]
        for name in dirs + files:
            out.add(os.path.relpath(os.path.join(d, name), root))
    return out


@pytest.fixture(scope="session")
def installed(tmp_path_factory):
    """``pip install ./python`` into a directory of its own (no dependencies, the
    venv has them; no build isolation, the venv has flit_core): that directory,
    for ``PYTHONPATH``. Fails when the install wrote anything into the checkout."""
    site = tmp_path_factory.mktemp("site")
    src = os.path.join(REPO, "python")
    before = tree(src)
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
         "--no-build-isolation", "--target", str(site), src],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, (
        f"pip install ./python failed (scripts/install-deps.sh python installs "
        f"flit-core in the venv):\n{r.stdout}{r.stderr}")
    left = sorted(tree(src) - before)
    assert not left, f"pip install ./python wrote into the checkout: {left}"
    assert (site / "brittlestar" / "client.py").exists()
    return site


class Daemon:
    def __init__(self, proc, url, recordings):
        self.proc = proc
        self.url = url
        self.recordings = recordings

    def terminate(self, timeout=30):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            self.proc.wait(timeout=timeout)
        return self.proc.returncode


def sim_config(tmp, extra=""):
    """``config/sim.toml`` made to record into ``tmp``, with ``extra`` TOML appended."""
    text = open(os.path.join(REPO, "config", "sim.toml")).read()
    edits = [
        ('include = "primitives.toml"',
         f'include = "{os.path.join(REPO, "config", "primitives.toml")}"'),
        ('dir = "../recordings"', f'dir = "{tmp / "recordings"}"'),
    ]
    for a, b in edits:
        assert a in text, f"config/sim.toml has no {a!r}"
        text = text.replace(a, b, 1)
    return text + extra


def spawn_daemon(tmp, cfg):
    """``brittlestar run --config cfg`` on port 0; returns the process and its URL."""
    binary = os.environ.get("BRITTLESTAR_BIN", os.path.join(REPO, "target", "debug", "brittlestar"))
    if not os.path.exists(binary):
        pytest.fail(f"{binary} is missing: build it first (cargo build)")
    proc = subprocess.Popen(
        [binary, "run", "--config", str(cfg), "--listen", "127.0.0.1:0"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=str(tmp),
    )
    first = proc.stdout.readline()
    m = re.search(r"(http://\S+)", first)
    assert m, f"no listen address in {first!r}"
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    return proc, m.group(1).rstrip("/")


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("daemon")
    cfg = tmp / "daemon.toml"
    cfg.write_text(sim_config(tmp))
    proc, url = spawn_daemon(tmp, cfg)
    d = Daemon(proc, url, tmp / "recordings")
    yield d
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def wait_until(pred, within, what):
    t0 = time.monotonic()
    last = None
    while time.monotonic() - t0 < within:
        last = pred()
        if last:
            return last
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")
