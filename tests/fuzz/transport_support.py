"""Free local ports and unique swarm ids for the Zenoh fuzz test (tests/transports has the
same helpers in transport_testutil.py; that directory is not on this file's sys.path)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

_spec = importlib.util.spec_from_file_location(
    "transport_testutil",
    Path(__file__).resolve().parents[1] / "transports" / "transport_testutil.py",
)
_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_mod)
free_base_port = _mod.free_base_port
unique_swarm_id = _mod.unique_swarm_id
