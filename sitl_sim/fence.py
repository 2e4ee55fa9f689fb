"""The geofence of one autopilot: its parameters, the uploaded fence, breach detection and the
configured reaction (a mixin of ``SimVehicle``). What differs between ArduCopter and PX4 is
data (``FenceRules``, one per personality); this code never asks which autopilot it is.

Fences, all relative to home (the vehicle's launch point, paper frame x east, y north in m;
altitude above home in m):

- maximum altitude: ArduCopter FENCE_ALT_MAX (FENCE_TYPE bit 0); PX4 GF_MAX_VER_DIST (> 0).
- circle around home: ArduCopter FENCE_RADIUS (FENCE_TYPE bit 1); PX4 GF_MAX_HOR_DIST (> 0).
- the uploaded fence (MAVLink mission protocol, MAV_MISSION_TYPE_FENCE; FENCE_TYPE bit 2 on
  ArduCopter): MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION / _EXCLUSION (5001 / 5002, param1 =
  the polygon's vertex count, one item per vertex) and MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION /
  _EXCLUSION (5003 / 5004, param1 = radius m). Outside the inclusion zones (ArduCopter: any of
  them, FENCE_OPTIONS bit 1 clear; PX4: all of them) or inside an exclusion zone is a breach.

A breach is *new* when a fence is crossed that was not breached at the last check; the
reaction runs once per new breach, while armed: the autopilot's STATUSTEXT, the SYS_STATUS
geofence health bit cleared, and the action's mode (ArduCopter FENCE_ACTION, PX4 GF_ACTION),
visible in the HEARTBEAT. Going back inside clears the breach (ArduCopter says so). Where each
rule comes from (files and lines): docs/sitl.md, "Geofence".

Not modelled: ArduCopter's backup fences (a new breach 20 m further out while still outside),
the minimum-altitude fence, FENCE_AUTOENABLE, FENCE_OPTIONS, the margin notifications,
SmartRTL (not a mode here: the action falls back as ArduCopter does when SmartRTL is refused),
the stop-at-fence of AC_Avoid in GUIDED velocity control (AVOID_ENABLE: a real ArduCopter slows
velocity setpoints to stop FENCE_MARGIN short of the fence), PX4's predictive triggering and
pre-geofence areas.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from sitl_sim.mav import M

if TYPE_CHECKING:
    from sitl_sim.mission_items import Item
    from sitl_sim.parts import VehicleParts as _Vehicle
else:
    _Vehicle = object

ALT_MAX, CIRCLE, POLYGON = 1, 2, 4  # ArduCopter's FENCE_TYPE bits (AC_Fence.h)
KINDS = (ALT_MAX, CIRCLE, POLYGON)
_POLY_IN, _POLY_OUT, _CIRCLE_IN, _CIRCLE_OUT = 5001, 5002, 5003, 5004

REAL32 = M.MAV_PARAM_TYPE_REAL32
INT8 = M.MAV_PARAM_TYPE_INT8
INT32 = M.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class FenceRules:
    """One autopilot's geofence, as data (see the module docstring)."""

    enable_param: str | None  # non-zero: fences on (ArduCopter); None: on when configured
    type_param: str | None  # bitmask ALT_MAX | CIRCLE | POLYGON; None: a limit of 0 is off
    alt_param: str  # maximum altitude above home (m)
    radius_param: str  # maximum distance from home (m)
    action_param: str
    actions: dict[int, tuple[str, ...]]  # action value -> modes tried in turn
    default_modes: tuple[str, ...]  # any other action value (ArduCopter: RTL; PX4: a warning)
    silent: frozenset[int]  # action values with no check at all (PX4 0: None)
    report_only: frozenset[int]  # the text, no mode change (ArduCopter 0, PX4 1)
    terminate: frozenset[int]  # flight termination (PX4 4): motors off
    delay_param: str | None  # PX4 COM_FAIL_ACT_T: Hold this long (s) before the action
    delayed: frozenset[int]  # the action values that wait in Hold first
    give_up_m: float | None  # more than this outside: land instead (ArduCopter, 100 m)
    disarm_landed: bool  # a breach while armed on the ground disarms (ArduCopter)
    check_period_s: float  # how often the fence is checked (0: every tick)
    inclusion_all: bool  # every inclusion zone must contain the vehicle (else: any one)
    names: dict[int, str]  # fence kind -> its name in the breach text
    text_per_kind: bool  # one text per breached kind (PX4) or one naming them all
    breach_text: str  # format; {fences}: the names joined as ArduCopter joins them
    breach_severity: int
    action_text: str  # after the breach text when an action runs ("" none)
    delay_text: str  # instead of action_text when the action waits ({s}: the delay)
    cleared_text: str
    params: dict[str, tuple[float, int]] = field(default_factory=dict)


ARDUPILOT_FENCE = FenceRules(
    enable_param="FENCE_ENABLE",
    type_param="FENCE_TYPE",
    alt_param="FENCE_ALT_MAX",
    radius_param="FENCE_RADIUS",
    action_param="FENCE_ACTION",
    # Copter::fence_check: 1 RTL or LAND, 2 LAND, 3 SmartRTL or RTL or LAND, 4 BRAKE or LAND,
    # 5 SmartRTL or LAND (SMART_RTL is no mode here: it fails, so the fallback follows)
    actions={
        1: ("RTL", "LAND"),
        2: ("LAND",),
        3: ("SMART_RTL", "RTL", "LAND"),
        4: ("BRAKE", "LAND"),
        5: ("SMART_RTL", "LAND"),
    },
    default_modes=("RTL", "LAND"),
    silent=frozenset(),
    report_only=frozenset({0}),
    terminate=frozenset(),
    delay_param=None,
    delayed=frozenset(),
    give_up_m=100.0,
    disarm_landed=True,
    check_period_s=0.04,  # fence_checks_async at 25 Hz
    inclusion_all=True,
    names={ALT_MAX: "Max Alt", CIRCLE: "Circle", POLYGON: "Polygon"},
    text_per_kind=False,
    breach_text="{fences} breached",
    breach_severity=M.MAV_SEVERITY_NOTICE,
    action_text="",
    delay_text="",
    cleared_text="Fence breach cleared",
    params={
        "FENCE_TYPE": (7.0, INT8),  # ALT_MAX | CIRCLE | POLYGON (copter default)
        "FENCE_ACTION": (1.0, INT8),  # RTL or LAND
        "FENCE_ALT_MAX": (100.0, REAL32),  # m above home
        "FENCE_RADIUS": (300.0, REAL32),  # m from home
        "FENCE_MARGIN": (2.0, REAL32),  # m (pre-arm and avoidance only; not modelled)
    },
)

PX4_FENCE = FenceRules(
    enable_param=None,
    type_param=None,
    alt_param="GF_MAX_VER_DIST",
    radius_param="GF_MAX_HOR_DIST",
    action_param="GF_ACTION",
    # Failsafe::fromGfActParam: 2 Hold, 3 Return, 5 Land, 4 Terminate, 1 (and any other) Warn
    actions={2: ("AUTO.LOITER",), 3: ("AUTO.RTL",), 5: ("AUTO.LAND",)},
    default_modes=(),
    silent=frozenset({0}),
    report_only=frozenset({1}),
    terminate=frozenset({4}),
    delay_param="COM_FAIL_ACT_T",
    delayed=frozenset({3, 5}),  # Hold keeps the user's mode switch and has no delay
    give_up_m=None,
    disarm_landed=False,
    check_period_s=0.0,
    inclusion_all=False,
    names={
        ALT_MAX: "Geofence: exceeding maximum altitude above Home",
        CIRCLE: "Geofence: exceeding maximum distance to Home",
        POLYGON: "Geofence: approaching or outside geofence",
    },
    text_per_kind=True,
    breach_text="{fences}",
    breach_severity=M.MAV_SEVERITY_CRITICAL,
    action_text="Failsafe activated",
    delay_text="Failsafe activated: entering Hold for {s} seconds",
    cleared_text="",
    params={
        "GF_MAX_HOR_DIST": (0.0, REAL32),  # m from home, 0 = off
        "GF_MAX_VER_DIST": (0.0, REAL32),  # m above home, 0 = off
        "COM_FAIL_ACT_T": (5.0, REAL32),  # s in Hold before a failsafe's RTL / Land
    },
)


def join_names(names: list[str]) -> str:
    """ArduPilot's list of fences: "Circle fence", "Max Alt and Circle fences", "Max Alt,
    Circle and Polygon fences" (AC_Fence::get_fence_names)."""
    text = names[-1] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
    return text + (" fences" if len(names) > 1 else " fence")


@dataclass(frozen=True)
class Zone:
    """One uploaded fence zone in the paper frame: a polygon (vertices, m) or a circle."""

    inclusion: bool
    vertices: tuple[tuple[float, float], ...] = ()
    centre: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.0

    def contains(self, x: float, y: float) -> bool:
        if not self.vertices:
            return math.hypot(x - self.centre[0], y - self.centre[1]) <= self.radius_m
        inside = False  # even-odd ray casting along +x
        v = self.vertices
        for (x1, y1), (x2, y2) in zip(v, v[1:] + v[:1], strict=True):
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        return inside


class Fence(_Vehicle):
    """Geofence state and checks; expects ``SimVehicle``'s state attributes."""

    missions: dict[int, list[Item]]  # sitl_sim.mission (type 1: the fence)

    def init_fence(self) -> None:
        self.fence_breached = 0  # kinds breached at the last check (ALT_MAX | CIRCLE | ...)
        self.fence_breach_count = 0
        # the last new breach: (simulated s, x m, y m, altitude m above home, kinds)
        self.fence_last_breach: tuple[float, float, float, float, int] | None = None
        self._fence_next_us = 0
        self._fence_pending: tuple[str, int] | None = None  # PX4: (mode, at µs) after Hold
        self._fence_items: list[Item] | None = None
        self._fence_zones: tuple[Zone, ...] = ()

    # ------------------------------------------------------------------ configuration
    def fence_zones(self) -> tuple[Zone, ...]:
        """The uploaded fence (MAV_MISSION_TYPE_FENCE) as zones (rebuilt when it changes);
        items that form no zone (a polygon short of its vertex count, a radius <= 0,
        MAV_CMD_NAV_FENCE_RETURN_POINT) are left out."""
        items = self.missions[1]
        if items is self._fence_items:
            return self._fence_zones
        zones: list[Zone] = []
        i = 0
        while i < len(items):
            it = items[i]
            if it.command in (_CIRCLE_IN, _CIRCLE_OUT):
                if it.params[0] > 0:
                    x, y = self.global_to_paper(it.x / 1e7, it.y / 1e7)
                    zones.append(Zone(it.command == _CIRCLE_IN, (), (x, y), float(it.params[0])))
                i += 1
            elif it.command in (_POLY_IN, _POLY_OUT):
                n = int(it.params[0]) if math.isfinite(it.params[0]) else 0
                group = items[i : i + n]
                if n >= 3 and all(g.command == it.command for g in group) and len(group) == n:
                    verts = tuple(self.global_to_paper(g.x / 1e7, g.y / 1e7) for g in group)
                    zones.append(Zone(it.command == _POLY_IN, verts))
                    i += n
                else:
                    self.counters["fence_bad_items"] += 1
                    i += 1
            else:
                i += 1
        self._fence_items, self._fence_zones = items, tuple(zones)
        return self._fence_zones

    def fence_present(self) -> int:
        """The fence kinds configured (SYS_STATUS "present"): ArduCopter: FENCE_TYPE's altitude
        and circle bits, the polygon bit only with an uploaded fence (AC_Fence::present); PX4:
        a limit > 0 and an uploaded fence."""
        r, p = self.p.fence, self.params
        poly = POLYGON if self.fence_zones() else 0
        if r.type_param is not None:
            return int(p[r.type_param]) & (ALT_MAX | CIRCLE | poly)
        return (
            (ALT_MAX if p[r.alt_param] > 0 else 0) | (CIRCLE if p[r.radius_param] > 0 else 0) | poly
        )

    def fence_enabled(self) -> int:
        """The kinds checked: the present ones while enabled (FENCE_ENABLE; PX4: GF_ACTION
        not None)."""
        r, p = self.p.fence, self.params
        if r.enable_param is not None and not p[r.enable_param]:
            return 0
        if int(p[r.action_param]) in r.silent:
            return 0
        return self.fence_present()

    def fence_sys_status(self) -> tuple[bool, bool, bool]:
        """SYS_STATUS's geofence bit: (present, enabled, healthy). ArduCopter: enabled while
        FENCE_ENABLE and FENCE_ACTION is not report-only, unhealthy while breached
        (AC_Fence::sys_status_*); PX4 alike from GF_ACTION."""
        r = self.p.fence
        present = bool(self.fence_present())
        action = int(self.params[r.action_param])
        enabled = present and bool(self.fence_enabled()) and action not in r.report_only
        return present, enabled, not self.fence_breached

    # ------------------------------------------------------------------ per tick
    def fence_tick(self) -> None:
        """Check the fence (at the personality's rate) and react to a new breach; run the
        PX4 delayed action when its Hold is over. Reads the state only unless a fence is
        enabled and crossed."""
        r = self.p.fence
        now = self._now_us()
        if self._fence_pending is not None:
            self._fence_delayed(now)
        if now < self._fence_next_us:
            return
        self._fence_next_us = now + round(r.check_period_s * 1e6)
        kinds = self.fence_enabled()
        if not kinds:
            self.fence_breached = 0
            return
        breached, outside_m = self._fence_check(kinds)
        new = breached & ~self.fence_breached
        if self.fence_breached and not breached and r.cleared_text and self.in_air:
            self.say_text(M.MAV_SEVERITY_NOTICE, r.cleared_text)
        self.fence_breached = breached
        if new and self.armed:
            self._fence_react(new, outside_m)

    def _fence_check(self, kinds: int) -> tuple[int, float]:
        """(the kinds breached among ``kinds``, the largest distance outside of them, m)."""
        r, p = self.p.fence, self.params
        x, y, _ = self.pose()
        hx, hy = self.launch_xy
        breached, outside = 0, -math.inf
        if kinds & ALT_MAX and self.alt_m >= p[r.alt_param]:
            breached |= ALT_MAX
            outside = max(outside, self.alt_m - p[r.alt_param])
        d = math.hypot(x - hx, y - hy)
        if kinds & CIRCLE and d >= p[r.radius_param]:
            breached |= CIRCLE
            outside = max(outside, d - p[r.radius_param])
        if kinds & POLYGON:
            zones = self.fence_zones()
            inside = [z.contains(x, y) for z in zones if z.inclusion]
            ok_in = not inside or (all(inside) if r.inclusion_all else any(inside))
            if not ok_in or any(z.contains(x, y) for z in zones if not z.inclusion):
                breached |= POLYGON
                outside = max(outside, 0.0)
        return breached, outside

    def _fence_react(self, new: int, outside_m: float) -> None:
        r = self.p.fence
        x, y, _ = self.pose()
        self.fence_breach_count += 1
        self.counters["fence_breaches"] += 1
        self.fence_last_breach = (self._now_us() / 1e6, x, y, self.alt_m, new)
        action = int(self.params[r.action_param])
        if self.in_air or not r.disarm_landed:
            names = [r.names[k] for k in KINDS if new & k]
            texts = names if r.text_per_kind else [r.breach_text.format(fences=join_names(names))]
            for t in texts:
                self.say_text(r.breach_severity, t)
        modes = r.actions.get(action, r.default_modes)
        if action in r.report_only or not (modes or action in r.terminate):
            if r.action_text:  # PX4 announces its warning as a failsafe too
                self.say_text(M.MAV_SEVERITY_CRITICAL, r.action_text)
            return
        if not self.in_air:
            if r.disarm_landed:
                self._disarm()
            return
        if action in r.terminate:
            self.say_text(M.MAV_SEVERITY_CRITICAL, r.action_text or "Flight termination")
            self.counters["fence_terminations"] += 1
            self._disarm()  # motors off: the plant is on the ground from the next tick
            return
        if r.give_up_m is not None and outside_m > r.give_up_m:
            modes = (self.p.land_mode,)
        delay = self.params[r.delay_param] if r.delay_param is not None else 0.0
        if action in r.delayed and delay > 0.1:
            self.say_text(M.MAV_SEVERITY_CRITICAL, r.delay_text.format(s=round(delay)))
            self._enter_mode(self.p.hold_mode)
            self._fence_pending = (modes[0], self._now_us() + round(delay * 1e6))
            return
        if r.action_text:
            self.say_text(M.MAV_SEVERITY_CRITICAL, r.action_text)
        self._fence_switch(modes)

    def _fence_delayed(self, now: int) -> None:
        """PX4: the action after COM_FAIL_ACT_T in Hold, unless the mode was changed (or the
        vehicle disarmed) meanwhile, which clears it (ClearCondition::OnModeChangeOrDisarm)."""
        assert self._fence_pending is not None
        mode, at = self._fence_pending
        if not self.armed or self.mode != self.p.hold_mode:
            self._fence_pending = None
        elif now >= at:
            self._fence_pending = None
            self._fence_switch((mode,))

    def _fence_switch(self, modes: tuple[str, ...]) -> None:
        for mode in modes:
            if mode in self.p.modes:  # a mode the autopilot lacks is refused: the next
                self.counters["fence_actions"] += 1
                self._enter_mode(mode)
                return
