"""Several agents' controller values as one batch and back: what a process flying K agents
steps with one ``controller.step`` call (rows never mix: each agent gets the numbers it would
get alone, pinned in tests/core/test_step_one.py). Arrays carry a leading agent axis."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import fields, is_dataclass, replace
from typing import Any, cast

import numpy as np

from swarm_ctl.core.types import ControllerState, Inputs, Output


def _cat(parts: list, name: str):
    """Field values of several batches joined along the agent axis (dataclasses, tuples,
    arrays recursively; None only where every part has None)."""
    first = parts[0]
    if first is None or any(x is None for x in parts):
        if any(x is not None for x in parts):
            raise ValueError(f"stack: {name} is set for some agents and not for others")
        return None
    if is_dataclass(first):
        cls = cast(Callable[..., Any], type(first))
        return cls(
            **{f.name: _cat([getattr(x, f.name) for x in parts], f.name) for f in fields(first)}
        )
    if isinstance(first, tuple):
        return tuple(_cat([x[i] for x in parts], name) for i in range(len(first)))
    return np.concatenate(parts)


def stack(states: Sequence[ControllerState]) -> ControllerState:
    """Several agents' states (batches of one or more, all at the same step ``k``) as one
    batch, rows in the order given: what a process flying K agents steps with one call.

    Rows of a batch never mix (the reference simulation steps all followers at once), so
    stepping the stack gives each agent the numbers it would get alone; pinned bit for bit
    in tests/core/test_step_one.py. Raises ValueError where the states cannot share a batch
    (different k, an LSTD accumulator on some only)."""
    if len({st.k for st in states}) != 1:
        raise ValueError("stack: the states are at different steps k")
    sizes = [st.agent_id.shape[0] for st in states]
    norm = [
        replace(
            st,
            has_prev=np.broadcast_to(np.asarray(st.has_prev, dtype=bool), (n,)),
            held_prev=np.zeros(n, dtype=bool) if st.held_prev is None else st.held_prev,
            used_prev=np.zeros(n, dtype=np.int64) if st.used_prev is None else st.used_prev,
        )
        for st, n in zip(states, sizes, strict=True)
    ]
    out = {
        f.name: _cat([getattr(st, f.name) for st in norm], f.name)
        for f in fields(ControllerState)
        if f.name != "k"
    }
    return ControllerState(k=states[0].k, **out)


def take_rows(obj, rows):
    """``rows`` (a slice or index array) of every array of a (nested) dataclass or tuple."""
    if obj is None or isinstance(obj, (bool, int, float, np.bool_)):
        return obj
    if is_dataclass(obj):
        cls = cast(Callable[..., Any], type(obj))
        return cls(**{f.name: take_rows(getattr(obj, f.name), rows) for f in fields(obj)})
    if isinstance(obj, tuple):
        return tuple(take_rows(x, rows) for x in obj)
    return obj[rows]


def select(st: ControllerState, rows: slice | np.ndarray) -> ControllerState:
    """The agents ``rows`` of a batch (a slice gives views, an index array copies)."""
    return take_rows(st, rows)


def unstack(st: ControllerState) -> list[ControllerState]:
    """A batch's state as one batch-of-one state per row (views into the batch's arrays)."""
    return [take_rows(st, slice(i, i + 1)) for i in range(st.agent_id.shape[0])]


def unstack_output(out: Output) -> list[Output]:
    """A batch's output as one batch-of-one output per row (views)."""
    return [take_rows(out, slice(i, i + 1)) for i in range(out.u_applied.shape[0])]


def batch_inputs(rows: Sequence[tuple]) -> Inputs:
    """Several agents' inputs of one tick as one batch, from Python floats: per agent (own
    pose (x, y, θ), in-neighbours' poses [(x, y, θ)], their nominal commands [(v, w)],
    weights [a], follower flags [bool], hold). Rows with fewer in-neighbours than the most are
    padded at the end with weight-0, non-follower entries at the agent's own pose (what the
    reference's padded neighbour table does: a term of weight 0 adds nothing)."""
    kmax = max(len(r[3]) for r in rows)
    poses, nps, nus, ws, fs, holds = [], [], [], [], [], []
    for pose, nbr_pose, nbr_u, w, follower, hold in rows:
        pad = kmax - len(w)
        if pad:
            nbr_pose = [*nbr_pose, *([pose] * pad)]
            nbr_u = [*nbr_u, *([(0.0, 0.0)] * pad)]
            w = [*w, *([0.0] * pad)]
            follower = [*follower, *([False] * pad)]
        poses.append(pose)
        nps.append(nbr_pose)
        nus.append(nbr_u)
        ws.append(w)
        fs.append(follower)
        holds.append(hold)
    b = len(rows)
    return Inputs(
        pose=np.array(poses, dtype=float).reshape(b, 3),
        nbr_pose=np.array(nps, dtype=float).reshape(b, kmax, 3),
        nbr_u=np.array(nus, dtype=float).reshape(b, kmax, 2),
        nbr_weight=np.array(ws, dtype=float).reshape(b, kmax),
        nbr_follower=np.array(fs, dtype=bool).reshape(b, kmax),
        hold=np.array(holds, dtype=bool),
    )


__all__ = ["batch_inputs", "select", "stack", "take_rows", "unstack", "unstack_output"]
