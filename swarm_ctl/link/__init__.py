"""The vehicle link's parts, one seam each; ``swarm_ctl.vehicle_link.MavlinkVehicleLink`` is
their composition (and the only public entry point):

- ``common``: constants, ``LinkError``, ``AutopilotInfo``, ``VehicleSample``;
- ``wire``: opening the connection (pymavlink or a socket-free wire), sending under a lock, and
  the one receive path (``_pump``: select, drain, parse; udpin peer pinning);
- ``telemetry``: dispatching received messages into the link's state, sample pairing;
- ``requests``: COMMAND_LONG with ack matching and retries, PARAM_SET, modes, arming, streams;
- ``recipes``: the ArduPilot / PX4 flows (connect, take off, velocity control, hold, land);
- ``sender``: the background thread (1 Hz HEARTBEAT, PX4 keep-alive setpoints in setup only).

The mixins share one object's state (set up in ``MavlinkVehicleLink.__init__``).
"""
