"""Each autopilot's full default parameter table, as data (``sitl_sim/data/*.tsv``).

A table file has one parameter a line, ``NAME<TAB>TYPE<TAB>DEFAULT`` (TYPE a MAV_PARAM_TYPE
name without the prefix, e.g. ``REAL32``); ``#`` starts a comment line. Where the values come
from, and how the types were decided, is in docs/sitl.md ("Parameter tables"). The
personality's own typed entries (the parameters the simulation acts on, each with its source)
are laid over the table, so the table only adds parameters a client can read and set.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from sitl_sim.mav import M

DATA_DIR = Path(__file__).with_name("data")


@cache
def load_table(name: str) -> dict[str, tuple[float, int]]:
    """``data/<name>.tsv`` as {parameter: (default, MAV_PARAM_TYPE)}, in file order.

    Raises ValueError naming the line for a malformed row: the tables ship with the package,
    so a bad row is a packaging error, not a client's input."""
    out: dict[str, tuple[float, int]] = {}
    path = DATA_DIR / f"{name}.tsv"
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 3 or not 0 < len(fields[0]) <= 16:
            raise ValueError(f"{path}:{n}: expected NAME<TAB>TYPE<TAB>DEFAULT, got {line!r}")
        pname, ptype, default = fields
        out[pname] = (float(default), getattr(M, f"MAV_PARAM_TYPE_{ptype}"))
    return out
