"""Reference-simulation throughput: agent-steps/s for N = 3, 100 and 1,000 followers, and the
share of time per part (observer, learner, plant).

Run: python bench/bench_core.py [--steps S] [--preset policy_iteration|corrected|literal]
     python bench/bench_core.py --batch   # an agent process's choice: batch or one by one
     python bench/bench_core.py --paper [--repeat R]   # the paper's simulate loop, µs per step

``--batch`` prints the time of one ``controller.step`` for a batch of one (``step_one``,
Python floats) and of ``step_batch`` (numpy) for 1-16 followers, the cost an agent process
flying K agents pays per tick either way (``swarm_ctl.agent.BATCH_MIN_FOLLOWERS``).
The swarm for N followers: follower 1 pinned to the leader, follower i receives from i−1 and
from one seeded random earlier follower (redundant paths), paper wind, the paper.toml preset
(policy_iteration: greedy actor) unless --preset says otherwise.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from swarm_common import vehicle
from swarm_ctl import config, sim
from swarm_ctl.config import DEFAULT_CONFIG
from swarm_ctl.core import learning, observer


def scenario(n: int, preset: str | None = None) -> config.Scenario:
    """The paper's settings with n followers on a chain plus random redundant edges."""
    import tomllib

    with open(DEFAULT_CONFIG, "rb") as fh:
        d = tomllib.load(fh)
    rng = np.random.default_rng(n)
    d["followers"] = [
        {"id": i, "initial": [float(-i), float(rng.uniform(-2, 2)), float(rng.uniform(-0.5, 0.5))]}
        for i in range(1, n + 1)
    ]
    edges = [[i, i - 1, 1.0] for i in range(2, n + 1)]
    edges += [[i, int(rng.integers(1, i - 1)), 0.5] for i in range(3, n + 1)]
    d["graph"] = {"edges": edges, "pins": [[1, 1.0]]}
    if preset is not None:
        d["controller"]["preset"] = preset
    return config.parse(d, f"bench-{n}")


def time_parts(sc: config.Scenario, reps: int) -> dict[str, float]:
    """Seconds per call of each part at this batch size (same data every call)."""
    n = sc.n
    rng = np.random.default_rng(0)
    p = sim.controller_params(sc)
    pose = rng.normal(size=(n, 3))
    z = rng.normal(size=(n, 3))
    th = pose[:, 2]
    obs = observer.init_observer(pose + 0.01)
    ls = learning.init_learner(rng.normal(size=(n, 6)), rng.normal(size=(n, 3, 2)))
    f = learning.phi_c(z)
    vs = vehicle.initial_state(np.vstack([pose, pose[:1]]))
    u = rng.normal(size=(n + 1, 2))
    out = {}

    def run(name, fn):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        out[name] = (time.perf_counter() - t0) / reps

    def obs_step():
        s, xi = observer.correct(obs, pose, p.observer, sc.dt_s)
        observer.predict(s, pose, u[:n], xi, p.observer, sc.dt_s)

    def learn_step():
        learning.update(ls, z, z, th, th, th, np.ones(n), p.learner, sc.dt_s, f, f)
        learning.actor(ls.w_a, z)

    run("observer", obs_step)
    run("learner", learn_step)
    run("plant", lambda: vehicle.step(vs, u, u, sc.dt_s))
    return out


def batch_costs(reps: int = 400) -> None:
    """µs per tick of n followers stepped one by one (n x step_one) against one batch (one
    thread, wall time, best of 3 rounds)."""
    from swarm_ctl.config import controller_params, initial_weights
    from swarm_ctl.core import controller

    sc = config.load(None, {"controller": {"preset": "policy_iteration"}})
    p = controller_params(sc, wire_float32=True)

    def per_call(n: int, fn) -> float:
        rng = np.random.default_rng(n)
        ids = np.array([1 + i % sc.n for i in range(n)])
        pose = rng.normal(scale=0.5, size=(n, 3))
        st = controller.init_state(ids, pose, *initial_weights(sc, ids, pose[:, 2]))
        nbr = rng.normal(size=(n, 2, 3))
        inputs = [controller.Inputs(pose=pose + rng.normal(scale=0.01, size=(n, 3)),
                                    nbr_pose=nbr, nbr_u=rng.normal(scale=0.3, size=(n, 2, 2)),
                                    nbr_weight=np.tile([[1.0, 0.5]], (n, 1)),
                                    nbr_follower=np.tile([[True, False]], (n, 1)))
                  for _ in range(reps)]  # fmt: skip
        best = math.inf
        for _ in range(3):  # best of 3: a loaded machine only ever adds
            t0 = time.perf_counter()
            for inp in inputs:
                st, _ = fn(st, inp, p)
            best = min(best, (time.perf_counter() - t0) / reps * 1e6)
        return best

    one = per_call(1, controller.step)
    print(f"step_one (batch of one, floats): {one:.0f} µs per call; load {os.getloadavg()[0]:.2f}")
    print(f"{'followers':>9} {'one by one µs':>14} {'one batch µs':>13} {'batch/one-by-one':>17}")
    for n in (1, 2, 3, 4, 8, 16):
        b = per_call(n, controller.step_batch)
        print(f"{n:>9} {n * one:>14.0f} {b:>13.0f} {b / (n * one):>17.2f}")


def paper_loop(repeat: int) -> None:
    """``swarm-ctl simulate configs/paper.toml``'s loop (12,000 steps of 3 followers, recorded,
    as the command runs it) ``repeat`` times: wall and CPU µs per step, each run and the
    medians, with the load (CPU time is what a loaded machine inflates least)."""
    sc = config.load(DEFAULT_CONFIG)
    wall, cpu = [], []
    print(f"{sc.name}: {sc.steps} steps x {sc.n} followers; load {os.getloadavg()[0]:.2f}")
    for i in range(repeat):
        res = sim.simulate(sc)
        wall.append(res.loop_s / sc.steps * 1e6)
        cpu.append(res.loop_cpu_s / sc.steps * 1e6)
        print(f"run {i + 1}: loop {res.loop_s:.3f} s, {wall[-1]:.1f} us/step wall, "
              f"{cpu[-1]:.1f} us/step CPU", flush=True)  # fmt: skip
    print(f"median of {repeat}: {np.median(wall):.1f} us/step wall, {np.median(cpu):.1f} us/step "
          f"CPU (min {min(cpu):.1f}); load {os.getloadavg()[0]:.2f}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--preset", choices=config.PRESETS, help="override the paper.toml preset")
    ap.add_argument("--batch", action="store_true", help="step_one against step_batch only")
    ap.add_argument("--paper", action="store_true", help="the paper's simulate loop only")
    ap.add_argument("--repeat", type=int, default=5, help="runs of --paper")
    args = ap.parse_args()
    if args.paper:
        paper_loop(args.repeat)
        return
    if args.batch:
        batch_costs()
        return
    preset = args.preset or scenario(3).preset
    print(f"reference simulation, {preset} preset, {args.steps} steps per size, no recording")
    print(f"{'N':>6} {'agent-steps/s':>15} {'us/step':>9} {'observer':>9} {'learner':>8} "
          f"{'plant':>6} {'rest':>6}")  # fmt: skip
    for n in (3, 100, 1000):
        sc = scenario(n, preset)
        res = sim.simulate(sc, steps=args.steps, record=False)
        per_step = res.loop_s / args.steps
        parts = time_parts(sc, max(200, args.steps // 4))
        share = {k: v / per_step for k, v in parts.items()}
        rest = 1 - sum(share.values())
        print(f"{n:>6} {args.steps * (n + 1) / res.loop_s:>15,.0f} {per_step * 1e6:>9.1f} "
              f"{share['observer']:>8.0%} {share['learner']:>8.0%} {share['plant']:>6.0%} "
              f"{rest:>6.0%}")  # fmt: skip


if __name__ == "__main__":
    main()
