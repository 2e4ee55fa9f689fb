"""The per-process outputs of a launch merged into one run: the SITL's plant log and the
agents' logs -> a ``SimResult`` in the reference simulation's layout; the run folders of a
swarm launched over several hosts -> one run folder."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from swarm_ctl import config, hosts, report
from swarm_ctl.config import ConfigError, Scenario
from swarm_ctl.launch.outcome import attack_counters
from swarm_ctl.logio import read_csv


def merge(sc: Scenario, out: Path, interrupted: bool = False):
    """Plant log + agent logs -> a SimResult (one trial) in the reference's layout.

    An interrupted run is cut at the last tick every agent, the leader too, logged (what follows
    is the hold and the landing, and a follower's tick after its neighbour stopped used that
    neighbour's older state); None if no follower logged a tick. guard_count is the sum of the
    agents' guard column, loop_s the slowest agent's control-loop wall time."""
    from swarm_ctl.sim import SimResult

    # a restarted SITL logs to plant.1.csv, ...; the agents count the same lives as "epoch":
    # the merged run is the last life
    lives = sorted((out / "sitl").glob("plant*.csv"), key=lambda p: (len(p.name), p.name))
    pcols, plant = read_csv(lives[-1])
    pc = {c: i for i, c in enumerate(pcols)}
    logs = []
    for i in range(sc.n + 1):
        cols, a = read_csv(out / f"agent{i}.csv")
        if "epoch" in cols and len(a):
            a = a[a[:, cols.index("epoch")] == a[:, cols.index("epoch")].max()]
        logs.append(({c: j for j, c in enumerate(cols)}, a))
    n0 = round(sc.swarm.start_s / sc.dt_s)  # the common start tick (k = 0)
    steps = sc.steps
    if interrupted:
        last = [int(a[:, c["k"]].max()) if len(a) else -1 for c, a in logs]
        steps = min(steps, min(last) + 1)
        if steps <= 1:
            return None
    na, n = sc.n + 1, sc.n
    ticks = plant[:, pc["tick"]].astype(int)
    veh = plant[:, pc["vehicle"]].astype(int)
    pose = np.full((steps, 1, na, 3), np.nan)
    u = np.full((steps, 1, na, 2), np.nan)
    d = np.full((steps, 1, na, 2), np.nan)
    alt = np.full((steps, 1, na), np.nan)
    sel = (ticks >= n0) & (ticks < n0 + steps)
    k = ticks[sel] - n0
    vv = veh[sel]
    rows = plant[sel]
    pose[k, 0, vv] = rows[:, [pc["x_m"], pc["y_m"], pc["theta_rad"]]]
    u[k, 0, vv] = rows[:, [pc["v_cmd_m_s"], pc["w_cmd_rad_s"]]]
    d[k, 0, vv] = rows[:, [pc["d1_m_s"], pc["d2_rad_s"]]]
    alt[k, 0, vv] = rows[:, pc["alt_m"]]
    guard = np.zeros((1, n), dtype=int)
    for i, (c, a) in enumerate(logs[1:]):
        if "guard" in c and len(a):
            ks = a[:, c["k"]]
            guard[0, i] = int(np.nansum(a[(ks >= 0) & (ks < steps), c["guard"]]))
    loop = [json.loads(p.read_text()).get("loop_s") for p in out.glob("agent*.json")]
    loop_s = max((x for x in loop if isinstance(x, int | float) and math.isfinite(x)), default=0.0)

    def fol(names):
        # rows keyed by k (real time may skip ticks: those rows stay NaN)
        arr = np.full((steps, n, len(names)), np.nan)
        for i, (c, a) in enumerate(logs[1:]):
            ks = a[:, c["k"]].astype(int)
            ok = (ks >= 0) & (ks < steps)
            arr[ks[ok], i] = a[ok][:, [c[x] for x in names]]
        return arr[:, None]  # (S, 1, n, len(names))

    from swarm_ctl.report import checkpoint_weights

    safety = {}
    if sc.safety.enabled and all("safety" in c for c, _ in logs[1:]):
        # the agents' separation layer (agent/separation.py): its per-tick outcome, its cost
        code, du = fol(["safety"])[..., 0], fol(["safety_du"])[..., 0]
        code = np.nan_to_num(code).astype(int)
        cost = [json.loads(p.read_text()).get("safety") or {} for p in out.glob("agent*.json")]
        safety = {
            "safety_active": (code & 1).astype(bool),
            "safety_du": np.nan_to_num(du),
            "safety_infeasible": (code & 2).astype(bool),
            "safety_s": float(sum(c.get("cost_s", 0.0) for c in cost)),
        }

    w_c, w_a = checkpoint_weights(out, n)
    res = SimResult(
        scenario=sc,
        t_s=np.arange(steps) * sc.dt_s,
        pose=pose,
        u=u,
        d=d,
        x_hat=fol(["x_hat", "y_hat", "theta_hat"]),
        d_hat=fol(["d1_hat", "d2_hat"]),
        e=fol(["e_x", "e_y", "e_theta"]),
        u_nom=fol(["v_nom", "w_nom"]),
        j_hat=fol(["J_hat"])[..., 0],
        wc_norm=fol(["wc_norm"])[..., 0],
        wa_norm=fol(["wa_norm"])[..., 0],
        diverged_step=np.array([-1]),
        loop_s=loop_s,
        final_w_c=w_c[None],  # the agents' last weight checkpoints (NaN: none)
        final_w_a=w_a[None],
        guard_count=guard,
        alt_m=alt,
        **safety,
    )
    bad = ~np.isfinite(pose).all(axis=(1, 2, 3))
    if bad.any():
        res.diverged_step = np.array([int(np.argmax(bad))])
    return res


def merge_hosts(out: Path, dirs: list[Path], figures: bool = True) -> dict:
    """Merge the run folders of a swarm launched over several hosts (``launch --host``, one
    folder per host, copied to one machine) into ``out``: trajectory.csv, metrics.json and the
    figures, as a one-host launch writes them (``hosts.merge_runs`` + ``merge``)."""
    hosts.merge_runs(out, dirs)
    sc = config.load(out / "scenario.toml")
    missing = [i for i in range(sc.n + 1) if not (out / f"agent{i}.csv").exists()]
    if missing:
        raise ConfigError(f"merge-hosts: no log of agents {missing} in {[str(d) for d in dirs]}")
    agents = {}
    for i in range(sc.n + 1):
        p = out / f"agent{i}.json"
        if p.exists():
            agents[str(i)] = json.loads(p.read_text())
    res = merge(sc, out)
    if res is None:
        raise ConfigError(f"merge-hosts: the logs in {out} hold no common tick")
    report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
    m = report.run_metrics(res)
    m.update(
        {
            "failed": [],
            "exit_codes": {},
            "out": str(out),
            "agents": agents,
            "hosts": [str(d) for d in dirs],
            "sim_s": res.t_s.size * sc.dt_s,
        }
    )
    m.update(attack_counters(out, agents))
    m["loop_wall_s"] = max((a.get("loop_s") or 0) for a in agents.values()) if agents else 0.0
    if m["loop_wall_s"]:
        m["real_time_factor"] = m["sim_s"] / m["loop_wall_s"]
    m["wall_s"] = m["loop_wall_s"]
    m["figures"] = [p.name for p in report.run_figures(res, out)] if figures else []
    report.write_json(m, out / "metrics.json")
    return m
