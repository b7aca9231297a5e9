"""The daemon's HTTP API (docs/web.md, the daemon's own ``GET /openapi.json``): one
method per route, and the ``/events`` server-sent-event stream of status documents.

``Client.ROUTES`` maps every ``(METHOD, path)`` the daemon serves to the method that
calls it (python/tests checks it against the served OpenAPI document)."""

from __future__ import annotations

import json
from typing import Iterable, Iterator, Optional
from urllib.parse import quote

import requests


class ApiError(RuntimeError):
    """A 4xx/5xx reply; ``status`` and the body's ``error`` text."""

    def __init__(self, status: int, error: str):
        super().__init__(f"HTTP {status}: {error}")
        self.status = status
        self.error = error


class Client:
    """A client of one daemon at ``url`` (e.g. ``http://127.0.0.1:8080``); ``token``
    is the ``[http] token`` when the daemon requires one.

        c = Client("http://127.0.0.1:8080")
        c.set_goal(0.2, 0.1, tag="trial-1")             # PUT /goal
        c.set_goal(0.2, 0.1, tolerance_m=0.05)          # a one-waypoint PUT /mission
        c.set_mission([{"x_m": 0.1, "y_m": 0.0, "dwell_s": 1.0}, {"x_m": 0.2, "y_m": 0.1}])
        for doc in c.events():                          # GET /events
            print(doc["state"])
    """

    #: Every route of the daemon, ``(method, path) -> Client method name``.
    ROUTES = {
        ("GET", "/status"): "status",
        ("GET", "/goal"): "goal",
        ("PUT", "/goal"): "set_goal",
        ("DELETE", "/goal"): "clear_goal",
        ("GET", "/goals"): "goals",
        ("PUT", "/mission"): "set_mission",
        ("DELETE", "/mission"): "clear_mission",
        ("POST", "/stop"): "stop",
        ("POST", "/resume"): "resume",
        ("GET", "/primitives"): "primitives",
        ("POST", "/primitives/{name}/run"): "run_primitive",
        ("POST", "/calibrate"): "calibrate",
        ("GET", "/frame.jpg"): "frame_jpeg",
        ("GET", "/metrics"): "metrics",
        ("GET", "/healthz"): "healthz",
        ("GET", "/readyz"): "readyz",
        ("GET", "/openapi.json"): "openapi",
        ("GET", "/events"): "events",
        ("GET", "/planner"): "planner",
        ("PUT", "/planner"): "set_planner",
        ("GET", "/experiment"): "experiment",
        ("PUT", "/experiment"): "set_experiment",
        ("POST", "/experiment/ready"): "experiment_ready",
        ("POST", "/sim/reset"): "sim_reset",
        ("POST", "/trial"): "start_trial",
        ("GET", "/trial"): "trial",
        ("DELETE", "/trial"): "cancel_trial",
        ("GET", "/fleet/rigs"): "fleet_rigs",
        ("PUT", "/fleet/rigs/{rig}/goal"): "set_rig_goal",
        ("POST", "/tune-colors"): "tune_colors",
        ("GET", "/tune-colors/pixel"): "tune_colors_pixel",
        ("GET", "/tune-colors/frame.png"): "tune_colors_frame_png",
        ("GET", "/"): "page",
        ("GET", "/fleet"): "fleet_page",
        ("GET", "/assets/{file}"): "asset",
    }

    def __init__(self, url: str, token: Optional[str] = None, timeout: float = 10.0):
        self.url = url.rstrip("/")
        self.timeout = timeout
        self.session = requests.Session()
        if token:
            self.session.headers["Authorization"] = f"Bearer {token}"

    def _request(self, method: str, path: str, body=None, params=None) -> requests.Response:
        r = self.session.request(method, self.url + path, json=body, params=params,
                                 timeout=self.timeout)
        if r.status_code >= 400:
            try:
                err = r.json().get("error", r.text)
            except ValueError:
                err = r.text
            raise ApiError(r.status_code, err)
        return r

    def _call(self, method: str, path: str, body=None, params=None):
        r = self._request(method, path, body, params)
        return r.json() if r.content else None

    # --- state -----------------------------------------------------------------

    def status(self) -> dict:
        """``GET /status``: the daemon's whole state document."""
        return self._call("GET", "/status")

    def healthz(self) -> dict:
        """``GET /healthz``: the process answers."""
        return self._call("GET", "/healthz")

    def readyz(self) -> dict:
        """``GET /readyz``: ready to take a goal (link up, pose, calibration); a 503
        is returned as its document (``ok`` false, ``waiting_for``), not raised."""
        r = self.session.get(self.url + "/readyz", timeout=self.timeout)
        if r.status_code not in (200, 503):
            raise ApiError(r.status_code, r.text)
        return r.json()

    def metrics(self) -> str:
        """``GET /metrics``: the Prometheus text."""
        return self._request("GET", "/metrics").text

    def openapi(self) -> dict:
        """``GET /openapi.json``: the OpenAPI 3.1 document of this daemon."""
        return self._call("GET", "/openapi.json")

    def frame_jpeg(self) -> bytes:
        """``GET /frame.jpg``: the latest annotated camera frame (JPEG bytes)."""
        return self._request("GET", "/frame.jpg").content

    def primitives(self) -> list:
        """``GET /primitives``: the primitive library."""
        return self._call("GET", "/primitives")

    # --- goals and missions ----------------------------------------------------

    def set_goal(self, x_m: float, y_m: float, tag: Optional[str] = None,
                 tolerance_m: Optional[float] = None) -> dict:
        """A point goal in the world frame (metres): ``PUT /goal``; ``tag`` names its
        recording and result. The goal body has no tolerance: with ``tolerance_m``
        it is sent as a one-waypoint mission (``PUT /mission``), reached within
        that distance. Returns the acknowledgement (``goal_id``).

            c.set_goal(0.2, 0.1)
            c.set_goal(0.2, 0.1, tolerance_m=0.05, tag="wide")
        """
        if tolerance_m is not None:
            return self.set_mission([{"x_m": x_m, "y_m": y_m, "tolerance_m": tolerance_m}],
                                    tag=tag)
        body = {"x_m": x_m, "y_m": y_m}
        if tag is not None:
            body["tag"] = tag
        return self._call("PUT", "/goal", body)

    def follow_goal_marker(self, tag: Optional[str] = None) -> dict:
        """``PUT /goal {"follow": "goal_marker"}``: follow the goal ball the camera sees."""
        body = {"follow": "goal_marker"}
        if tag is not None:
            body["tag"] = tag
        return self._call("PUT", "/goal", body)

    def goal(self) -> dict:
        """``GET /goal``: the current goal, if any, and the last result."""
        return self._call("GET", "/goal")

    def clear_goal(self) -> dict:
        """``DELETE /goal``: cancels the goal (the robot stops)."""
        return self._call("DELETE", "/goal")

    def goals(self) -> dict:
        """``GET /goals``: the results of the last goals, oldest first."""
        return self._call("GET", "/goals")

    def set_mission(self, waypoints: Iterable[dict], loop: bool = False,
                    tag: Optional[str] = None) -> dict:
        """``PUT /mission``: waypoints ``{"x_m", "y_m", "tolerance_m"?, "dwell_s"?}``
        in order; ``loop`` starts again at the first."""
        body = {"waypoints": list(waypoints), "loop": loop}
        if tag is not None:
            body["tag"] = tag
        return self._call("PUT", "/mission", body)

    def clear_mission(self) -> dict:
        """``DELETE /mission``."""
        return self._call("DELETE", "/mission")

    # --- safety and hand control -----------------------------------------------

    def stop(self) -> dict:
        """``POST /stop``: the e-stop (all SMAs off, latched until resume)."""
        return self._call("POST", "/stop")

    def resume(self) -> dict:
        """``POST /resume``: releases the e-stop."""
        return self._call("POST", "/resume")

    def run_primitive(self, name: str) -> dict:
        """``POST /primitives/{name}/run``: one primitive by hand (no goal set)."""
        return self._call("POST", f"/primitives/{quote(name, safe='')}/run")

    def calibrate(self) -> dict:
        """``POST /calibrate``: re-fit the floor calibration from the next frames."""
        return self._call("POST", "/calibrate")

    # --- the lab: planner, experiments, simulator --------------------------------

    def planner(self) -> dict:
        """``GET /planner``: the planner in use and the choices."""
        return self._call("GET", "/planner")

    def set_planner(self, kind: str) -> dict:
        """``PUT /planner``: ``greedy`` or ``learned`` for the next goals."""
        return self._call("PUT", "/planner", {"kind": kind})

    def experiment(self) -> dict:
        """``GET /experiment``: whether an experiment waits for the operator."""
        return self._call("GET", "/experiment")

    def set_experiment(self, waiting: bool, experiment: Optional[str] = None,
                       trial: Optional[str] = None) -> dict:
        """``PUT /experiment``: an experiment runner waits (or stops waiting) for
        the operator's "ready"."""
        body = {"waiting": waiting}
        if experiment is not None:
            body["experiment"] = experiment
        if trial is not None:
            body["trial"] = trial
        return self._call("PUT", "/experiment", body)

    def experiment_ready(self) -> dict:
        """``POST /experiment/ready``: the operator's "ready"."""
        return self._call("POST", "/experiment/ready")

    def sim_reset(self, x_m: float, y_m: float, theta_deg: float = 0.0,
                  seed: Optional[int] = None, goal_path: Optional[dict] = None) -> dict:
        """``POST /sim/reset`` (simulator daemons only): put the robot down at rest
        there, restart the noise from ``seed``, set the goal ball's path."""
        body = {"x_m": x_m, "y_m": y_m, "theta_deg": theta_deg}
        if seed is not None:
            body["seed"] = seed
        if goal_path is not None:
            body["goal_path"] = goal_path
        return self._call("POST", "/sim/reset", body)

    # --- trial libraries (the learner's rig mode, docs/learning.md) ---------------

    def start_trial(self, library: str, iterations: int,
                    primitives: Optional[list] = None) -> dict:
        """``POST /trial``: play ``library`` (the text of a primitives TOML) back to
        back, ``iterations`` times each of ``primitives`` (default: all), measured
        by the camera; the daemon's own library stays in use. A library that breaks
        a ``[safety]`` rule is refused (422, the rule named). Returns the running
        trial; poll :meth:`trial` for its iterations."""
        body = {"library": library, "iterations": iterations}
        if primitives is not None:
            body["primitives"] = primitives
        return self._call("POST", "/trial", body)

    def trial(self) -> dict:
        """``GET /trial``: the running or last trial, with each primitive's measured
        displacement, cycle and speed (404 before the first)."""
        return self._call("GET", "/trial")

    def cancel_trial(self) -> dict:
        """``DELETE /trial``: end the running trial (everything off) and return it as
        it ended; idempotent once a trial has run (404 before the first)."""
        return self._call("DELETE", "/trial")

    # --- the fleet (Zenoh) -------------------------------------------------------

    def fleet_rigs(self) -> dict:
        """``GET /fleet/rigs``: every rig this daemon hears over Zenoh."""
        return self._call("GET", "/fleet/rigs")

    def set_rig_goal(self, rig: str, x_m: float, y_m: float, tag: Optional[str] = None) -> dict:
        """``PUT /fleet/rigs/{rig}/goal``: a goal sent to another rig over Zenoh;
        that rig's reply."""
        body = {"x_m": x_m, "y_m": y_m}
        if tag is not None:
            body["tag"] = tag
        return self._call("PUT", f"/fleet/rigs/{quote(rig, safe='')}/goal", body)

    # --- colour tuning -----------------------------------------------------------

    def tune_colors_frame_png(self) -> bytes:
        """``GET /tune-colors/frame.png``: the latest raw camera frame (PNG bytes)."""
        return self._request("GET", "/tune-colors/frame.png").content

    def tune_colors_pixel(self, x: int, y: int) -> dict:
        """``GET /tune-colors/pixel?x=&y=``: one raw pixel's colour."""
        return self._call("GET", "/tune-colors/pixel", params={"x": x, "y": y})

    def tune_colors(self, box: dict, cls: Optional[str] = None,
                    hue_margin: Optional[int] = None) -> dict:
        """``POST /tune-colors``: HSV thresholds proposed from ``box``
        (``{"x", "y", "w", "h"}`` on the raw frame) around one marker."""
        body = {"box": box}
        if cls is not None:
            body["class"] = cls
        if hue_margin is not None:
            body["hue_margin"] = hue_margin
        return self._call("POST", "/tune-colors", body)

    # --- the pages ---------------------------------------------------------------

    def page(self) -> str:
        """``GET /``: the live page (HTML)."""
        return self._request("GET", "/").text

    def fleet_page(self) -> str:
        """``GET /fleet``: the fleet page (HTML)."""
        return self._request("GET", "/fleet").text

    def asset(self, file: str) -> bytes:
        """``GET /assets/{file}``: one of the pages' assets (e.g. ``app.js``)."""
        return self._request("GET", f"/assets/{quote(file, safe='')}").content

    # --- the event stream --------------------------------------------------------

    def events(self, timeout: Optional[float] = None) -> Iterator[dict]:
        """``GET /events``: yields each status document the daemon pushes (SSE
        ``data:`` lines, JSON). Ends when the server closes the stream."""
        with self.session.get(
            self.url + "/events", stream=True, timeout=timeout or self.timeout,
            headers={"Accept": "text/event-stream"},
        ) as r:
            if r.status_code >= 400:
                raise ApiError(r.status_code, r.text)
            data: list[str] = []
            for raw in r.iter_lines(decode_unicode=True):
                if raw is None:
                    continue
                if raw == "":
                    if data:
                        yield json.loads("\n".join(data))
                        data = []
                elif raw.startswith("data:"):
                    data.append(raw[5:].lstrip(" "))
