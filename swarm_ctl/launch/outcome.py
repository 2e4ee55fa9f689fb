"""What a launch's processes reported: the SITL's and the agents' counters (refused frames,
dropped states, lock-step determinism) and the one-line-per-process failure text."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

from swarm_ctl.report.lines import LOCKSTEP_BREAKS

SITL_REJECTS = (
    "unsigned",
    "bad_signature",
    "bad_crc",
    "malformed",
    "unknown_id",
    "truncated",
    "wrong_target",
)
AGENT_REJECTS = (
    "bad_signature",
    "bad_data",
    "foreign_datagrams",
    "wrong_system",
    "unknown_id",
    "truncated",
    "nonfinite_telemetry",
)


def sitl_stats(out: Path) -> dict | None:
    """The SITL's counters from the last ``sitl-sim: stopped {...}`` line of its log."""
    for name in ("sitl.restart.log", "sitl.log"):
        log = out / "logs" / name
        if not log.exists():
            continue
        for line in reversed(log.read_text(errors="replace").splitlines()):
            if line.startswith("sitl-sim: stopped "):
                with contextlib.suppress(ValueError):
                    return json.loads(line[len("sitl-sim: stopped ") :])
    return None


def attack_counters(out: Path, agents: dict) -> dict:
    """What was refused: MAVLink frames rejected by the SITL's vehicles (unsigned, wrong key,
    foreign target...) and by the agents' links, and neighbour states dropped by reason."""
    by_sitl: dict[str, int] = {}
    st = sitl_stats(out)
    if st is not None:
        counters = [*st.get("vehicles", []), st.get("fleet", {})]
        for c in counters:
            for k, v in c.items():
                key = k.removeprefix("gcs_rx_").removeprefix("rx_")
                if key in SITL_REJECTS and (k.startswith("rx_") or k.startswith("gcs_rx_")):
                    by_sitl[key] = by_sitl.get(key, 0) + int(v)
    by_agents: dict[str, int] = {}
    drops: dict[str, int] = {}
    for a in agents.values():
        for k, v in (a.get("link") or {}).items():
            if k in AGENT_REJECTS:
                by_agents[k] = by_agents.get(k, 0) + int(v)
        for k, v in ((a.get("transport") or {}).get("dropped") or {}).items():
            drops[k] = drops.get(k, 0) + int(v)
    return {
        "rejected_mavlink": {
            "by_sitl": by_sitl,
            "by_agents": by_agents,
            "sitl_counted": st is not None,
        },
        "neighbour_drops": drops,
    }


def lockstep_counters(out: Path, agents: dict, frame: str = "unicycle") -> dict:
    """Whether a lock-step launch flew the deterministic run (the one ``simulate
    --wire-float32`` computes, where it models the vehicles' ``frame``: ``reference``): ticks the SITL integrated after its timeout without some
    vehicle's setpoint (``tick_timeouts``; at the start barrier ``barrier_timeouts``), vehicles
    it stopped waiting for, the followers' ticks flown without every in-neighbour's state of
    that tick, and ticks the agents missed. All zero: ``deterministic``. A loaded machine, a
    killed agent or a stall can each break it; the run is still a valid flight, only not the
    reference's."""
    from swarm_ctl.sim import REFERENCE_FRAMES

    st = sitl_stats(out) or {}
    fleet, vehicles = st.get("fleet") or {}, st.get("vehicles") or []
    c = {
        "tick_timeouts": int(fleet.get("lockstep_timeouts", 0)),
        "barrier_timeouts": int(fleet.get("barrier_timeouts", 0)),
        "vehicles_dropped": sum(1 for v in vehicles if v.get("lockstep_dropped")),
        "missing_neighbour_ticks": sum(
            int(a.get("missing_neighbour_ticks") or 0) for k, a in agents.items() if int(k) > 0
        ),
        "missed_ticks": sum(int(a.get("missed_ticks") or 0) for a in agents.values()),
        "sitl_counted": bool(st),
        "frame": frame,
        "reference": frame in REFERENCE_FRAMES,
    }
    c["deterministic"] = bool(st) and not any(c[k] for k in LOCKSTEP_BREAKS)
    return {"lockstep": c}


def describe_failure(result: dict, out: Path) -> str:
    """One line per failed process with the last line of its log."""
    lines = []
    for name in result["failed"]:
        log = out / "logs" / f"{name}.log"
        tail = ""
        if log.exists():
            txt = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            tail = txt[-1] if txt else ""
        code = result["exit_codes"].get(name)
        lines.append(f"  {name} (exit {code}): {tail}")
    return "\n".join(lines)
