"""The port layout of a swarm on one host, shared by ``swarm-ctl launch`` and ``sitl-sim``.

Up to ``WIDE_FROM - 1`` vehicles (30 followers and the leader) the PX4 multi-vehicle ports:
agent i udp 14540 + i, SITL vehicle i udp 14580 + i, the GCS stream on udp 14550 (14611
from 11 vehicles on, out of the agents' range), ``--instance N`` + 100 · N. Those ranges are
40 ports apart, which is what capped a swarm at 31 vehicles. From ``WIDE_FROM`` vehicles up to
MAVLink's 255 system ids the *wide* layout: the same agent base (14540 + i, up to 14794), the
SITL's vehicles from ``14540 + WIDE_SITL_OFFSET`` (14800 + i, up to 15054), the GCS stream on
``14540 + WIDE_GCS_OFFSET`` (15100), and ``--instance N`` + 1000 · N. Every vehicle keeps a
port of its own (MAVSDK / an agent: udpin on 14540 + i), and one GCS port carries every
vehicle, told apart by sysid and reached by target_system (PX4's 14550, MAVProxy's
``--master`` with several sysids).
"""

from __future__ import annotations

MAX_VEHICLES = 255  # MAVLink system ids 1..255: vehicle i has sysid i + 1
WIDE_FROM = 32  # vehicles: the narrow layout holds 31 (api 14540.., SITL 14580.., 40 apart)
INSTANCE_STEP = 100  # --instance N moves every port by INSTANCE_STEP · N ...
WIDE_INSTANCE_STEP = 1000  # ... and by this in the wide layout (its block spans ~560 ports)
WIDE_SITL_OFFSET = 260  # SITL vehicle i binds api_port_base + WIDE_SITL_OFFSET + i
WIDE_GCS_OFFSET = 560  # the GCS stream goes to api_port_base + WIDE_GCS_OFFSET


def is_wide(vehicles: int) -> bool:
    """True if a swarm of ``vehicles`` (the leader included) uses the wide layout."""
    return vehicles >= WIDE_FROM


def instance_step(vehicles: int) -> int:
    """The port step of one ``--instance`` for a swarm of ``vehicles``."""
    return WIDE_INSTANCE_STEP if is_wide(vehicles) else INSTANCE_STEP


__all__ = [
    "INSTANCE_STEP",
    "MAX_VEHICLES",
    "WIDE_FROM",
    "WIDE_GCS_OFFSET",
    "WIDE_INSTANCE_STEP",
    "WIDE_SITL_OFFSET",
    "instance_step",
    "is_wide",
]
