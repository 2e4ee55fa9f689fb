"""A swarm of N from a number: ``--count N [--topology chain|ring|tree|random] [--seed S]``.

Like ArduPilot's ``sim_vehicle.py --count N`` and PX4's multi-vehicle scripts, this makes the
parts of a scenario that depend on N from the base scenario (every other table is kept): the
followers' spawn poses, the communication graph (always with a spanning tree rooted at the
leader), a formation preset (offsets δ_i and altitude layers) and, for large N, the ports.
The result is an ordinary scenario dict; the launcher writes it to the run's scenario.toml.

Frames: paper frame, x east and y north in metres, θ counter-clockwise from east in radians.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_common import portmap
from swarm_ctl.config import ConfigError

TOPOLOGIES = ("chain", "ring", "tree", "random")
FORMATIONS = ("wedge", "line", "circle", "none")
MAX_COUNT = portmap.MAX_VEHICLES - 1  # followers: MAVLink sysids 1..255, the leader's included
NARROW_MAX_COUNT = portmap.WIDE_FROM - 2  # the largest swarm on the narrow ports (30)
SPAWN_SPACING_M = 3.0  # the spawn grid's pitch (no formation)
SPAWN_BACK_M, SPAWN_JITTER_M = 2.0, 0.75  # the spawn field behind the formation's slots
FORMATION_SPACING_M = 3.0  # neighbouring slots of a formation preset
LAYERS, LAYER_STEP_M = 3, 2.0  # altitude layers of a --count formation
SAFETY_RADIUS_M = 1.0  # [safety] min_separation_m of a --count swarm (the formation's default)


def graph_edges(n: int, topology: str, seed: int = 0) -> tuple[list, list]:
    """(edges [[i, j, 1.0]] "i receives from j", pins [[i, 1.0]]) for followers 1..n.

    chain: 0 → 1 → 2 → … → n. ring: the chain closed by n → 1. tree: a binary tree, i receives
    from ⌊i/2⌋ (1 from the leader). random: a random spanning tree (i receives from a uniform
    j < i, j = 0 the leader), plus each other ordered pair with probability 1.5/n (seeded;
    above 30 followers the pairs are drawn as one array, the same law).
    """
    if topology not in TOPOLOGIES:
        raise ConfigError(f"--topology = {topology!r}: must be one of {', '.join(TOPOLOGIES)}")
    edges: set[tuple[int, int]] = set()
    pins = {1}
    if topology in ("chain", "ring"):
        edges |= {(i, i - 1) for i in range(2, n + 1)}
        if topology == "ring" and n > 2:
            edges.add((1, n))
    elif topology == "tree":
        edges |= {(i, i // 2) for i in range(2, n + 1)}
    else:
        rng = np.random.default_rng(seed)
        pins = set()
        for i in range(1, n + 1):
            j = int(rng.integers(0, i))
            (pins.add(i) if j == 0 else edges.add((i, j)))
        p = min(1.0, 1.5 / n)
        if n <= NARROW_MAX_COUNT:  # pair by pair, as ever: the seeded swarms of before stay
            for i in range(1, n + 1):
                for j in range(1, n + 1):
                    if i != j and (i, j) not in edges and rng.random() < p:
                        edges.add((i, j))
        else:  # one draw per pair at once (a swarm of 254: 64,516 pairs in ~1 ms, not ~0.3 s)
            hit = rng.random((n, n)) < p
            np.fill_diagonal(hit, False)
            edges |= {(int(i) + 1, int(j) + 1) for i, j in zip(*np.nonzero(hit), strict=True)}
    return [[i, j, 1.0] for i, j in sorted(edges)], [[i, 1.0] for i in sorted(pins)]


def formation_offsets(n: int, preset: str, spacing_m: float = FORMATION_SPACING_M) -> list:
    """δ_1..δ_n, [dx_m, dy_m] each, of a preset (behind a leader heading east).

    wedge: a V, follower i on the left (odd i) or right arm, ⌈i/2⌉ slots back; line: abreast
    to the leader's right; circle: evenly on a circle of radius spacing · n / 2π around the
    leader (at least one spacing); none: δ = 0 (everyone onto the leader: a collision course).
    """
    if preset not in FORMATIONS:
        raise ConfigError(f"--formation = {preset!r}: must be one of {', '.join(FORMATIONS)}")
    out = []
    for i in range(1, n + 1):
        if preset == "wedge":
            r = math.ceil(i / 2)
            side = 1.0 if i % 2 else -1.0
            out.append([-r * spacing_m, side * r * spacing_m])
        elif preset == "line":
            out.append([0.0, -i * spacing_m])
        elif preset == "circle":
            rad = max(spacing_m, spacing_m * n / (2 * math.pi))
            a = 2 * math.pi * i / (n + 1)
            out.append([rad * math.cos(a) - rad, rad * math.sin(a)])
        else:
            out.append([0.0, 0.0])
    return out


def spawn_poses(n: int, seed: int, leader: tuple[float, float, float], offsets: list) -> list:
    """Followers' initial [x_m, y_m, θ_rad], seeded.

    With a formation: each vehicle stands near its slot, the whole field SPAWN_BACK_M behind
    the leader's slots and every vehicle off by up to ±SPAWN_JITTER_M per axis and ±0.5 rad of
    heading (so each starts a few metres from its place, as in the paper's scenario, without
    having to cross another's path). Without one (δ = 0): a grid of rows of four,
    SPAWN_SPACING_M apart, behind the leader."""
    rng = np.random.default_rng(seed + 1)
    x0, y0, th0 = leader
    out = []
    flat = not any(dx or dy for dx, dy in offsets)
    for i in range(n):
        if flat:
            row, col = divmod(i, 4)
            x = x0 - (row + 1) * SPAWN_SPACING_M
            y = y0 + (col - 1.5) * SPAWN_SPACING_M
        else:
            jx, jy = rng.uniform(-SPAWN_JITTER_M, SPAWN_JITTER_M, 2)
            x = x0 + offsets[i][0] - SPAWN_BACK_M + jx
            y = y0 + offsets[i][1] + jy
        out.append([float(x), float(y), float(th0 + rng.uniform(-0.5, 0.5))])
    return out


def generate(
    base: dict, count: int, topology: str = "random", seed: int = 0, formation: str = "wedge"
) -> dict:
    """The scenario dict ``base`` resized to ``count`` followers (see the module docstring)."""
    if not 1 <= count <= MAX_COUNT:
        raise ConfigError(
            f"--count = {count}: must be 1..{MAX_COUNT} followers (MAVLink system ids "
            f"1..{portmap.MAX_VEHICLES}: one per vehicle, the leader's included)"
        )
    if seed < 0:
        raise ConfigError(f"--seed = {seed}: must be >= 0")
    leader = dict(base.get("leader", {}))
    leader["initial"] = [0.0, 0.0, 0.0]  # heading east: the presets are drawn for that
    edges, pins = graph_edges(count, topology, seed)
    offsets = formation_offsets(count, formation)
    out = {
        **base,
        "name": f"{base.get('name', 'swarm')}-{count}-{topology}",
        "description": (
            f"{count} followers, {topology} graph (seed {seed}), {formation} formation, "
            f"generated from {base.get('name', '?')} by --count"
        ),
        "leader": leader,
        "followers": [
            {"id": i + 1, "initial": p}
            for i, p in enumerate(spawn_poses(count, seed, (0.0, 0.0, 0.0), offsets))
        ],
        "graph": {"edges": edges, "pins": pins},
        "formation": {
            **base.get("formation", {}),
            "preset": formation,
            "offsets": offsets,
            "layers": LAYERS if formation != "none" else 1,
            "layer_step_m": LAYER_STEP_M if formation != "none" else 0.0,
        },
    }
    # the separation layer is on for a generated swarm (r = the formation's radius, 1 m by
    # default) unless the base scenario sets [safety] min_separation_m itself
    safety = dict(base.get("safety", {}))
    radius = float(out["formation"].get("min_separation_m", SAFETY_RADIUS_M))
    safety.setdefault("min_separation_m", radius)
    out["safety"] = safety
    out["swarm"] = fleet_ports(dict(out.get("swarm", {})), count + 1)
    return out


def fleet_ports(sw: dict, na: int) -> dict:
    """The [swarm] table ``sw`` with the ports a swarm of ``na`` vehicles needs
    (``swarm_common.portmap``): up to 10 vehicles as given; up to 31 the GCS port moves out of
    the agents' range (sitl_port_base + 31, 14611); from 32 on the wide layout (the SITL's
    vehicles from api_port_base + 260, the GCS port api_port_base + 560). Ports the base
    scenario sets itself are kept (and checked for overlaps at launch)."""
    if na <= 10:  # the default GCS port (14550) is clear of the agents' MAVLink range
        return sw
    api = int(sw.get("api_port_base", 14540))
    if portmap.is_wide(na):
        sw.setdefault("sitl_port_base", api + portmap.WIDE_SITL_OFFSET)
        sw["gcs_port"] = api + portmap.WIDE_GCS_OFFSET
    else:
        sw.setdefault("sitl_port_base", api + 40)
        sw["gcs_port"] = int(sw["sitl_port_base"]) + NARROW_MAX_COUNT + 1
    return sw


__all__ = [
    "FORMATIONS",
    "TOPOLOGIES",
    "fleet_ports",
    "formation_offsets",
    "generate",
    "graph_edges",
]
