"""The optional parts of an install: ``pip install swarm-ctl`` is the agent (and the
reference simulation); the extras add the rest (pyproject.toml):

- ``[figures]``: matplotlib, the PNG figures of ``simulate``, ``launch``, ``reproduce``;
- ``[view]``: bokeh and mcap, the live web view / replay and the MCAP export;
- ``[sweep]``: Dask and tabulate, ``sweep`` and ``reproduce`` (a grid of simulations, tables);
- ``[rotorpy]``: the SITL's ``frame = "rotorpy"`` (``swarm_common.rotorpy_plant`` names it);
- ``[dev]``: all of them and the test tools.

Code that needs an optional library imports it inside the function that uses it, through
``require``: a missing one is a one-line error naming the extra, not a traceback.
"""

from __future__ import annotations

import importlib
import importlib.util
from types import ModuleType

from swarm_common.schema import ConfigError

EXTRAS: dict[str, tuple[str, ...]] = {
    "figures": ("matplotlib",),
    "view": ("bokeh", "mcap"),
    "sweep": ("dask", "distributed", "tabulate"),
}
WHAT = {"figures": "figures", "view": "the view", "sweep": "sweeps and reproduce"}


class MissingExtra(ConfigError):
    """An optional library is not installed (``swarm-ctl: error: …``, exit status 2)."""


def missing(extra: str, module: str) -> MissingExtra:
    """The error for ``module`` of ``extra`` not being installed."""
    return MissingExtra(
        f"{WHAT[extra]} need {module.split('.')[0]}: pip install 'swarm-ctl[{extra}]'"
    )


def require(extra: str, module: str) -> ModuleType:
    """``import module`` (one of ``extra``'s libraries), else ``MissingExtra``."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is not None and exc.name.split(".")[0] == module.split(".")[0]:
            raise missing(extra, module) from None
        raise


def check(extra: str) -> None:
    """``MissingExtra`` now (before a run starts) if one of ``extra``'s libraries is absent."""
    for module in EXTRAS[extra]:
        try:
            found = importlib.util.find_spec(module) is not None
        except ImportError:  # a finder that refuses it (an environment hiding it)
            found = False
        if not found:
            raise missing(extra, module)
