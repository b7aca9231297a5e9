"""The daemon's HTTP API (docs: README "HTTP API", /openapi.json): status, goal,
stop/resume, and the ``/events`` server-sent-event stream of status documents."""

from __future__ import annotations

import json
from typing import Iterator, Optional

import requests


class ApiError(RuntimeError):
    """A 4xx/5xx reply; ``status`` and the body's ``error`` text."""

    def __init__(self, status: int, error: str):
        super().__init__(f"HTTP {status}: {error}")
        self.status = status
        self.error = error


class Client:
    """A client of one daemon at ``url`` (e.g. ``http://127.0.0.1:8080``); ``token``
    is the ``[http] token`` when the daemon requires one."""

    def __init__(self, url: str, token: Optional[str] = None, timeout: float = 10.0):
        self.url = url.rstrip("/")
        self.timeout = timeout
        self.session = requests.Session()
        if token:
            self.session.headers["Authorization"] = f"Bearer {token}"

    def _call(self, method: str, path: str, body=None):
        r = self.session.request(method, self.url + path, json=body, timeout=self.timeout)
        if r.status_code >= 400:
            try:
                err = r.json().get("error", r.text)
            except ValueError:
                err = r.text
            raise ApiError(r.status_code, err)
        return r.json() if r.content else None

    def status(self) -> dict:
        """``GET /status``: the daemon's whole state document."""
        return self._call("GET", "/status")

    def set_goal(self, x_m: float, y_m: float, **extra) -> dict:
        """``PUT /goal`` with a point in the world frame (metres); ``extra`` adds
        other fields of the goal body (e.g. ``tolerance_m``)."""
        return self._call("PUT", "/goal", {"x_m": x_m, "y_m": y_m, **extra})

    def goal(self) -> dict:
        """``GET /goal``: the current goal, if any."""
        return self._call("GET", "/goal")

    def clear_goal(self) -> dict:
        """``DELETE /goal``."""
        return self._call("DELETE", "/goal")

    def stop(self) -> dict:
        """``POST /stop``: the e-stop (all SMAs off, latched until resume)."""
        return self._call("POST", "/stop")

    def resume(self) -> dict:
        """``POST /resume``: releases the e-stop."""
        return self._call("POST", "/resume")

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
