"""MAVSDK ground stations listening on free UDP ports, bound before the SITL starts.

Shared by the MAVSDK scripts (``sitl_mavsdk_*.py``), which put this folder on ``sys.path``.
"""

from __future__ import annotations

import socket

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.connection_result import ConnectionResult


def listen(n: int) -> tuple[int, list[Mavsdk]]:
    """n MAVSDK ground stations, each listening (``udpin``) on one of n consecutive ports
    from the returned base; point the SITL's ``api_remote_port_base`` there afterwards.

    Each bind is checked: a port that another process took between the probe and MAVSDK's
    bind gives BIND_ERROR, after which MAVSDK would wait silently for an autopilot that never
    comes (``first_autopilot`` returns None), so the whole range is tried again elsewhere."""
    for _ in range(20):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        base = probe.getsockname()[1]
        probe.close()
        stations: list[Mavsdk] = []
        for i in range(n):
            m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            stations.append(m)
            if m.add_any_connection(f"udpin://127.0.0.1:{base + i}") != ConnectionResult.SUCCESS:
                break
        else:
            return base, stations
        for m in stations:
            m.destroy()
    raise RuntimeError("no range of free UDP ports for MAVSDK")
