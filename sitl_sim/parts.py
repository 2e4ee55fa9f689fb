"""``SimVehicle`` as its mixins see it, for the type checker (nothing here runs).

``SimVehicle`` (sitl_sim.autopilot) is put together from mixins: ``Handlers``, ``Commands``,
``ModeMachine``, ``Guidance``, ``Missions``, ``Telemetry``, ``Fence``, ``Maintenance``. Each reads state that ``SimVehicle.__init__`` (or
another mixin's ``init_*``) sets and calls methods another mixin defines. ``VehicleParts``
declares that shared surface once: every mixin derives from it while type checking and from
``object`` at run time (a plain class with abstract methods rather than a ``Protocol``:
mypy takes ``self.x = ...`` in a class that names a Protocol as its base for a new
definition of ``x``, and then cannot type the reads before it)::

    if TYPE_CHECKING:
        from sitl_sim.parts import VehicleParts as _Vehicle
    else:
        _Vehicle = object

so the checker holds each ``self.x`` a mixin uses, and each definition ``SimVehicle`` and the
mixins give, to one declaration, while the classes (and their MRO) stay as they were.
State a single mixin keeps to itself (the mission microservice's) is declared there.
"""

from __future__ import annotations

from abc import abstractmethod
from collections import Counter, deque
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl_sim.config import SitlConfig, VehicleConfig
    from sitl_sim.core import SitlCore
    from sitl_sim.logs import LinkTlogs
    from sitl_sim.mav import Channel, Message
    from sitl_sim.mavftp import FtpServer
    from sitl_sim.personality import Personality
    from sitl_sim.streams import Streams
    from swarm_common.multicopter import MulticopterParams
    from swarm_common.rotorpy_plant import RotorpyVehicle
    from swarm_common.vehicle import VehicleLimits
    from swarm_common.wind import Wind

# a decoded multicopter setpoint: (position (east, north, up) m | None, velocity (east,
# north, up) m/s | None, yaw target (paper θ, rad) | None, yaw rate (paper w, rad/s))
McSetpoint = tuple[
    tuple[float, float, float] | None, tuple[float, float, float] | None, float | None, float
]


class VehicleParts:
    """The state and methods of one simulated autopilot that its mixins share."""

    # ---------------------------------------------------------------- SimVehicle.__init__
    index: int
    sysid: int
    compid: int
    cfg: SitlConfig
    vcfg: VehicleConfig
    sim: SitlCore
    p: Personality
    multicopter: bool
    rigid_body_frame: bool  # frame "rotorpy": the plant is rotorpy's quadrotor
    rigid_body: RotorpyVehicle | None  # frame "rotorpy", while airborne
    rigid_body_tick: int
    mc_params: MulticopterParams  # the multicopter plant's, from ``limits``
    auto_limits: VehicleLimits  # in the autonomous modes (AUTO_RULES)
    mc_auto_params: MulticopterParams
    auto_behaviours: frozenset[str]
    limits: VehicleLimits  # what the plant flies (the multicopter's: from the parameters)
    plant_params: frozenset[str]  # the parameters the limits follow
    channels: dict[str, Channel]
    streams: dict[str, Streams]
    outbox: dict[str, list[Message]]  # STATUSTEXT (and the like) queued for every link
    params: dict[str, float]
    param_types: dict[str, int]
    param_names: list[str]
    param_index: dict[str, int]
    lockstep: bool
    wind: Wind
    counters: Counter[str]
    tlog: LinkTlogs | None
    mode: str
    armed: bool
    alt_m: float
    alt_target_m: float
    climb_m_s: float
    energy_mah: float
    in_air: bool
    takeoff_active: bool
    vel_ctrl: bool
    rtl_landing: bool
    cmd: tuple[float, float]
    cmd_climb: float
    flown: tuple[float, float, float] | None
    sp: tuple[float, float, float] | None
    last_sp_us: int | None
    sp_times: deque[int]
    answered_tick: int
    misses: int
    dropped: bool
    epoch_tick: int | None
    last_k: int
    launch_xy: tuple[float, float]
    origin: tuple[float, float, float]  # the local frame's (lat deg, lon deg, alt m AMSL)
    home_alt_m: float  # home's altitude, m AMSL (DO_SET_HOME moves it with launch_xy)
    boot_ms: int  # the simulator's stamp at the last (re)boot (sitl_sim.maintenance)
    ftp: FtpServer  # MAVFTP sessions (served where personality.mavftp)

    @property
    @abstractmethod
    def behaviour(self) -> str: ...
    @property
    @abstractmethod
    def velocity_controlled(self) -> bool: ...
    @abstractmethod
    def _now_us(self) -> int: ...
    @abstractmethod
    def _pack(self, link: str, msg: Message) -> bytes: ...
    @abstractmethod
    def say(self, severity: int, key: str, **kw: object) -> None: ...
    @abstractmethod
    def say_text(self, severity: int, text: str) -> None: ...
    @abstractmethod
    def refresh_limits(self) -> None: ...
    @abstractmethod
    def plant_limits(self) -> tuple[VehicleLimits, MulticopterParams]: ...

    # ---------------------------------------------------------------- Guidance
    mc_vel: tuple[float, float]
    vel_sp: tuple[float, float] | None
    pos_sp: tuple[float, float] | None
    yaw_sp: float | None
    yaw_rate_sp: float
    yaw_max_rate: float | None
    speed_sp: float | None
    alt_sp: float | None
    hold_xy: tuple[float, float] | None
    pending_sp: McSetpoint | None

    @abstractmethod
    def pose(self) -> tuple[float, float, float]: ...
    @abstractmethod
    def global_to_paper(self, lat_deg: float, lon_deg: float) -> tuple[float, float]: ...
    @abstractmethod
    def setpoint_local(self, m: Message) -> bool | None: ...
    @abstractmethod
    def setpoint_global(self, m: Message) -> bool | None: ...
    @abstractmethod
    def setpoints_apply(self) -> bool: ...
    @abstractmethod
    def apply_setpoint(self, sp: McSetpoint) -> None: ...
    @abstractmethod
    def clear_targets(self) -> None: ...
    @abstractmethod
    def goto(self, x: float, y: float, alt: float | None) -> None: ...
    @abstractmethod
    def condition_yaw(
        self, angle_deg: float, rate_deg_s: float, direction: float, rel: float
    ) -> None: ...

    # ---------------------------------------------------------------- ModeMachine
    @abstractmethod
    def _arm_disarm(self, p1: float, p2: float) -> int: ...
    @abstractmethod
    def _do_set_mode(self, p1: float, p2: float, p3: float) -> int: ...
    @abstractmethod
    def _set_mode(self, mode: str | None) -> int: ...
    @abstractmethod
    def _enter_mode(self, mode: str) -> None: ...
    @abstractmethod
    def _takeoff(self, p7: float) -> int: ...
    @abstractmethod
    def _disarm(self) -> None: ...

    # ---------------------------------------------------------------- Fence
    fence_breached: int
    fence_breach_count: int
    fence_last_breach: tuple[float, float, float, float, int] | None

    @abstractmethod
    def fence_sys_status(self) -> tuple[bool, bool, bool]: ...

    # ---------------------------------------------------------------- Missions
    @abstractmethod
    def mission_startable(self) -> bool: ...
    @abstractmethod
    def set_mission_current(self, seq: int) -> bool: ...
    @abstractmethod
    def mission_begin(self, keep_seq: bool = False) -> None: ...
    @abstractmethod
    def mission_arrived(self) -> None: ...
    @abstractmethod
    def mission_landing(self) -> bool: ...
    @abstractmethod
    def mission_landed(self) -> None: ...
    @abstractmethod
    def mission_target(self) -> tuple[float, float] | None: ...
    @abstractmethod
    def item_accept_radius(self) -> float: ...
    @abstractmethod
    def mission_restart(self) -> None: ...
    @abstractmethod
    def init_guidance(self) -> None: ...
    @abstractmethod
    def init_fence(self) -> None: ...

    # ---------------------------------------------------------------- Telemetry, Handlers
    @abstractmethod
    def _message(self, name: str) -> Message | None: ...
    @abstractmethod
    def _param_value(self, name: str) -> Message: ...
    @abstractmethod
    def _local_to_global(self, north: float, east: float) -> tuple[int, int]: ...
    @abstractmethod
    def encode_param(self, name: str) -> float: ...
