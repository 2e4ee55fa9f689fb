"""The one configuration schema both sides check their TOML tables with.

``ConfigError`` is the one error of a bad configuration (a scenario, a ``[sitl]`` table, a
command-line value): its message is one line naming the key, the value and what is allowed,
printed as ``swarm-ctl: error: …`` / ``sitl-sim: error: …`` with exit status 2.

Two phrasings are in use and kept word for word (tests and docs/configuration.md pin them):

- the scenario's (``swarm_ctl.config``): ``FILE: table.key = VALUE: must be …``, read through
  ``Table`` with typed ``Field`` specs (name, type, default, range, choices, list length);
- the SITL's (``sitl_sim.config``) and the hosts': ``table.key = VALUE: expected …``
  (``expected``, ``check_choice``, ``check_port``, ``check_ipv4``, ``number``), whose ranges are
  checked on the built dataclass so that a ``SitlConfig`` made in Python is checked alike.

Both reject an unknown key with ``reject_unknown``. numpy and the standard library only; no transport is
imported here (a Zenoh endpoint is checked as a string, ``check_endpoint``).
"""

from __future__ import annotations

import ipaddress
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np


class ConfigError(ValueError):
    """A configuration mistake; the message is one line meant for the user."""


REQUIRED: Any = object()  # a Field default: the key must be given


@dataclass(frozen=True)
class Field:
    """One key of a table: its TOML ``name``, the Python ``kind`` it must have (``float``
    accepts an int), its ``default`` (``REQUIRED``: none), the range ``lo`` .. ``hi`` (``lo``
    excluded if ``lo_open``), the allowed ``choices``, a list ``length`` (then every element is
    checked), and the ``attr`` it fills in the dataclass (default: ``name``)."""

    name: str
    kind: type | tuple[type, ...]
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: Sequence[Any] | None = None
    length: int | None = None
    attr: str | None = None


def reject_unknown(
    table: Iterable[str], allowed: Iterable[str], where: str, label: str = "allowed"
) -> None:
    """ConfigError ``WHERE.KEY: unknown key (LABEL: a, b, …)`` for the first key of ``table``
    not in ``allowed`` (listed in the order given)."""
    allowed = list(allowed)
    for k in table:
        if k not in allowed:
            raise ConfigError(f"{where}.{k}: unknown key ({label}: {', '.join(allowed)})")


class Table:
    """One TOML table of a scenario, read key by key; remembers the keys read, so that
    ``done()`` can refuse any other. Messages: ``SRC: NAME.KEY = VALUE: must be …``."""

    def __init__(self, src: str, name: str, data: Any) -> None:
        if not isinstance(data, dict):
            raise ConfigError(f"{src}: [{name}] must be a table, got {type(data).__name__}")
        self.src, self.name, self.data = src, name, data
        self.used: set[str] = set()

    def _where(self, key: str) -> str:
        return f"{self.src}: {self.name + '.' if self.name else ''}{key}"

    def read(self, fields: Iterable[Field]) -> dict[str, Any]:
        """Every field's checked value (or default), by ``attr``, in the order given."""
        return {f.attr or f.name: self.field(f) for f in fields}

    def field(self, f: Field) -> Any:
        """The checked value of key ``f.name`` (its default if absent and not REQUIRED)."""
        self.used.add(f.name)
        if f.name not in self.data:
            if f.default is REQUIRED:
                raise ConfigError(f"{self._where(f.name)} is missing (required)")
            return f.default
        v = self.data[f.name]
        where = self._where(f.name)
        if f.length is not None:
            if not isinstance(v, list) or len(v) != f.length:
                raise ConfigError(f"{where} = {v!r}: must be a list of {f.length} numbers")
            return tuple(_scalar(where, x, f, None) for x in v)
        return _scalar(where, v, f, f.choices)

    def get(
        self, key: str, kind: type | tuple[type, ...], default: Any = REQUIRED, **kw: Any
    ) -> Any:
        """``field(Field(key, kind, default, **kw))``: one key read without a spec list."""
        return self.field(Field(key, kind, default, **kw))

    def matrix(self, key: str, n: int, default: Any) -> tuple[tuple[float, ...], ...]:
        """A symmetric positive semi-definite ``n``×``n`` matrix of numbers (rows of floats)."""
        self.used.add(key)
        v = self.data.get(key, default)
        where = self._where(key)
        ok = isinstance(v, list) and len(v) == n
        ok = ok and all(isinstance(r, list) and len(r) == n for r in v)
        ok = ok and all(
            isinstance(x, int | float) and not isinstance(x, bool) for r in v for x in r
        )
        if not ok:
            raise ConfigError(f"{where} = {v!r}: must be a {n}x{n} matrix of numbers")
        m = [[float(x) for x in r] for r in v]
        if not _symmetric_psd(m):
            raise ConfigError(f"{where} = {v!r}: must be symmetric positive semi-definite")
        return tuple(tuple(r) for r in m)

    def table(self, key: str, required: bool = True) -> Table:
        """The sub-table ``key`` (empty if absent and not ``required``)."""
        self.used.add(key)
        if key not in self.data:
            if required:
                raise ConfigError(f"{self._where(key)} is missing (required table)")
            return Table(self.src, key, {})
        return Table(self.src, f"{self.name + '.' if self.name else ''}{key}", self.data[key])

    def done(self) -> None:
        """ConfigError for the first (sorted) key that was never read."""
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            allowed = ", ".join(sorted(self.used))
            raise ConfigError(f"{self._where(unknown[0])}: unknown key (allowed here: {allowed})")


def _scalar(where: str, v: Any, f: Field, choices: Sequence[Any] | None) -> Any:
    kind = f.kind
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if (kind is int and isinstance(v, bool)) or not isinstance(v, kind):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise ConfigError(f"{where} = {v!r}: must be of type {names}")
    if isinstance(v, float) and math.isnan(v):
        raise ConfigError(f"{where} = nan: must be a number")
    if choices is not None and v not in choices:
        raise ConfigError(f"{where} = {v!r}: must be one of {', '.join(map(str, choices))}")
    lo, hi, x = f.lo, f.hi, cast(float, v)
    if lo is not None and (x <= lo if f.lo_open else x < lo):
        raise ConfigError(f"{where} = {v!r}: must be {'>' if f.lo_open else '>='} {lo}")
    if hi is not None and x > hi:
        raise ConfigError(f"{where} = {v!r}: must be <= {hi}")
    return v


def _symmetric_psd(m: list[list[float]]) -> bool:
    """Symmetric (to numpy's ``allclose``) with no eigenvalue below -1e-12."""
    a = np.array(m, dtype=float)
    return bool(np.allclose(a, a.T)) and not bool(np.any(np.linalg.eigvalsh(a) < -1e-12))


# ------------------------------------------------- the "expected" phrasing (SITL, hosts)


def expected(key: str, value: Any, allowed: str) -> ConfigError:
    """The error ``KEY = VALUE: expected ALLOWED``."""
    return ConfigError(f"{key} = {value!r}: expected {allowed}")


def check_choice(key: str, value: Any, choices: Sequence[str]) -> None:
    """``value`` is one of ``choices``."""
    if value not in choices:
        raise expected(key, value, "one of " + ", ".join(repr(c) for c in choices))


def check_port(key: str, value: Any) -> None:
    """An integer port 0..65535 (0: OS-chosen)."""
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= 65535:
        raise expected(key, value, "an integer port 0..65535")


def check_ipv4(key: str, value: Any) -> None:
    """An IPv4 address literal (IPv4 sockets; a name would be resolved on every send)."""
    try:
        if not isinstance(value, str):
            raise TypeError
        ipaddress.IPv4Address(value)
    except (ipaddress.AddressValueError, ValueError, TypeError):
        raise expected(key, value, "an IPv4 address string such as '127.0.0.1'") from None


def number(key: str, value: Any) -> float:
    """An int or float (not a bool), as float."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise expected(key, value, "a number")
    return float(value)


def as_table(key: str, value: Any) -> dict:
    """``value`` if it is a table."""
    if not isinstance(value, dict):
        raise expected(key, value, "a table")
    return value


# ------------------------------------------------------------------ Zenoh endpoints

_ENDPOINT_RE = re.compile(r"^(tcp|tls)/([A-Za-z0-9.\-]+):([0-9]{1,5})$")


def check_endpoint(endpoint: str, what: str = "endpoint") -> str:
    """Return ``endpoint`` if it is ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` (HOST an IPv4
    address or a DNS name, PORT 1..65535), else raise ValueError naming ``what``."""
    m = _ENDPOINT_RE.fullmatch(endpoint) if isinstance(endpoint, str) else None
    if m is None or not 0 < int(m.group(3)) < 65536:
        raise ValueError(
            f"{what} = {endpoint!r}: must be tcp/HOST:PORT or tls/HOST:PORT (port 1..65535)"
        )
    return endpoint
