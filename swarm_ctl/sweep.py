"""``swarm-ctl sweep SPEC.toml``: a grid of reference simulations, configurations in parallel.

Each configuration (a set of overrides of the base scenario) runs all its seeded trials as one
batch of ``sim.simulate`` (as ``reproduce`` always did); configurations run in parallel on
Dask: a ``LocalCluster`` of single-threaded worker processes by default, or the scheduler of a
real cluster (``--scheduler tcp://host:8786``; its workers need swarm-ctl installed), or in
this process (``--scheduler serial``). Results: one CSV row per (configuration, trial).

The spec (TOML)::

    config = "paper"          # base scenario (default configs/paper.toml)
    trials = 20               # seeded trials per configuration (default: the scenario's)
    duration_s = 60.0         # optional run length override
    [grid]                    # Cartesian product of dotted keys -> lists of values
    "learning.init" = ["riccati", "own_value"]
    "learning.enabled" = [true, false]
    [[configs]]               # and/or explicit configurations
    name = "kanayama"
    overrides = { controller = { applied = "kanayama" }, learning = { enabled = false } }

Every configuration is validated (``config.load``) before anything runs, so a typo fails in a
second with the usual one-line error.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from swarm_common.cpus import usable_cpus
from swarm_ctl import config, metrics, report, sim
from swarm_ctl.config import ConfigError, read_toml

CONSENSUS_COLUMNS = (
    "conv_s", "conv_steps", "ss_pos_m", "ss_ori_rad", "overshoot_pct", "J_disc", "J_undisc", "J_ff_disc",
    "J_ff_undisc", "peak_v", "peak_w", "diverged",
)  # fmt: skip
LEARNING_COLUMNS = ("actor_dist", "critic_dist", "excess_cost")
CURVE_EVERY = 20  # steps between the stored points of the weight-distance curves


@dataclass
class Spec:
    """A validated sweep spec."""

    config: str | None
    trials: int | None
    duration_s: float | None
    configs: list[tuple[str, dict]] = field(default_factory=list)


def _set(d: dict, dotted: str, value: Any) -> dict:
    """Nested dict with ``value`` at ``a.b.c``."""
    keys = dotted.split(".")
    out: dict = {}
    cur = out
    for k in keys[:-1]:
        cur = cur.setdefault(k, {})
    cur[keys[-1]] = value
    return config.merge(d, out)


def parse_spec(data: dict, src: str = "<spec>") -> Spec:
    """Validate a parsed spec document; every configuration is loaded once to check it."""
    allowed = {"config", "trials", "duration_s", "grid", "configs"}
    for k in data:
        if k not in allowed:
            raise ConfigError(f"{src}: {k}: unknown key (allowed: {', '.join(sorted(allowed))})")
    cfg = data.get("config")
    if cfg is not None and not isinstance(cfg, str):
        raise ConfigError(f"{src}: config = {cfg!r}: must be a scenario path or name")
    trials = data.get("trials")
    if trials is not None and (isinstance(trials, bool) or not isinstance(trials, int)
                               or not 1 <= trials <= 10000):  # fmt: skip
        raise ConfigError(f"{src}: trials = {trials!r}: must be an integer in 1..10000")
    dur = data.get("duration_s")
    if dur is not None and (isinstance(dur, bool) or not isinstance(dur, int | float) or dur <= 0):
        raise ConfigError(f"{src}: duration_s = {dur!r}: must be a number > 0")
    configs: list[tuple[str, dict]] = []
    grid = data.get("grid", {})
    if not isinstance(grid, dict):
        raise ConfigError(f"{src}: grid must be a table of dotted keys -> lists")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(f"{src}: grid.{k} = {v!r}: must be a non-empty list of values")
        if k.count(".") < 1:
            raise ConfigError(f"{src}: grid.{k}: must be a dotted key such as learning.init")
    if grid:
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            over: dict = {}
            for k, v in zip(keys, combo, strict=True):
                over = _set(over, k, v)
            name = ",".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
            configs.append((name, over))
    items = data.get("configs", [])
    if not isinstance(items, list):
        raise ConfigError(f"{src}: configs must be an array of tables ([[configs]])")
    for i, it in enumerate(items):
        if not isinstance(it, dict) or not isinstance(it.get("name"), str):
            raise ConfigError(f'{src}: configs[{i}]: needs name = "..." and overrides = {{...}}')
        extra = set(it) - {"name", "overrides"}
        if extra:
            raise ConfigError(f"{src}: configs[{i}].{sorted(extra)[0]}: unknown key "
                              "(allowed: name, overrides)")  # fmt: skip
        over = it.get("overrides", {})
        if not isinstance(over, dict):
            raise ConfigError(f"{src}: configs[{i}].overrides must be a table")
        configs.append((it["name"], over))
    if not configs:
        raise ConfigError(f"{src}: no configurations: give a [grid] and/or [[configs]]")
    names = [n for n, _ in configs]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ConfigError(f"{src}: configs: name {dup!r} appears twice")
    spec = Spec(cfg, trials, None if dur is None else float(dur), configs)
    for name, over in configs:  # fail fast, before any worker starts
        try:
            config.load(cfg, _overrides(spec, over))
        except ConfigError as exc:
            raise ConfigError(f"{src}: configuration {name!r}: {exc}") from None
    return spec


def load_spec(path: str | Path) -> Spec:
    """Read and validate a sweep spec file."""
    p = Path(path)
    return parse_spec(read_toml(p), str(p))


def _overrides(spec: Spec, over: dict) -> dict:
    if spec.duration_s is None:
        return over
    return config.merge({"timing": {"duration_s": spec.duration_s}}, over)


def converged(m: dict, duration_s: float) -> bool:
    """A trial reached consensus: finite, and inside the 5 % band (metrics.CONV_FRACTION) for
    at least the last metrics.STEADY_LAST_S of the run."""
    c = m["consensus_metrics"]["conv_s"]
    return (
        m["diverged_at_s"] is None
        and math.isfinite(c)
        and c <= duration_s - metrics.STEADY_LAST_S + 1e-9
    )


def run_one(cfg: str | None, name: str, overrides: dict, trials: int | None,
            keep: bool = False) -> dict:  # fmt: skip
    """One configuration, all trials in one batch: metrics rows, the mean weight-distance
    curves (every CURVE_EVERY steps) and, with ``keep``, the SimResult of trial 0."""
    sc = config.load(cfg, overrides)
    n_trials = trials or sc.trials.count
    poses0 = sim.initial_poses(sc, n_trials, randomise=True)
    res = sim.simulate(sc, poses0)
    rows = []
    for m in range(n_trials):
        rm = report.run_metrics(res, m)
        lm = rm["learning_metrics"]
        row = {"config": name, "trial": m}
        row.update({k: rm["consensus_metrics"][k] for k in CONSENSUS_COLUMNS})
        for k in LEARNING_COLUMNS:
            vals = np.array([v[k] for v in lm.values()], dtype=float)
            row[f"{k}_mean"] = float(vals.mean())
            row[f"{k}_max"] = float(vals.max())
        row["converged"] = converged(rm, sc.duration_s)
        row["diverged_at_s"] = rm["diverged_at_s"]
        o = rm["observer_metrics"]["1"]
        row.update({f"uav1_obs_{k}": o[k] for k in ("mse", "max", "steady", "conv_s")})
        rows.append(row)
    sl = slice(None, None, CURVE_EVERY)
    with np.errstate(all="ignore"):
        curves = {
            "t_s": res.t_s[sl],
            # simulate() always records the weight distances
            "actor_dist": np.nanmean(cast(np.ndarray, res.wa_dist)[sl], axis=(1, 2)),
            "critic_dist": np.nanmean(cast(np.ndarray, res.wc_dist)[sl], axis=(1, 2)),
        }
    out = {"name": name, "rows": rows, "curves": curves, "sim_s": res.loop_s}
    if keep:
        out["result"] = _trial0(res)
    return out


_PER_TRIAL = ("final_w_c", "final_w_a", "guard_count", "first_guard_step", "diverged_step")


def _trial0(res: sim.SimResult) -> sim.SimResult:
    """The result cut down to trial 0 (what the figures need; small enough to ship back)."""
    kw = {}
    for f in res.__dataclass_fields__:
        v = getattr(res, f)
        if isinstance(v, np.ndarray) and f in _PER_TRIAL:
            v = v[:1]  # (M, ...)
        elif isinstance(v, np.ndarray) and v.ndim >= 2:
            v = v[:, :1]  # (S, M, ...)
        kw[f] = v
    return sim.SimResult(**kw)


def run_configs(
    cfg: str | None,
    configs: list[tuple[str, dict]],
    trials: int | None = None,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    keep: set[str] | frozenset = frozenset(),
    progress: bool = True,
    label: str = "sweep",
) -> dict[str, dict]:
    """Run configurations (name, overrides) in parallel; returns name -> ``run_one`` output.

    scheduler: None = a local Dask cluster of ``workers`` single-threaded processes (default
    the CPU count, at most one per configuration); "serial" = in this process; otherwise the
    address of a running Dask scheduler.
    """
    bar = sim.Progress(len(configs), label, enabled=progress)
    results: dict[str, dict] = {}
    if scheduler == "serial":
        for i, (name, over) in enumerate(configs):
            results[name] = run_one(cfg, name, over, trials, name in keep)
            bar.update(i + 1)
        bar.close()
        return results
    from swarm_ctl.extras import require

    dd = require("sweep", "dask.distributed")
    Client, LocalCluster, as_completed = dd.Client, dd.LocalCluster, dd.as_completed

    cluster = None
    if scheduler is None:
        n = workers or min(usable_cpus(), len(configs))
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=None, host="127.0.0.1")  # fmt: skip
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futs = [
            client.submit(
                run_one, cfg, name, over, trials, name in keep, key=f"run-{i}", pure=False
            )
            for i, (name, over) in enumerate(configs)
        ]
        for done, fut in enumerate(as_completed(futs), start=1):
            r = fut.result()
            results[r["name"]] = r
            bar.update(done)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    bar.close()
    return {name: results[name] for name, _ in configs}


def write_rows_csv(results: dict[str, dict], path: Path, overrides: dict[str, dict]) -> None:
    """One CSV: a row per (configuration, trial), the configuration's overrides as JSON."""
    import json

    rows = [r for res in results.values() for r in res["rows"]]
    if not rows:
        return
    cols = ["config", "overrides", *[k for k in rows[0] if k != "config"]]
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            ov = json.dumps(overrides.get(r["config"], {}), sort_keys=True)
            w.writerow([r["config"], ov, *[r[k] for k in cols[2:]]])


def sweep(spec_path: str | Path, out: Path | None = None, scheduler: str | None = None,
          workers: int | None = None, progress: bool = True) -> dict[str, dict]:  # fmt: skip
    """Run a sweep spec and write ``out/sweep.csv`` (and a copy of the spec).

    ``out`` None: a new ``runs/sweep/<spec name>/<UTC time>/`` folder (and ``latest``); either
    way the folder is locked for the run (swarm_ctl.runs)."""
    import shutil

    from swarm_ctl import runs

    spec = load_spec(spec_path)  # a bad spec fails before any folder is made
    out, lock = runs.open_run_dir(out, Path(spec_path).stem, root=runs.RUNS_ROOT / "sweep")
    try:
        if not (out / "spec.toml").exists() or not (out / "spec.toml").samefile(spec_path):
            shutil.copyfile(spec_path, out / "spec.toml")
        configs = [(n, _overrides(spec, o)) for n, o in spec.configs]
        res = run_configs(spec.config, configs, spec.trials, scheduler=scheduler,
                          workers=workers, progress=progress)  # fmt: skip
        write_rows_csv(res, out / "sweep.csv", dict(spec.configs))
    finally:
        lock.release()
    n_rows = sum(len(r["rows"]) for r in res.values())
    print(f"{len(configs)} configurations, {n_rows} trials: wrote {out / 'sweep.csv'}")
    return res
