"""Scenario files: where they are, reading and merging their TOML, writing it back."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from swarm_common.schema import ConfigError
from swarm_ctl.config.model import Scenario
from swarm_ctl.config.parse import parse

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "paper.toml"


def resolve(path: str | Path | None) -> Path:
    """A config path as given, or a bare name looked up in configs/ (``paper`` -> paper.toml)."""
    if path is None:
        return DEFAULT_CONFIG
    p = Path(path)
    if p.exists():
        return p
    for cand in (CONFIG_DIR / p, CONFIG_DIR / f"{p}.toml"):
        if cand.exists():
            return cand
    raise ConfigError(f"{path}: no such config file (looked in . and {CONFIG_DIR})")


def read_toml(p: Path) -> dict:
    """The TOML document at ``p``; a file that cannot be read or parsed is a one-line
    ``ConfigError`` naming it."""
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror}") from None


def load(path: str | Path | None = None, overrides: dict | None = None) -> Scenario:
    """Load and validate a scenario TOML file (default configs/paper.toml).

    ``overrides`` is a nested dict merged over the file's tables before validation, so that
    ``reproduce`` can vary one option while keeping the checks.
    """
    p = resolve(path)
    data = read_toml(p)
    if overrides:
        data = merge(data, overrides)
    return parse(data, str(p))


def merge(base: dict, over: dict) -> dict:
    """Recursive dict merge (over wins); lists and scalars are replaced."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def dump_toml(data: dict) -> str:
    """Serialise a parsed scenario (nested dicts, lists, scalars) back to TOML.

    Enough for what ``tomllib`` gives for our files: tables, arrays of tables, arrays of
    numbers/strings/arrays, strings, booleans, integers and floats (inf and nan included).
    """

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, int):
            return str(v)
        if isinstance(v, float):
            if math.isnan(v):
                return "nan"
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list | tuple):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    def is_table_array(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    lines: list[str] = []

    def emit(table: dict, path: str) -> None:
        plain = {
            k: v for k, v in table.items() if not isinstance(v, dict) and not is_table_array(v)
        }
        for k, v in plain.items():
            lines.append(f"{k} = {scalar(v)}")
        for k, v in table.items():
            name = f"{path}.{k}" if path else k
            if isinstance(v, dict):
                lines.append(f"\n[{name}]")
                emit(v, name)
            elif is_table_array(v):
                for item in v:
                    lines.append(f"\n[[{name}]]")
                    emit(item, name)

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"
