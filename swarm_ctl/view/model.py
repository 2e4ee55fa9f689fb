"""What the view shows, as plain data: filled live (Zenoh, plant log) or from a run directory.

The page (``swarm_ctl.view.page``) only reads this model; the feeds (``swarm_ctl.view.live``,
``swarm_ctl.view.replay``) only write it. Every series is append-only and keyed by simulated
time since the swarm's common start (k · T, seconds), so the live page streams what is new
and the replay page cuts everything at the slider's time.

Frames and units as everywhere in swarm-ctl: the paper's plane, x east and y north in metres,
θ counter-clockwise from east in radians; d = (d1 m/s, d2 rad/s) on the input channels.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from dataclasses import dataclass, field

from swarm_ctl.config import Scenario

TRAIL_DT_S = 0.05  # trail points at most every 50 ms of simulated time (20 Hz)
SERIES_DT_S = 0.1  # error / estimate / weight series at 10 Hz

TRAIL_COLS = ("t", "x", "y", "theta")
FOLLOWER_COLS = ("t", "e_xy", "e_theta", "d1_hat", "d2_hat", "wc_norm", "wa_norm", "J_hat")
DIST_COLS = ("t", "d1", "d2")


class Series:
    """Append-only columns of equal length (floats), the first one the time ``t``."""

    def __init__(self, cols: tuple[str, ...]) -> None:
        self.cols = cols
        self.data: dict[str, list[float]] = {c: [] for c in cols}

    def __len__(self) -> int:
        return len(self.data[self.cols[0]])

    @property
    def last_t(self) -> float:
        """Time of the last row (−inf when empty)."""
        t = self.data["t"]
        return t[-1] if t else -math.inf

    def append(self, row: dict[str, float]) -> None:
        """Append one row (every column)."""
        for c in self.cols:
            self.data[c].append(float(row[c]))

    def rows(self, i0: int, i1: int | None = None) -> dict[str, list[float]]:
        """Columns of rows i0 .. i1 (copies)."""
        return {c: v[i0:i1] for c, v in self.data.items()}

    def count_until(self, t: float) -> int:
        """Number of rows with time ≤ t."""
        return bisect.bisect_right(self.data["t"], t)


@dataclass
class Latest:
    """An agent's newest state as received (the last state message)."""

    t: float
    x: float
    y: float
    theta: float
    tick: int
    flags: int
    wall_s: float  # time.monotonic() at reception


@dataclass
class ViewModel:
    """Everything the page draws, guarded by one lock (feeds write from their threads)."""

    n: int  # followers; agents are 0 (leader) .. n
    edges: list[tuple[int, int]]  # (j, i): j's state flows to follower i
    dt_s: float
    duration_s: float
    start_s: float
    swarm_id: str
    title: str
    mode: str = "live"  # "live" or "replay"
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    trail: dict[int, Series] = field(default_factory=dict)
    follower: dict[int, Series] = field(default_factory=dict)
    dist: dict[int, Series] = field(default_factory=dict)
    latest: dict[int, Latest] = field(default_factory=dict)
    # (j, i) -> list of (t, age_s or nan when never heard / missing) from follower i's reports
    edge_age: dict[tuple[int, int], Series] = field(default_factory=dict)
    missed: dict[int, Series] = field(default_factory=dict)  # t, missed ticks, hold ticks
    max_age_s: float = 0.1  # neighbour data older than this is not used (swarm.max_neighbour_age_s)
    received: int = 0  # state messages received
    aux_received: int = 0  # view (aux) messages received
    dropped: int = 0  # messages that did not decode
    _clock: list[tuple[float, float]] = field(default_factory=list, repr=False)  # (wall, sim)

    @classmethod
    def for_scenario(cls, sc: Scenario, mode: str = "live") -> ViewModel:
        """An empty model of scenario ``sc``."""
        edges = [(j, i) for i in range(1, sc.n + 1) for j, _ in sc.graph.in_neighbours(i)]
        m = cls(n=sc.n, edges=edges, dt_s=sc.dt_s, duration_s=sc.duration_s,
                start_s=sc.swarm.start_s, swarm_id=sc.swarm.swarm_id, title=sc.name,
                mode=mode, max_age_s=sc.swarm.max_neighbour_age_s)  # fmt: skip
        for a in range(sc.n + 1):
            m.trail[a] = Series(TRAIL_COLS)
            m.dist[a] = Series(DIST_COLS)
            m.missed[a] = Series(("t", "missed", "hold"))
            if a > 0:
                m.follower[a] = Series(FOLLOWER_COLS)
        for e in edges:
            m.edge_age[e] = Series(("t", "age"))
        return m

    # ------------------------------------------------------------------ writers (feeds)
    def on_state(self, agent: int, tick: int, t_s: float, x: float, y: float, theta: float,
                 flags: int) -> None:  # fmt: skip
        """An agent's state message (every tick; the trail keeps one point per TRAIL_DT_S)."""
        if agent not in self.trail:  # not an agent of this scenario
            with self.lock:
                self.dropped += 1
            return
        now = time.monotonic()
        with self.lock:
            self.received += 1
            old = self.latest.get(agent)
            if old is not None and tick <= old.tick:
                return  # a duplicate or reordered state
            self.latest[agent] = Latest(t_s, x, y, theta, tick, flags, now)
            tr = self.trail[agent]
            if t_s - tr.last_t >= TRAIL_DT_S - 1e-9:
                tr.append({"t": t_s, "x": x, "y": y, "theta": theta})
            if agent == 0 and (not self._clock or now - self._clock[-1][0] >= 0.1):
                self._clock.append((now, t_s))
                del self._clock[:-40]  # a 4 s window for the real-time factor

    def on_aux(self, agent: int, msg: dict) -> None:
        """An agent's decimated view report (``swarm_ctl.agent.view_report``)."""
        with self.lock:
            self.aux_received += 1
            t = float(msg["t_s"])
            if agent in self.missed and t > self.missed[agent].last_t:
                self.missed[agent].append(
                    {"t": t, "missed": msg.get("missed", 0), "hold": msg.get("hold", 0)}
                )
            fs = self.follower.get(agent)
            if fs is None or "e" not in msg or t <= fs.last_t:
                return
            e = msg["e"]
            fs.append({"t": t, "e_xy": math.hypot(e[0], e[1]), "e_theta": abs(e[2]),
                       "d1_hat": msg["d_hat"][0], "d2_hat": msg["d_hat"][1],
                       "wc_norm": msg["wc_norm"], "wa_norm": msg["wa_norm"],
                       "J_hat": msg["J_hat"]})  # fmt: skip
            for j_txt, age in msg.get("ages", {}).items():
                s = self.edge_age.get((int(j_txt), agent))
                if s is not None:
                    s.append({"t": t, "age": math.nan if age is None else age})

    def on_disturbance(self, agent: int, t: float, d1: float, d2: float) -> None:
        """The injected disturbance on vehicle ``agent`` at time t (from the plant log)."""
        with self.lock:
            s = self.dist.get(agent)
            if s is not None and t - s.last_t >= SERIES_DT_S - 1e-9:
                s.append({"t": t, "d1": d1, "d2": d2})

    # ------------------------------------------------------------------ readers (page)
    def sim_time(self) -> float:
        """Simulated time of the swarm (the slowest agent's newest state), s since the start."""
        with self.lock:
            if not self.latest:
                return math.nan
            return min(v.t for v in self.latest.values())

    def rtf(self) -> float:
        """Real-time factor over the last few seconds (simulated s per wall s), NaN if unknown."""
        with self.lock:
            if len(self._clock) < 2:
                return math.nan
            (w0, s0), (w1, s1) = self._clock[0], self._clock[-1]
            return (s1 - s0) / (w1 - w0) if w1 > w0 else math.nan

    def edge_status(self, t: float | None = None) -> dict[tuple[int, int], str]:
        """Each edge's status at time t (default: the newest report): "ok", "stale" (age ≥
        half the age limit: in use but late), "missing" (not usable: never heard, or older
        than the limit) or "unknown" (no report yet)."""
        out = {}
        with self.lock:
            for e, s in self.edge_age.items():
                i = len(s) if t is None else s.count_until(t)
                if i == 0:
                    out[e] = "unknown"
                    continue
                age = s.data["age"][i - 1]
                if not math.isfinite(age) or age >= self.max_age_s:
                    out[e] = "missing"
                elif age >= 0.5 * self.max_age_s:
                    out[e] = "stale"
                else:
                    out[e] = "ok"
        return out

    def missed_at(self, agent: int, t: float | None = None) -> tuple[int, int]:
        """(missed ticks, hold ticks) reported by ``agent`` by time t (default: newest)."""
        with self.lock:
            s = self.missed[agent]
            i = len(s) if t is None else s.count_until(t)
            if i == 0:
                return 0, 0
            return int(s.data["missed"][i - 1]), int(s.data["hold"][i - 1])

    def end_time(self) -> float:
        """The last time any series reaches (replay: the slider's end)."""
        with self.lock:
            ts = [s.last_t for s in (*self.trail.values(), *self.follower.values())]
        ts = [t for t in ts if math.isfinite(t)]
        return max(ts) if ts else 0.0
