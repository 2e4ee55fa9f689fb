"""The live view in a real browser: ``swarm-ctl launch --view`` watched by headless Chromium.

The page must come from 127.0.0.1 only (no CDN), show every vehicle moving and the error
traces growing while the swarm flies, and the run must stay bit-identical to the reference
simulation (the viewer is a passive subscriber).
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from swarm_ctl import config, sim
from swarm_ctl.launch import merge

pytestmark = pytest.mark.timeout(180)

REPO = Path(__file__).resolve().parents[2]
# a flight longer than the test needs: the test stops the launcher (Ctrl-C) once it has seen
# the page live, so a slow browser on a loaded machine cannot miss the flight
FAST = {"vehicle": {"altitude_m": 2.0}, "swarm": {"start_s": 6.0}, "timing": {"duration_s": 60.0}}

# what the page plots, read from BokehJS's documents (the data sources are named)
SNAPSHOT_JS = """(n) => {
  const doc = Bokeh.documents[0];
  const v = doc.get_model_by_name('vehicles').data;
  const out = {x: Array.from(v.x), y: Array.from(v.y), ids: Array.from(v.id), err: [], dist: [],
               edges: Array.from(doc.get_model_by_name('edges').data.status),
               status: doc.get_model_by_name('status').data.text[0]};
  for (let i = 1; i <= n; i++) {
    out.err.push(doc.get_model_by_name('follower' + i).data.t.length);
    out.dist.push(doc.get_model_by_name('dist' + i).data.t.length);
  }
  return out;
}"""

READY_JS = """(n) => {
  if (!window.Bokeh || Bokeh.documents.length === 0) return false;
  const doc = Bokeh.documents[0];
  const v = doc.get_model_by_name('vehicles');
  const f = doc.get_model_by_name('follower1');
  return v !== null && v.data.x.length === n + 1 && f !== null && f.data.t.length > 0;
}"""

# every vehicle moved and every follower's error trace grew since the snapshot
MOVED_JS = """([n, s]) => {
  const doc = Bokeh.documents[0];
  const v = doc.get_model_by_name('vehicles').data;
  if (v.x.length !== n + 1) return false;
  for (let i = 0; i <= n; i++) {
    if (Math.hypot(v.x[i] - s.x[i], v.y[i] - s.y[i]) < 0.05) return false;
  }
  for (let i = 1; i <= n; i++) {
    if (doc.get_model_by_name('follower' + i).data.t.length < s.err[i - 1] + 5) return false;
  }
  return true;
}"""

SEQ_JS = "() => Bokeh.documents[0].get_model_by_name('status').data.seq[0]"


def _scenario(tmp_path: Path) -> Path:
    with open(REPO / "configs" / "paper.toml", "rb") as fh:
        data = config.merge(tomllib.load(fh), FAST)
    path = tmp_path / "fast.toml"
    path.write_text(config.dump_toml(data))
    return path


def _lines(stream, q: queue.Queue) -> None:
    for ln in stream:
        q.put(ln)
    q.put(None)


def test_launch_view_shows_the_swarm_moving_in_chromium(tmp_path, port_offset, browser):
    """A lock-step launch with --view: the URL line, a page served by 127.0.0.1 only, N + 1
    markers that move, error and disturbance traces that grow, a screenshot; afterwards the
    run equals the reference bit for bit."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "swarm_ctl", "launch", str(_scenario(tmp_path)), "--out",
           str(out), "--view", "--port-offset", str(port_offset), "--no-figures",
           "--agents-per-process", "1"]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    err = open(tmp_path / "launch.stderr", "w")  # noqa: SIM115
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    q: queue.Queue = queue.Queue()
    threading.Thread(target=_lines, args=(proc.stdout, q), daemon=True).start()
    stdout: list[str] = []
    try:
        url = None
        deadline = time.monotonic() + 40
        while url is None and time.monotonic() < deadline:
            ln = q.get(timeout=max(0.1, deadline - time.monotonic()))
            if ln is None:
                break
            stdout.append(ln)
            m = re.fullmatch(r"view: (http://127\.0\.0\.1:\d+/)\n", ln)
            if m:
                url = m.group(1)
        assert url, (
            f"no view line; stdout {stdout}, stderr {(tmp_path / 'launch.stderr').read_text()}"
        )

        n = 3
        page = browser.new_page(viewport={"width": 1450, "height": 830})
        offsite: list[str] = []

        def route(r):
            if r.request.url.startswith(url):
                r.continue_()
            else:
                offsite.append(r.request.url)
                r.abort()

        page.route("**/*", route)
        t0 = time.monotonic()
        page.goto(url, timeout=40_000)
        t_load = time.monotonic() - t0
        page.wait_for_function(READY_JS, arg=n, polling=100, timeout=40_000)
        t_ready = time.monotonic() - t0
        first = page.evaluate(SNAPSHOT_JS, n)
        assert first["ids"] == ["0", "1", "2", "3"]
        try:
            page.wait_for_function(MOVED_JS, arg=[n, first], polling=100, timeout=40_000)
        except Exception:
            page.screenshot(path=str(tmp_path / "timeout.png"))
            print("at timeout:", first, page.evaluate(SNAPSHOT_JS, n))
            raise
        t_moved = time.monotonic() - t0
        # five more updates pushed (no reload); the rate is printed, not asserted (busy machine)
        seq0, t1 = page.evaluate(SEQ_JS), time.monotonic()
        page.wait_for_function(f"() => ({SEQ_JS})() >= {seq0 + 5}", polling=50, timeout=40_000)
        updates, window_s = page.evaluate(SEQ_JS) - seq0, time.monotonic() - t1
        later = page.evaluate(SNAPSHOT_JS, n)
        page.screenshot(path=str(tmp_path / "view.png"))
        shot = os.environ.get("SWARM_CTL_VIEW_SCREENSHOT")
        if shot:
            page.screenshot(path=shot)
        print(f"view: page loaded {t_load:.1f} s, data {t_ready:.1f} s, moved {t_moved:.1f} s; "
              f"{updates} updates in {window_s:.2f} s "
              f"({updates / window_s:.1f}/s); status: {later['status']}")  # fmt: skip
        assert offsite == []  # BokehJS and everything else came from the view's own server
        assert all(b > a for a, b in zip(first["err"], later["err"], strict=True))
        assert all(c > 0 for c in later["dist"])  # the injected d, from the plant log
        assert len(later["edges"]) == 4 and set(later["edges"]) <= {"ok", "stale", "missing"}
        assert re.match(r"sim time \d+\.\d\d s / 60 s   ·   RTF \d", later["status"]), later[
            "status"
        ]
        assert (tmp_path / "view.png").stat().st_size > 10_000
        proc.send_signal(signal.SIGINT)  # Ctrl-C: the launcher stops the view and the swarm
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        err.close()
    log = (tmp_path / "launch.stderr").read_text()
    assert rc == 130 and "interrupted" in log, log  # Ctrl-C: the swarm landed, then stopped
    codes = json.loads((out / "processes.json").read_text())["exit_codes"]
    assert set(codes) == {"view", "router", "sitl", "agent0", "agent1", "agent2", "agent3"}, codes
    assert all(c is not None for c in codes.values())  # every child, the view too, was stopped
    # the viewer changed nothing: every step flown equals the reference's, bit for bit
    sc = config.load(out / "scenario.toml")
    got = merge(sc, out, interrupted=True)  # cut at the last tick every agent flew
    k = got.pose.shape[0]
    assert k >= 100 and np.isfinite(got.pose).all(), k
    ref = sim.simulate(config.load(out / "scenario.toml", {"timing": {"duration_s": k * sc.dt_s}}),
                       wire_float32=True)  # fmt: skip
    assert ref.pose.shape[0] == k
    assert np.array_equal(got.pose, ref.pose) and np.array_equal(got.d_hat, ref.d_hat)
    assert np.array_equal(got.e, ref.e, equal_nan=True)


def test_replay_page_follows_its_time_slider_in_chromium(tmp_path, browser, monkeypatch):
    """``swarm-ctl view RUN_DIR``'s page: moving the slider (a browser-side change, sent to
    the server) cuts every plotted series at that time and puts the markers there. Bokeh's
    own setting asks for the CDN here: the page must still load everything from the view."""
    monkeypatch.setenv("BOKEH_RESOURCES", "cdn")
    from swarm_ctl.cli import simulate_main
    from swarm_ctl.view.replay import load_run
    from swarm_ctl.view.server import ViewServer

    simulate_main(None, tmp_path, duration_s=4.0, figures=False, progress=False)
    model = load_run(tmp_path)
    srv = ViewServer(model, 0)
    url = srv.start()
    try:
        page = browser.new_page(viewport={"width": 1450, "height": 830})
        loaded: list[str] = []
        page.on("request", lambda r: loaded.append(r.url))
        page.goto(url, timeout=40_000)
        page.wait_for_function(READY_JS, arg=3, polling=100, timeout=40_000)
        assert all(u.startswith(url) or u.startswith("ws://127.0.0.1") for u in loaded), loaded
        paths = [u.split("?")[0].removeprefix(url) for u in loaded]
        scripts = [u for u in paths if u.endswith(".js")]
        assert scripts == ["static/js/bokeh.min.js", "static/js/bokeh-widgets.min.js"], scripts
        full = page.evaluate(SNAPSHOT_JS, 3)
        assert full["err"] == [len(model.follower[a]) for a in (1, 2, 3)] == [40, 40, 40]
        assert full["status"].startswith("sim time 3.95 s / 4 s   ·   replay")
        page.evaluate("() => { Bokeh.documents[0].get_model_by_name('time').value = 1.5; }")
        page.wait_for_function("() => Bokeh.documents[0].get_model_by_name('follower1')"
                               ".data.t.length === 16", polling=50, timeout=20_000)  # fmt: skip
        cut = page.evaluate(SNAPSHOT_JS, 3)
        assert cut["err"] == [16, 16, 16] and cut["status"].startswith("sim time 1.50 s")
        i = model.trail[2].count_until(1.5) - 1
        assert cut["x"][2] == model.trail[2].data["x"][i] != full["x"][2]
        # ▶ play: the server moves the slider on in simulated-time steps (10 frames/s)
        page.get_by_role("button", name="▶ play").click()
        page.wait_for_function("() => Bokeh.documents[0].get_model_by_name('follower1')"
                               ".data.t.length >= 20", polling=50, timeout=30_000)  # fmt: skip
        assert page.evaluate("() => Bokeh.documents[0].get_model_by_name('time').value") > 1.9
        page.screenshot(path=str(tmp_path / "replay.png"))
    finally:
        srv.stop()
