"""The fuzz tests reuse the SITL and link test helpers (tests/sitl/sitl_testlib.py,
tests/link/link_testlib.py): put their directories on sys.path, as pytest does for the
directory of each test file."""

from __future__ import annotations

import sys
from pathlib import Path

_TESTS = Path(__file__).resolve().parents[1]
for _sub in ("sitl", "link"):
    _p = str(_TESTS / _sub)
    if _p not in sys.path:
        sys.path.insert(0, _p)
