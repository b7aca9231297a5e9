"""Reading a run the daemon recorded (``RUN/run.mcap``, see docs/recording.md):
every channel decoded (JSON channels as dicts, Foxglove's protobuf channels as
protobuf messages built from the schema stored in the file), and the run as pandas
DataFrames of poses, primitives, goals, SMA states and events. A recording cut
short (SIGKILL) reads up to its last whole record."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Iterator, Tuple

import pandas as pd
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

EVENT_TOPICS = ("/run", "/link/events", "/safety")

#: The robot's SMA springs (``brittlestar_protocol::SMA_COUNT``): bit ``i`` of a mask
#: is spring ``i``, on limb ``i // 4``.
SMA_COUNT = 20


def _mcap_path(path) -> str:
    path = os.fspath(path)
    return os.path.join(path, "run.mcap") if os.path.isdir(path) else path


def iter_decoded(path) -> Iterator[Tuple[str, object, object, object]]:
    """Yields ``(topic, schema, message, decoded)`` for every message of the
    recording: ``decoded`` is a dict for JSON channels and a protobuf message for
    protobuf ones (decoded with the file's own schema). Stops quietly at a torn
    tail."""
    protobuf = DecoderFactory()
    decoders = {}
    with open(_mcap_path(path), "rb") as f:
        reader = make_reader(f)
        it = reader.iter_messages()
        while True:
            try:
                schema, channel, message = next(it)
            except StopIteration:
                return
            except Exception:  # a torn last record after a crash
                return
            enc = channel.message_encoding
            if enc == "json":
                decoded = json.loads(message.data)
            elif enc == "protobuf":
                key = channel.id
                if key not in decoders:
                    decoders[key] = protobuf.decoder_for(enc, schema)
                decoded = decoders[key](message.data)
            else:
                raise ValueError(f"{channel.topic}: unknown message encoding {enc!r}")
            yield channel.topic, schema, message, decoded


@dataclass
class Run:
    """One recorded run. Times ``t_s`` are seconds since the first message."""

    poses: pd.DataFrame
    primitives: pd.DataFrame
    events: pd.DataFrame
    path: str
    goals: pd.DataFrame = None
    smas: pd.DataFrame = None


def read_run(path) -> Run:
    """The run at ``path`` (a run directory or its ``run.mcap``) as DataFrames:

    - ``poses``: ``t_s, x_m, y_m, theta_deg, quality, state`` (``/robot/pose``);
    - ``primitives``: ``t_s, name, t_start_s, duration_s, outcome, predicted_x_m,
      predicted_y_m, measured_x_m, measured_y_m, predicted_norm_m, measured_norm_m,
      start_x_m, start_y_m, start_theta_deg`` (``/primitives``; measured NaN when
      the pose was lost);
    - ``goals``: ``t_s, x_m, y_m, follow`` (``/goal``: each goal set or moved;
      ``x_m``/``y_m`` NaN while a followed ball is not seen);
    - ``smas``: ``t_s, seq, mask, lease_ms, applied, refused, result, n_on`` and
      one boolean column per spring ``sma0`` ... ``sma19`` (on in the mask sent;
      ``/link/masks``: each mask sent and acknowledged). The state between two rows
      is the earlier row's (a step plot);
    - ``events``: ``t_s, topic, kind, detail`` (``/run`` lifecycle, link and
      safety events; ``detail`` the message as JSON text).
    """
    poses, prims, events, goals, smas = [], [], [], [], []
    t0 = None
    for topic, _schema, message, d in iter_decoded(path):
        if t0 is None:
            t0 = message.log_time
        t = (message.log_time - t0) / 1e9
        if topic == "/robot/pose":
            poses.append({"t_s": t, **{k: d.get(k) for k in
                          ("x_m", "y_m", "theta_deg", "quality", "state")}})
        elif topic == "/primitives":
            pred = d.get("predicted_m") or [float("nan")] * 2
            meas = d.get("measured_m") or [float("nan")] * 2
            start = d.get("start") or [float("nan")] * 3
            prims.append({
                "t_s": t, "name": d.get("name"), "t_start_s": d.get("t_start_s"),
                "duration_s": d.get("duration_s"), "outcome": d.get("outcome"),
                "predicted_x_m": pred[0], "predicted_y_m": pred[1],
                "measured_x_m": meas[0], "measured_y_m": meas[1],
                "predicted_norm_m": d.get("predicted_norm_m"),
                "measured_norm_m": d.get("measured_norm_m"),
                "start_x_m": start[0], "start_y_m": start[1], "start_theta_deg": start[2],
            })
        elif topic == "/goal":
            x, y = d.get("x_m"), d.get("y_m")
            goals.append({"t_s": t,
                          "x_m": float("nan") if x is None else x,
                          "y_m": float("nan") if y is None else y,
                          "follow": d.get("follow")})
        elif topic == "/link/masks":
            mask = int(d.get("mask") or 0)
            row = {"t_s": t, "seq": d.get("seq"), "mask": mask,
                   "lease_ms": d.get("lease_ms"), "applied": d.get("applied"),
                   "refused": d.get("refused"), "result": d.get("result"),
                   "n_on": bin(mask).count("1")}
            for i in range(SMA_COUNT):
                row[f"sma{i}"] = bool(mask >> i & 1)
            smas.append(row)
        elif topic in EVENT_TOPICS:
            events.append({"t_s": t, "topic": topic,
                           "kind": d.get("event") or d.get("kind"),
                           "detail": json.dumps(d)})
    cols_p = ["t_s", "x_m", "y_m", "theta_deg", "quality", "state"]
    cols_e = ["t_s", "topic", "kind", "detail"]
    cols_g = ["t_s", "x_m", "y_m", "follow"]
    cols_s = (["t_s", "seq", "mask", "lease_ms", "applied", "refused", "result", "n_on"]
              + [f"sma{i}" for i in range(SMA_COUNT)])
    return Run(
        poses=pd.DataFrame(poses, columns=cols_p),
        primitives=pd.DataFrame(prims),
        events=pd.DataFrame(events, columns=cols_e),
        path=_mcap_path(path),
        goals=pd.DataFrame(goals, columns=cols_g),
        smas=pd.DataFrame(smas, columns=cols_s),
    )
