"""``swarm-ctl export RUN_DIR --mcap``: a finished run as MCAP, for Foxglove and PlotJuggler.

One file, JSON-encoded messages with JSON-Schema schemas (MCAP's ``json`` message encoding,
which both tools read without plugins), stamped with the simulated time since the swarm's
common start (``log_time`` = ``publish_time`` = k · T in ns). Channels, for agent I (0 the
leader):

- ``/agent<I>/pose`` — ``foxglove.PoseInFrame``: position (x east, y north, z = 0, m) and the
  heading θ as a rotation about +z (ENU, counter-clockwise from east), frame ``plane``;
- ``/swarm/poses`` — ``foxglove.PosesInFrame``: every vehicle of the step (Foxglove's 3D panel);
- ``/agent<I>/command`` — ``swarm_ctl.Command``: v (m/s), w (rad/s) sent to the vehicle;
- ``/agent<I>/disturbance`` — ``swarm_ctl.Disturbance``: the injected d1 (m/s), d2 (rad/s);
- ``/agent<I>/error`` — ``swarm_ctl.ConsensusError`` (followers): e_x, e_y (m), e_theta (rad),
  e_xy = ‖(e_x, e_y)‖;
- ``/agent<I>/estimate`` — ``swarm_ctl.Estimate`` (followers): the INESO's x̂, ŷ, θ̂, d̂1, d̂2,
  the critic's Ĵ and the weight norms.

Values are the trajectory's floats as written (JSON numbers round-trip exactly); a NaN (a
step a vehicle did not report) becomes ``null``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from swarm_ctl.config import ConfigError
from swarm_ctl.report import TRAJECTORY_COLUMNS, read_trajectory_csv

FRAME_ID = "plane"
COL = {c: i for i, c in enumerate(TRAJECTORY_COLUMNS)}

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0},
    },
}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}

SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.PosesInFrame": {
        "title": "foxglove.PosesInFrame",
        "description": "An array of timestamped poses for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "poses": {"type": "array", "items": _POSE},
        },
    },
}


def _numbers(title: str, fields: dict[str, str]) -> dict:
    return {
        "title": title,
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "step": {"type": "integer"},
            **{k: {"type": ["number", "null"], "description": d} for k, d in fields.items()},
        },
    }


SCHEMAS["swarm_ctl.Command"] = _numbers(
    "swarm_ctl.Command", {"v": "speed along the heading, m/s", "w": "yaw rate (CCW), rad/s"}
)
SCHEMAS["swarm_ctl.Disturbance"] = _numbers(
    "swarm_ctl.Disturbance", {"d1": "injected on the v channel, m/s", "d2": "on w, rad/s"}
)
SCHEMAS["swarm_ctl.ConsensusError"] = _numbers(
    "swarm_ctl.ConsensusError",
    {"e_x": "m", "e_y": "m", "e_theta": "rad (wrapped)", "e_xy": "‖(e_x, e_y)‖, m"},
)
SCHEMAS["swarm_ctl.Estimate"] = _numbers(
    "swarm_ctl.Estimate",
    {"x_hat": "m", "y_hat": "m", "theta_hat": "rad", "d1_hat": "m/s", "d2_hat": "rad/s",
     "J_hat": "critic's cost estimate", "wc_norm": "‖W_c‖", "wa_norm": "‖W_a‖"},
)  # fmt: skip


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _stamp(t_s: float) -> dict:
    ns = round(t_s * 1e9)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def pose_msg(x: float, y: float, theta: float) -> dict:
    """A foxglove pose (ENU plane, z = 0, heading θ as a rotation about +z)."""
    return {
        "position": {"x": _num(x), "y": _num(y), "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": _num(math.sin(theta / 2)),
                        "w": _num(math.cos(theta / 2))},
    }  # fmt: skip


def export_mcap(run_dir: str | Path, out: str | Path | None = None, *, every: int = 1) -> Path:
    """Write the run's trajectory as MCAP (default ``RUN_DIR/run.mcap``); returns the path."""
    from swarm_ctl.extras import require

    Writer = require("view", "mcap.writer").Writer

    run = Path(run_dir)
    traj = run / "trajectory.csv"
    if not traj.exists():
        raise ConfigError(f"{run}: not a finished run (no trajectory.csv)")
    if every < 1:
        raise ConfigError(f"--every = {every}: must be >= 1")
    tab = read_trajectory_csv(traj)
    if tab.ndim != 2 or tab.shape[1] != len(TRAJECTORY_COLUMNS):
        raise ConfigError(f"{traj}: not a trajectory CSV ({len(TRAJECTORY_COLUMNS)} columns)")
    path = Path(out) if out is not None else run / "run.mcap"
    step = tab[:, COL["step"]].astype(int)
    tab = tab[step % every == 0]
    agents = sorted({int(a) for a in tab[:, COL["agent"]]})
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="swarm-ctl")
        sid = {name: w.register_schema(name=name, encoding="jsonschema",
                                       data=json.dumps(s).encode()) for name, s in SCHEMAS.items()}  # fmt: skip

        def chan(topic: str, schema: str) -> int:
            return w.register_channel(topic=topic, message_encoding="json", schema_id=sid[schema])

        ch = {}
        for a in agents:
            ch[a, "pose"] = chan(f"/agent{a}/pose", "foxglove.PoseInFrame")
            ch[a, "command"] = chan(f"/agent{a}/command", "swarm_ctl.Command")
            ch[a, "disturbance"] = chan(f"/agent{a}/disturbance", "swarm_ctl.Disturbance")
            if a > 0:
                ch[a, "error"] = chan(f"/agent{a}/error", "swarm_ctl.ConsensusError")
                ch[a, "estimate"] = chan(f"/agent{a}/estimate", "swarm_ctl.Estimate")
        all_poses = chan("/swarm/poses", "foxglove.PosesInFrame")
        seq = 0

        def put(channel: int, t_ns: int, msg: dict) -> None:
            nonlocal seq
            data = json.dumps(msg, allow_nan=False).encode()
            w.add_message(channel_id=channel, log_time=t_ns, publish_time=t_ns, data=data,
                          sequence=seq)  # fmt: skip
            seq += 1

        order = np.lexsort((tab[:, COL["agent"]], tab[:, COL["step"]]))
        rows = tab[order].tolist()
        i = 0
        while i < len(rows):
            k = int(rows[i][COL["step"]])
            group = []
            while i < len(rows) and int(rows[i][COL["step"]]) == k:
                group.append(rows[i])
                i += 1
            t_s = group[0][COL["t_s"]]
            t_ns = round(t_s * 1e9)
            ts = _stamp(t_s)
            poses = []
            for r in group:
                a = int(r[COL["agent"]])
                c = {name: _num(r[j]) for name, j in COL.items()}
                pose = pose_msg(r[COL["x"]], r[COL["y"]], r[COL["theta"]])
                poses.append(pose)
                put(ch[a, "pose"], t_ns, {"timestamp": ts, "frame_id": FRAME_ID, "pose": pose})
                put(ch[a, "command"], t_ns, {"timestamp": ts, "step": k, "v": c["v"], "w": c["w"]})
                put(ch[a, "disturbance"], t_ns,
                    {"timestamp": ts, "step": k, "d1": c["d1"], "d2": c["d2"]})  # fmt: skip
                if a > 0:
                    exy = math.hypot(r[COL["e_x"]], r[COL["e_y"]])
                    put(ch[a, "error"], t_ns, {"timestamp": ts, "step": k, "e_x": c["e_x"],
                                               "e_y": c["e_y"], "e_theta": c["e_theta"],
                                               "e_xy": _num(exy)})  # fmt: skip
                    put(ch[a, "estimate"], t_ns, {"timestamp": ts, "step": k, **{
                        f: c[f] for f in ("x_hat", "y_hat", "theta_hat", "d1_hat", "d2_hat",
                                          "J_hat", "wc_norm", "wa_norm")}})  # fmt: skip
            put(all_poses, t_ns, {"timestamp": ts, "frame_id": FRAME_ID, "poses": poses})
        w.finish()
    tmp.replace(path)
    return path
