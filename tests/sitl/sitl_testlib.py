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
