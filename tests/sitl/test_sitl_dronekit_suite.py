"""DroneKit's own SITL suite (``dronekit/test/sitl`` of the dronekit2 sdist on PyPI), the tests
its authors run against ArduCopter SITL, run against plain ``sitl-sim`` (ArduPilot
personality, free-running clock): every test passes (``EXPECTED_FAIL`` would name any that
cannot, with the reason).

One ``sitl-sim`` process serves ``GROUPS`` vehicles; each group of the suite's test files runs
in its own pytest process against its own vehicle, so the groups run side by side (the suite
mostly waits on its own sleeps and timeouts). Within a group the files run in the suite's
order against one vehicle, as they run against one ArduCopter SITL. The sdist is downloaded
once (``pip download``) into the pytest cache, or a temporary directory without one; where it
cannot be had (no network, no pip) the test skips, saying so.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SDIST = "dronekit2==3.0.0"
SUITE = "dronekit/test/sitl"
# the suite's files (or tests), grouped so that each group's sleeps and timeouts add up to
# about the same time (measured: test_timeout.py's two tests 20 s each, test_waypoints.py
# 25 s, test_goto.py 13 s, test_115.py 10 s, the rest 1-7 s)
GROUPS = (
    ("test_12.py", "test_earlyattrs.py", "test_state.py", "test_timeout.py::test_timeout",
     "test_vehicleclass.py"),
    ("test_mode_settings.py", "test_parameters.py", "test_simpledemo.py",
     "test_timeout.py::test_timeout_empty"),
    ("test_waypoints.py",),
    ("test_110.py", "test_goto.py", "test_locations.py", "test_mavlink.py"),
    ("test_115.py", "test_capability_and_version.py", "test_channels.py", "test_errprinter.py",
     "test_modeavailable.py", "test_reboot.py", "test_zz_sensor_calibration.py"),
)  # fmt: skip
# test -> why it cannot pass against sitl-sim (none: all 33 pass since MAVFTP is served)
EXPECTED_FAIL: dict[str, str] = {}
EXPECTED_TESTS = 33


def _sdist_dir(cache_root: Path) -> Path:
    """The unpacked sdist, downloaded on first use; skips with pip's reason if it cannot be."""
    dest = cache_root / "dronekit2-3.0.0"
    if (dest / SUITE).is_dir():
        return dest
    cache_root.mkdir(parents=True, exist_ok=True)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "pip", "download", SDIST, "--no-binary", ":all:",
             "--no-deps", "-d", str(cache_root)],
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot download the {SDIST} sdist: {exc}")
    archives = sorted(cache_root.glob("dronekit2-3.0.0.tar.gz"))
    if proc.returncode != 0 or not archives:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"cannot download the {SDIST} sdist: {last}")
    with tarfile.open(archives[0]) as tar:
        tar.extractall(cache_root, filter="data")
    return dest


def _free_udp_ports(n: int) -> list[int]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _config(path: Path, ports: list[int]) -> None:
    """A sitl-sim config: one ArduPilot vehicle per group sending to that group's port."""
    vehicles = "".join(
        f'[[sitl.vehicle]]\npersonality = "ardupilot"\napi_remote_port = {p}\n' for p in ports
    )
    path.write_text(
        "[sitl]\n[sitl.ports]\napi_local_base = 0\ngcs = false\n" + vehicles, encoding="utf-8"
    )


@pytest.mark.timeout(400)
def test_dronekits_own_sitl_suite_passes_against_sitl_sim(request, tmp_path):
    pytest.importorskip("dronekit", reason="dronekit2 not installed (pip install dronekit2)")
    cache = getattr(request.config, "cache", None)
    root = Path(cache.mkdir("dronekit2-sdist")) if cache else Path(tempfile.gettempdir())
    sdist = _sdist_dir(root / "swarm-ctl-dronekit2" if not cache else root)
    files = {p.name for p in (sdist / SUITE).glob("test_*.py")}
    assert files == {f.split("::")[0] for g in GROUPS for f in g}, files  # premise: all grouped
    ports = _free_udp_ports(len(GROUPS))
    cfg = tmp_path / "sitl.toml"
    _config(cfg, ports)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", str(cfg)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    t0 = time.monotonic()
    runs = []
    try:
        assert sitl.stdout is not None
        sitl.stdout.readline()  # the banner: it is bound and running
        for i, (group, port) in enumerate(zip(GROUPS, ports, strict=True)):
            xml = tmp_path / f"group{i}.xml"
            cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-p", "no:xdist",
                   "-q", "--timeout", "120", f"--junitxml={xml}",
                   *[f"{SUITE}/{f}" for f in group]]  # fmt: skip
            genv = {**env, "DRONEKIT_TEST_CONNECTION": f"udp:127.0.0.1:{port}"}
            genv["PYTHONPATH"] = str(sdist)  # the suite's own copy of dronekit
            runs.append((xml, subprocess.Popen(cmd, cwd=sdist, env=genv, text=True,
                                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)))  # fmt: skip
        logs = [p.communicate(timeout=360)[0] for _, p in runs]
    finally:
        for _, p in runs:
            p.kill()
        sitl.terminate()
        sitl.wait(timeout=20)
    wall = time.monotonic() - t0
    outcomes: dict[str, str] = {}
    group_s = []
    for xml, _ in runs:
        assert xml.exists(), "\n".join(log[-3000:] for log in logs)  # the group ran
        root = ET.parse(xml).getroot()
        group_s.append(sum(float(c.get("time", 0)) for c in root.iter("testcase")))
        for case in root.iter("testcase"):
            name = f"{case.get('classname', '').rsplit('.', 1)[-1]}.py::{case.get('name')}"
            bad = case.find("failure") is not None or case.find("error") is not None
            outcomes[name] = "skipped" if case.find("skipped") is not None else (
                "failed" if bad else "passed")  # fmt: skip
    failed = {n for n, o in outcomes.items() if o != "passed"}
    print(f"DroneKit SITL suite: {len(outcomes) - len(failed)} passed, {len(failed)} not, "
          f"{wall:.1f} s wall in {len(GROUPS)} groups of {', '.join(f'{t:.0f}' for t in group_s)} s")  # fmt: skip
    assert len(outcomes) == EXPECTED_TESTS, (sorted(outcomes), logs)  # premise: all ran
    assert failed == set(EXPECTED_FAIL), "\n".join(log[-3000:] for log in logs)
