"""Key expressions of the Zenoh transport (``<swarm_id>`` is one chunk: no ``/``, ``*``,
``$``, ``?``, ``#``)::

    swarm/<swarm_id>/agent/<id>/state   one 88-byte ``codec`` message per publish
    swarm/<swarm_id>/agent/<id>/alive   liveliness token, held while the session is open
    swarm/<swarm_id>/agent/<id>/<aux>   auxiliary topics (``put_aux``; the view report: view)

Strings only: building and parsing them needs no Zenoh.
"""

from __future__ import annotations

import re

_SWARM_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_swarm_id(swarm_id: str) -> str:
    """Return ``swarm_id`` if it is a single safe key-expression chunk, else raise ValueError."""
    if not _SWARM_ID_RE.fullmatch(swarm_id):
        raise ValueError(
            f"swarm_id {swarm_id!r} must be one key-expression chunk of letters, digits, '_.-'"
        )
    return swarm_id


def state_key(swarm_id: str, agent_id: int) -> str:
    """Key expression of agent ``agent_id``'s state."""
    return f"swarm/{check_swarm_id(swarm_id)}/agent/{int(agent_id)}/state"


def alive_key(swarm_id: str, agent_id: int) -> str:
    """Key expression of agent ``agent_id``'s liveliness token."""
    return f"swarm/{check_swarm_id(swarm_id)}/agent/{int(agent_id)}/alive"


def aux_key(swarm_id: str, agent_id: int, suffix: str) -> str:
    """Key expression of agent ``agent_id``'s auxiliary topic ``suffix`` (``put_aux``; the
    view report is ``view``)."""
    return f"swarm/{check_swarm_id(swarm_id)}/agent/{int(agent_id)}/{suffix}"


def parse_agent_key(key: str, swarm_id: str, suffix: str) -> int | None:
    """The agent id in ``swarm/<swarm_id>/agent/<id>/<suffix>``, or ``None`` if ``key`` is not
    exactly of that form with a canonical decimal id (so ``01``, ``*`` or ``+1`` are refused)."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != "swarm" or parts[1] != swarm_id or parts[2] != "agent":
        return None
    if parts[4] != suffix:
        return None
    text = parts[3]
    if not text.isascii() or not text.isdigit() or (len(text) > 1 and text[0] == "0"):
        return None
    return int(text)
