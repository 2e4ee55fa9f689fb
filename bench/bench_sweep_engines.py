"""Dask vs Ray for ``swarm-ctl sweep``: cluster start-up, per-task overhead, a 12-configuration
sweep (docs/learning.md §5 has the figures and the choice).

Run: python bench/bench_sweep_engines.py dask|ray|serial [--workers 2]
The sweep: configs/paper.toml, 20 s, 4 seeded trials per configuration, the grid
init ∈ {riccati, own_value, zero} × learning on/off × feed-forward ∈ {neighbours, leader}, one
task per configuration (``sweep.run_one``, as ``swarm-ctl sweep`` submits them). Ray is not a
dependency of swarm-ctl: ``pip install ray`` to measure it.
"""

from __future__ import annotations

import argparse
import itertools
import os
import subprocess
import time

CONFIGS = [
    (
        f"{init},{'on' if on else 'off'},{ff}",
        {
            "learning": {"init": init, "enabled": on, "feedforward": ff},
            "timing": {"duration_s": 20.0},
        },
    )
    for init, on, ff in itertools.product(
        ("riccati", "own_value", "zero"), (True, False), ("neighbours", "leader")
    )
]


def trivial(x: int) -> int:
    """The smallest task: its round trip is the engine's per-task overhead."""
    return x


def run_cfg(name: str, over: dict) -> tuple[str, float]:
    """One configuration of the sweep (4 trials in one batch)."""
    from swarm_ctl import sweep

    r = sweep.run_one(None, name, over, 4)
    return name, r["rows"][0]["J_undisc"]


def bench_dask(workers: int) -> tuple[float, float, float, float]:
    from dask.distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, host="127.0.0.1")  # fmt: skip
    client = Client(cluster)
    client.submit(trivial, 0, pure=False).result()
    start = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        for i in range(200):
            client.submit(trivial, i, pure=False).result()
        rtt = (time.perf_counter() - t0) / 200
        t0 = time.perf_counter()
        client.gather([client.submit(trivial, i, pure=False) for i in range(1000)])
        queued = (time.perf_counter() - t0) / 1000
        t0 = time.perf_counter()
        client.gather([client.submit(run_cfg, n, o, pure=False) for n, o in CONFIGS])
        sweep_s = time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()
    return start, rtt, queued, sweep_s


def bench_ray(workers: int) -> tuple[float, float, float, float]:
    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.environ.get("PYTHONPATH", "")}})  # fmt: skip
    rt, rc = ray.remote(trivial), ray.remote(run_cfg)
    ray.get(rt.remote(0))
    start = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        for i in range(200):
            ray.get(rt.remote(i))
        rtt = (time.perf_counter() - t0) / 200
        t0 = time.perf_counter()
        ray.get([rt.remote(i) for i in range(1000)])
        queued = (time.perf_counter() - t0) / 1000
        t0 = time.perf_counter()
        ray.get([rc.remote(n, o) for n, o in CONFIGS])
        sweep_s = time.perf_counter() - t0
    finally:
        ray.shutdown()
    return start, rtt, queued, sweep_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("engine", choices=("dask", "ray", "serial"))
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"before: {load}")
    if args.engine == "serial":
        t0 = time.perf_counter()
        for n, o in CONFIGS:
            run_cfg(n, o)
        print(f"serial: 12-configuration sweep {time.perf_counter() - t0:.1f} s")
    else:
        if args.engine == "ray":
            try:
                import ray  # noqa: F401
            except ImportError:
                raise SystemExit("ray is not installed (pip install ray)") from None
        fn = bench_dask if args.engine == "dask" else bench_ray
        start, rtt, queued, sweep_s = fn(args.workers)
        print(f"{args.engine} ({args.workers} workers): start-up {start:.2f} s, round trip of a "
              f"trivial task {rtt * 1e3:.2f} ms, 1000 queued trivial tasks {queued * 1e3:.2f} "
              f"ms/task, 12-configuration sweep {sweep_s:.1f} s")  # fmt: skip
    load = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    print(f"after:  {load}")


if __name__ == "__main__":
    main()
