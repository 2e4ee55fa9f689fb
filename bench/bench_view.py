"""The live view's cost and rate: a lock-step launch of configs/paper.toml without and with
``--view`` (and a headless Chromium watching the page).

Prints, per run, the control loop's real-time factor and the wall time; for the viewed run
the updates per second the browser painted (its acknowledged sequence numbers over the
flight) and whether ``trajectory.csv`` is byte-identical to the run without the view.
Run: python bench/bench_view.py [--duration S]. Needs Debian's chromium and playwright.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from swarm_ctl import config

REPO = Path(__file__).resolve().parents[1]
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip
SEQ = "() => Bokeh.documents[0].get_model_by_name('status').data"


def scenario(directory: Path, duration_s: float) -> Path:
    with open(REPO / "configs" / "paper.toml", "rb") as fh:
        d = config.merge(tomllib.load(fh), {"vehicle": {"altitude_m": 2.0},
                                            "timing": {"duration_s": duration_s}})  # fmt: skip
    path = directory / "bench_view.toml"
    path.write_text(config.dump_toml(d))
    return path


def run(sc: Path, out: Path, view: bool, offset: int) -> dict:
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(sc), "--out", str(out),
           "--port-offset", str(offset), "--no-figures"] + (["--view"] if view else [])  # fmt: skip
    t0 = time.monotonic()
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
    res: dict = {}
    if view:
        from playwright.sync_api import sync_playwright

        url = next(ln.split()[1] for ln in p.stdout if ln.startswith("view: "))
        with sync_playwright() as pw:
            b = pw.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
            page = b.new_page(viewport={"width": 1450, "height": 830})
            page.goto(url, timeout=60_000)
            samples = []  # (wall s, seq, sim s) while the swarm flies
            while p.poll() is None:
                try:
                    st = page.evaluate(SEQ)
                    samples.append((time.monotonic(), st["seq"][0], st["sim_t"][0]))
                except Exception:  # not loaded yet, or gone with the launcher at the end
                    pass
                page.wait_for_timeout(250)
            b.close()
        finite = [s for s in samples if s[2] == s[2]]  # sim_t is NaN before the first state
        end = max((s[2] for s in finite), default=0.0)
        flying = [s for s in finite if 0 < s[2] < end]
        res["samples"] = (len(samples), len(flying))
        if len(flying) > 1:
            (w0, q0, _), (w1, q1, _) = flying[0], flying[-1]
            res["updates_per_s"] = (q1 - q0) / (w1 - w0)
    p.wait()
    res["wall_s"] = time.monotonic() - t0
    m = __import__("json").loads((out / "metrics.json").read_text())
    res["rtf"] = m.get("real_time_factor")
    ag = m.get("agents", {}).values()
    res["missing_nbr_ticks"] = sum(a.get("missing_neighbour_ticks", 0) for a in ag)
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--keep", help="write the runs here (kept) instead of a temporary directory")
    a = ap.parse_args()
    print(f"load: {os.getloadavg()}")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(a.keep or tmp)
        sc = scenario(d, a.duration)
        plain = run(sc, d / "plain", False, 4200)
        viewed = run(sc, d / "view", True, 4300)
        same = (d / "plain" / "trajectory.csv").read_bytes() == (
            d / "view" / "trajectory.csv"
        ).read_bytes()
    print(f"without --view: loop RTF {plain['rtf']:.2f}x, wall {plain['wall_s']:.1f} s")
    print(f"with --view + Chromium: loop RTF {viewed['rtf']:.2f}x, wall {viewed['wall_s']:.1f} s, "
          f"{viewed.get('updates_per_s', float('nan')):.1f} updates/s painted "
          f"(samples {viewed.get('samples')})")  # fmt: skip
    print(f"trajectory.csv byte-identical with and without the view: {same} (ticks with a "
          f"neighbour missing: {plain['missing_nbr_ticks']} / {viewed['missing_nbr_ticks']})")  # fmt: skip
    print(f"load: {os.getloadavg()}")


if __name__ == "__main__":
    main()
