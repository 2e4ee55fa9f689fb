"""A finished run directory as a ``ViewModel`` (the replay page's data).

Reads ``trajectory.csv`` (poses, commands, d, d̂, errors, weight norms: written by
``simulate`` and ``launch``) and, for a launched run, each ``agent<I>.csv`` (neighbour data
ages, holding flags, missed ticks). Series are decimated exactly as the live feed decimates
them (trail 20 Hz, series 10 Hz), taking the rows whose step is a multiple of the period.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from swarm_ctl import config
from swarm_ctl.config import ConfigError
from swarm_ctl.report import TRAJECTORY_COLUMNS, read_trajectory_csv
from swarm_ctl.view.model import SERIES_DT_S, TRAIL_DT_S, ViewModel
from transports import Flags

COL = {c: i for i, c in enumerate(TRAJECTORY_COLUMNS)}


def load_run(run_dir: str | Path, cfg: str | Path | None = None) -> ViewModel:
    """The model of a finished run (``mode = "replay"``); ConfigError if it is not a run.

    The scenario is the run's ``scenario.toml`` (a launched run), else ``cfg`` (a
    ``simulate`` directory has none), else the default; its agent count must match."""
    run = Path(run_dir)
    traj = run / "trajectory.csv"
    scen = run / "scenario.toml"
    if not run.is_dir():
        raise ConfigError(f"{run}: no such run directory")
    if not traj.exists():
        raise ConfigError(f"{run}: not a finished run (no trajectory.csv)")
    sc = config.load(scen) if scen.exists() else config.load(cfg)
    m = ViewModel.for_scenario(sc, mode="replay")
    m.title = f"{sc.name} — {run}"
    tab = read_trajectory_csv(traj)
    if tab.ndim != 2 or tab.shape[1] != len(TRAJECTORY_COLUMNS):
        raise ConfigError(f"{traj}: not a trajectory CSV ({len(TRAJECTORY_COLUMNS)} columns)")
    agents = {int(a) for a in tab[:, COL["agent"]]} if len(tab) else set()
    if agents != set(range(sc.n + 1)):
        raise ConfigError(
            f"{traj}: agents {sorted(agents)} do not match scenario {sc.name!r} (agents 0.."
            f"{sc.n}); pass its scenario with --config"
        )
    if len(tab):
        m.duration_s = (int(np.nanmax(tab[:, COL["step"]])) + 1) * sc.dt_s  # as flown
    trail_every = max(1, round(TRAIL_DT_S / sc.dt_s))
    series_every = max(1, round(SERIES_DT_S / sc.dt_s))
    agent = tab[:, COL["agent"]].astype(int)
    for a in range(sc.n + 1):
        rows = tab[(agent == a) & np.isfinite(tab[:, COL["x"]])]
        st = rows[:, COL["step"]].astype(int)
        tr = rows[st % trail_every == 0]
        m.trail[a].data.update(
            t=tr[:, COL["t_s"]].tolist(), x=tr[:, COL["x"]].tolist(),
            y=tr[:, COL["y"]].tolist(), theta=tr[:, COL["theta"]].tolist(),
        )  # fmt: skip
        se = rows[st % series_every == 0]
        m.dist[a].data.update(
            t=se[:, COL["t_s"]].tolist(), d1=se[:, COL["d1"]].tolist(),
            d2=se[:, COL["d2"]].tolist(),
        )  # fmt: skip
        if a > 0:
            m.follower[a].data.update(
                t=se[:, COL["t_s"]].tolist(),
                e_xy=np.hypot(se[:, COL["e_x"]], se[:, COL["e_y"]]).tolist(),
                e_theta=np.abs(se[:, COL["e_theta"]]).tolist(),
                d1_hat=se[:, COL["d1_hat"]].tolist(), d2_hat=se[:, COL["d2_hat"]].tolist(),
                wc_norm=se[:, COL["wc_norm"]].tolist(), wa_norm=se[:, COL["wa_norm"]].tolist(),
                J_hat=se[:, COL["J_hat"]].tolist(),
            )  # fmt: skip
    for a in range(sc.n + 1):
        _agent_log(m, run / f"agent{a}.csv", a, sc.dt_s, series_every)
    return m


def _agent_log(m: ViewModel, path: Path, a: int, dt_s: float, every: int) -> None:
    """Edge ages, missed and holding ticks from a launched agent's log (if there is one)."""
    if not path.exists():
        return
    cols, rows = _read_agent_csv(path)
    ck, cf, ca = cols.index("k"), cols.index("flags"), cols.index("nbr_ages_s")
    rows = [r for r in rows if int(r[ck]) >= 0]
    if not rows:
        return
    k = np.array([int(r[ck]) for r in rows])
    flags = np.array([int(r[cf]) for r in rows])
    missed = np.cumsum(np.maximum(np.diff(k, prepend=k[0] - 1) - 1, 0))
    hold = np.cumsum((flags & int(Flags.HOLDING)) != 0)
    for idx in np.flatnonzero(k % every == 0):
        t = k[idx] * dt_s
        m.missed[a].append({"t": t, "missed": missed[idx], "hold": hold[idx]})
        for part in filter(None, rows[idx][ca].split(";")):
            j, _, age = part.partition(":")
            s = m.edge_age.get((int(j), a))
            if s is not None:
                s.append({"t": t, "age": math.nan if age == "-" else float(age)})


def _read_agent_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """(columns, rows as text cells) of an agent log; a last line without newline is ignored."""
    with open(path) as fh:
        lines = fh.read().split("\n")[:-1]
    if not lines:
        return [], []
    cols = lines[0].split(",")
    rows = [c for c in (ln.split(",") for ln in lines[1:]) if len(c) == len(cols)]
    return cols, rows
