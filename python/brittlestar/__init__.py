"""brittlestar from Python: a client for the daemon's HTTP API and the
``/events`` stream, and ``read_run`` for its ``run.mcap`` recordings.

    from brittlestar import Client, read_run
    c = Client("http://127.0.0.1:8080")
    c.set_goal(0.2, 0.1)
    run = read_run("recordings/run-...")
    run.poses.plot(x="x_m", y="y_m")
"""

from .client import Client, ApiError
from .recording import Run, read_run, iter_decoded

__all__ = ["Client", "ApiError", "Run", "read_run", "iter_decoded"]
