"""Shared helpers of the SITL tests: a socket-free MAVLink client and flight flows."""

from __future__ import annotations

import math

from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M

VEL_YAWRATE = 1479  # 0x05C7: velocity + yaw rate


class Client:
    """A GCS / agent codec (sysid 255 by default) talking to one vehicle of a SitlCore."""

    def __init__(self, core: SitlCore, index: int = 0, link: str = "api", sysid: int = 255):
        self.core = core
        self.index = index
        self.link = link
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
        self.mav.robust_parsing = True
        self.target = index + 1

    def pack(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def decode(self, frames: list[bytes]) -> list:
        out = []
        for f in frames:
            out.extend(self.mav.parse_buffer(f) or [])
        return out

    def send_raw(self, data: bytes) -> list:
        if self.link == "gcs":
            return self.decode(self.core.handle_gcs(data))
        return self.decode(self.core.handle(self.index, data, self.link))

    def send(self, msg) -> list:
        return self.send_raw(self.pack(msg))

    def command(self, cmd: int, *params: float, target: int | None = None):
        p = [*params, *([0.0] * (7 - len(params)))]
        tgt = self.target if target is None else target
        replies = self.send(M.MAVLink_command_long_message(tgt, 1, cmd, 0, *p))
        acks = [r for r in replies if r.get_type() == "COMMAND_ACK"]
        return (acks[0].result if acks else None), replies

    def setpoint(
        self,
        vx,
        vy=0.0,
        vz=0.0,
        yaw_rate=0.0,
        frame=M.MAV_FRAME_BODY_NED,
        mask=VEL_YAWRATE,
        stamp=None,
        target=None,
    ):
        stamp = self.core.stamp_ms if stamp is None else stamp
        tgt = self.target if target is None else target
        return self.send(
            M.MAVLink_set_position_target_local_ned_message(
                stamp, tgt, 1, frame, mask, 0, 0, 0, vx, vy, vz, 0, 0, 0, 0, yaw_rate
            )
        )

    def telemetry(self) -> list:
        api, gcs = self.core.telemetry()
        return self.decode(gcs if self.link == "gcs" else api[self.index])


def run_until(core: SitlCore, cond, max_ticks: int = 100_000) -> int:
    """Advance the core until cond() holds; returns ticks used (raises if never)."""
    for k in range(max_ticks):
        if cond():
            return k
        core.telemetry()
        core.advance()
    raise AssertionError("condition not reached")


def ardupilot_airborne(core: SitlCore, index: int = 0, alt: float = 1.0) -> Client:
    c = Client(core, index)
    assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)[0] == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == M.MAV_RESULT_ACCEPTED
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)[0] == M.MAV_RESULT_ACCEPTED
    v = core.vehicles[index]
    run_until(core, lambda: not v.takeoff_active)
    return c


def px4_airborne(core: SitlCore, index: int = 0, alt: float = 1.0) -> Client:
    c = Client(core, index)
    v = core.vehicles[index]
    v.params["MIS_TAKEOFF_ALT"] = alt
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == M.MAV_RESULT_ACCEPTED
    nan = math.nan
    res = c.command(M.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan)[0]
    assert res == M.MAV_RESULT_ACCEPTED
    run_until(core, lambda: v.mode == "AUTO.LOITER" and v.in_air)
    return c


def px4_offboard(core: SitlCore, index: int = 0, alt: float = 1.0) -> Client:
    c = px4_airborne(core, index, alt)
    for _ in range(100):  # stream for 0.5 s of sim time
        c.setpoint(0.0)
        core.telemetry()
        core.advance()
    res = c.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0)[0]
    assert res == M.MAV_RESULT_ACCEPTED
    return c


def lockstep_config(n: int = 1, personality: str = "ardupilot", **kw) -> SitlConfig:
    kw.setdefault("gcs_enabled", True)
    kw.setdefault("clock", "lockstep")
    kw.setdefault("frame", "unicycle")  # the paper's plant: the parity tests' model
    kw.setdefault("start_unix_s", 1_700_000_000.0)
    return SitlConfig.fleet(n, personality=personality, **kw)


class UdpVehicle:
    """One lock-step vehicle of a real ``Sitl`` flown over loopback UDP by pymavlink, as an
    agent flies it: ``with UdpVehicle(personality, **cfg) as uv: uv.airborne(); uv.step(...)``.

    ``param_set`` checks the PARAM_VALUE echo; ``steps`` answers each tick's telemetry with a
    velocity setpoint stamped for it and returns the received LOCAL_POSITION_NED messages (and
    ATTITUDE yaw / yawspeed) of those ticks.
    """

    def __init__(self, personality: str, **cfg):
        from pymavlink import mavutil

        from sitl_sim.server import Sitl

        self.personality = personality
        self.conn = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=255, source_component=190
        )
        port = self.conn.port.getsockname()[1]
        cfg.setdefault("clock", "lockstep")
        cfg.setdefault("lockstep_timeout_s", 10.0)  # a busy machine must not skip ticks
        cfg.setdefault("start_unix_s", 1_700_000_000.0)
        self.cfg = SitlConfig.fleet(
            1, personality, api_local_port_base=0, api_remote_port_base=port, gcs_enabled=False,
            **cfg,
        )  # fmt: skip
        self.sitl = Sitl(self.cfg)
        self.held: list = []  # tick samples received while waiting for something else

    def __enter__(self):
        self.sitl.start()
        assert self.conn.wait_heartbeat(timeout=5) is not None
        return self

    def __exit__(self, *exc):
        self.sitl.stop()
        self.conn.close()
        assert self.sitl.error is None

    _SAMPLE = ("LOCAL_POSITION_NED", "ATTITUDE")

    def _recv(self, kind: str, blocking: bool = True):
        """The next ``kind`` message; the tick samples that arrive meanwhile are kept for
        ``steps`` (in lock-step the clock waits for the answer to the newest one)."""
        while True:
            m = self.conn.recv_match(
                type=[kind, *self._SAMPLE], blocking=blocking, timeout=5 if blocking else None
            )
            if m is None or m.get_type() == kind:
                return m
            self.held.append(m)

    def _lpn(self):
        """The next LOCAL_POSITION_NED (held ones first)."""
        while self.held:
            m = self.held.pop(0)
            if m.get_type() == "LOCAL_POSITION_NED":
                return m
        m = self.conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        assert m is not None
        return m

    def cmd(self, command: int, *p: float) -> int:
        p = (*p, *([0.0] * (7 - len(p))))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        while True:
            m = self._recv("COMMAND_ACK")
            assert m is not None, f"no COMMAND_ACK for {command}"
            if m.command == command:
                return m.result

    def param_set(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32) -> float:
        """PARAM_SET, and the PARAM_VALUE echo's value (asserted equal, as a float32)."""
        self.conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
        while True:
            pv = self._recv("PARAM_VALUE")
            assert pv is not None, f"no PARAM_VALUE for {name}"
            if pv.param_id == name:
                break
        import struct

        assert pv.param_value == struct.unpack("<f", struct.pack("<f", value))[0]
        return pv.param_value

    def setpoint(self, stamp: int, vn: float = 0.0, ve: float = 0.0, yaw_rate: float = 0.0):
        """LOCAL_NED velocity (north, east, m/s) + yaw rate (rad/s, cw) for tick ``stamp``."""
        self.conn.mav.set_position_target_local_ned_send(
            stamp, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_YAWRATE, 0, 0, 0, vn, ve, 0, 0, 0, 0, 0,
            yaw_rate,
        )  # fmt: skip

    def airborne(self, alt: float = 0.5) -> None:
        """Take off to ``alt`` m and switch to velocity control (GUIDED / OFFBOARD)."""
        for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
            assert self.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 5000) == 0
        if self.personality == "ardupilot":
            assert self.cmd(M.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            assert self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == 0
        else:
            self.param_set("MIS_TAKEOFF_ALT", alt)
            assert self.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert self.cmd(M.MAV_CMD_NAV_TAKEOFF, *([math.nan] * 7)) == 0
        while True:  # climb (wall-clock pace: nobody is under velocity control yet)
            m = self._lpn()
            if m.z <= -alt + 1e-3:
                break
        if self.personality == "px4":
            for _ in range(40):  # stream setpoints before asking for OFFBOARD (PX4's rule)
                self.setpoint(self._lpn().time_boot_ms)
            assert self.cmd(M.MAV_CMD_DO_SET_MODE, 129, 6) == 0

    def steps(self, n: int, vn: float = 0.0, ve: float = 0.0, yaw_rate: float = 0.0):
        """Answer ``n`` lock-step ticks with the same setpoint: [(LOCAL_POSITION_NED, yaw,
        yawspeed)] of those ticks, in order (the first is the state the setpoint acts on).
        In lock-step one tick's sample is in flight at a time; samples queued before (the
        clock runs free until velocity control starts) are skipped for the newest."""
        out = []
        att: dict[int, tuple[float, float]] = {}
        types = ["LOCAL_POSITION_NED", "ATTITUDE"]
        while len(out) < n:
            if self.held:
                m = self.held.pop(0)
            else:
                m = self.conn.recv_match(type=types, blocking=True, timeout=5)
            assert m is not None
            latest = None
            while m is not None:  # answer only the newest tick: samples queued while the
                if m.get_type() == "ATTITUDE":  # clock ran free (before velocity control)
                    att[m.time_boot_ms] = (m.yaw, m.yawspeed)  # are stale, and a setpoint
                else:  # stamped for one of them would be dropped and the tick time out
                    latest = m
                m = (
                    self.held.pop(0)
                    if self.held
                    else self.conn.recv_match(type=types, blocking=False)
                )
            if latest is None:
                continue
            out.append(latest)
            self.setpoint(latest.time_boot_ms, vn, ve, yaw_rate)
        nan2 = (math.nan, math.nan)  # a tick whose ATTITUDE has not arrived yet
        return [(m, *att.get(m.time_boot_ms, nan2)) for m in out]
