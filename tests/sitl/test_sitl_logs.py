""".tlog written by the simulator is read back by pymavlink intact; plant CSV; kill -9."""

from __future__ import annotations

import csv
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from pymavlink import mavutil
from sitl_testlib import Client, lockstep_config

from sitl_sim.core import SitlCore
from sitl_sim.logs import PLANT_COLUMNS
from sitl_sim.mav import M

ROOT = Path(__file__).resolve().parents[2]


def _read_tlog(path):
    log = mavutil.mavlink_connection(str(path))
    got, stamps = [], []
    while (m := log.recv_match()) is not None:
        got.append(bytes(m.get_msgbuf()))
        stamps.append(m._timestamp)
    log.close()
    return got, stamps


def test_tlog_roundtrip_every_message_intact_one_file_per_link(tmp_path):
    """Each link's frames in its own file, in order, and each file's outgoing sequence
    numbers consecutive (what mavloss.py checks: mixing two links' counters read as loss)."""
    core = SitlCore(lockstep_config(1, log_dir=str(tmp_path), tlog_timestamps="sim"))
    c = Client(core)
    expected: list[bytes] = []
    expected_gcs: list[bytes] = []

    def send(msg):
        frame = c.pack(msg)
        expected.append(frame)
        replies = core.handle(0, frame)
        expected.extend(replies)

    send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0))
    send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    send(M.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 1.0))
    for _ in range(100):
        api, gcs = core.telemetry()
        expected.extend(api[0])
        expected_gcs.extend(gcs)
        send(
            M.MAVLink_set_position_target_local_ned_message(
                core.stamp_ms, 1, 1, 8, 1479, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.1
            )
        )
        core.advance()
    core.close()
    got, stamps = _read_tlog(tmp_path / "vehicle1.tlog")
    assert got == expected
    assert len({bytes(g[7:10]) for g in got}) >= 5  # several message types
    assert stamps == sorted(stamps) and abs(stamps[0] - 1_700_000_000.0) < 1.0
    got_gcs, _ = _read_tlog(tmp_path / "gcs_vehicle1.tlog")
    assert got_gcs == expected_gcs and len(got_gcs) > 10
    for frames in (got, got_gcs):
        seqs = [f[4] for f in frames if f[5] == 1]  # the vehicle's own frames (sysid 1)
        gaps = [(b - a) % 256 for a, b in itertools.pairwise(seqs)]
        assert set(gaps) == {1}, "a gap mavloss would count"


def test_plant_csv_full_precision(tmp_path):
    core = SitlCore(lockstep_config(1, log_dir=str(tmp_path)))
    c = Client(core)
    c.command(176, 1, 4)
    c.command(400, 1)
    c.command(22, 0, 0, 0, 0, 0, 0, 1.0)
    while core.vehicles[0].takeoff_active:  # climb first: a setpoint would end the takeoff
        core.advance()
    poses = []
    for _ in range(150):
        poses.append(core.state.pose[0].copy())
        c.setpoint(0.3, yaw_rate=0.2)
        core.advance()
    core.close()
    with (tmp_path / "plant.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    rows = rows[-150:]
    assert tuple(rows[0]) == PLANT_COLUMNS
    for row, pose in zip(rows, poses, strict=True):
        assert float(row["x_m"]) == pose[0] and float(row["theta_rad"]) == pose[2]
    assert float(rows[-1]["w_cmd_rad_s"]) == -0.20000000298023224  # float32 on the wire


def test_kill_9_leaves_complete_records(tmp_path):
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # where telemetry goes
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    cfg = tmp_path / "sitl.toml"
    cfg.write_text(
        f"[sitl]\ncount = 2\nlog_dir = '{tmp_path / 'logs'}'\n[sitl.ports]\n"
        f"api_local_base = 0\napi_remote_base = {port}\ngcs = false\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", str(cfg)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    plant = tmp_path / "logs" / "plant.csv"
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if plant.exists() and plant.read_text().count("\n") > 100:
                break
            time.sleep(0.02)  # polling a file written by another process
        else:
            raise AssertionError("plant log did not grow")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        sink.close()
    text = plant.read_text()
    assert text.endswith("\n")
    lines = text.splitlines()
    assert all(line.count(",") == len(PLANT_COLUMNS) - 1 for line in lines)
    log = mavutil.mavlink_connection(str(tmp_path / "logs" / "vehicle1.tlog"))
    n = 0
    while log.recv_match() is not None:
        n += 1
    assert n > 0


def test_cli_sigterm_closes_cleanly(tmp_path):
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    port = sink.getsockname()[1]
    cfg = tmp_path / "sitl.toml"
    cfg.write_text(
        f"[sitl]\npersonality = 'px4'\nlog_dir = '{tmp_path / 'l'}'\n[sitl.ports]\n"
        f"api_local_base = 0\napi_remote_base = {port}\ngcs_local = 0\ngcs_remote = {port}\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl_sim", str(cfg), "--realtime"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        first = proc.stdout.readline()
        assert first.startswith("sitl-sim: 1 vehicle(s), clock free 1x real time")
        sink.settimeout(10)
        sink.recvfrom(1024)  # the vehicle is live
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        proc.kill()
        sink.close()
    assert proc.returncode == 0, err
    assert "stopped" in out and "Traceback" not in err
    stats = json.loads(out.split("sitl-sim: stopped ", 1)[1].splitlines()[0])
    loop = stats["loop"]  # the loop's own cost, for benches
    assert loop["ticks"] == stats["tick"] and loop["cpu_s"] >= 0 and loop["wall_s"] >= 0
    assert (tmp_path / "l" / "plant.csv").read_text().endswith("\n")
