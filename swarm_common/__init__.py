"""swarm_common: the neutral, pure layer that both ``swarm_ctl`` and ``sitl_sim`` build on.

numpy and the standard library only; it imports neither ``swarm_ctl`` nor ``sitl_sim``, so the
dependency runs one way (``swarm_ctl`` -> ``swarm_common`` <- ``sitl_sim``) and no type needs a
mirror on either side:

- ``model``   the paper's unicycle (5)/(6): Λ(θ), one Euler step, angle wrapping;
- ``vehicle`` the plant of the unicycle frame (limits, lag), ``VehicleLimits``, the autopilot
  personalities and vehicle frames a scenario may name;
- ``wind``    ``WindSpec`` (the scenario's wind description) and the ``Wind`` models;
- ``frames``  the one conversion between the paper's planar frame and MAVLink NED;
- ``keys``    MAVLink 2 signing keys (derivation, files, the pymavlink hardening);
- ``stopping`` SIGTERM / SIGINT with a deadline for the long-running processes (the agent, the
  Zenoh router): the one module here with threads and signals, stdlib only, imported by the
  entry points only.
"""
