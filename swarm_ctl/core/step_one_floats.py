"""The float building blocks of the fast path (``step_one``, ``step_one_rows``): a frozen
dataclass built without its per-field cost, and the one-agent float forms of the batch's
``einsum`` quadratic form, ``learning.critic_grad_z`` and ``learning.greedy_actor`` (the same
operations in the same order: the same bits, see ``step_one``'s docstring).

Whole functions, imported by name: calling them costs what it did inside ``step_one``.
"""

from __future__ import annotations


def make(cls, **values):
    """``cls(**values)`` for a frozen dataclass, without its per-field ``object.__setattr__``
    (~3 µs for ControllerState): the same object (no ``__post_init__``, a plain ``__dict__``;
    checked, else the constructor runs). Every field must be given (the parity test checks)."""
    if cls not in _PLAIN:
        _PLAIN[cls] = not hasattr(cls, "__post_init__") and not hasattr(cls, "__slots__")
    if not _PLAIN[cls] or len(values) != len(cls.__dataclass_fields__):
        return cls(**values)
    obj = object.__new__(cls)
    obj.__dict__.update(values)
    return obj


_PLAIN: dict[type, bool] = {}


def quad(x: list[float], d: tuple[float, ...]) -> float:
    # einsum("...i,ij,...j->...", x, D, x) for a diagonal D: the off-diagonal products are
    # (signed) zeros and the diagonal ones are added from 0.0 in index order
    s = 0.0
    for xi, di in zip(x, d, strict=True):
        s = s + xi * di * xi
    return s


def grad_z(wc: list[float], z0: float, z1: float, z2: float) -> list[float]:
    """learning.critic_grad_z for one agent: M z with M = [[2w1, w4, w5], [w4, 2w2, w6],
    [w5, w6, 2w3]], each row summed left to right as the batch's elementwise sum is (the
    factors 2 and 1 are exact)."""
    w0, w1, w2, w3, w4, w5 = wc
    return [
        (2.0 * w0) * z0 + w3 * z1 + w4 * z2,
        w3 * z0 + (2.0 * w1) * z1 + w5 * z2,
        w4 * z0 + w5 * z1 + (2.0 * w2) * z2,
    ]


def greedy(wc: list[float], gain: float, mu: float, dt: float, r: list[list[float]]):
    """learning.greedy_actor for one agent: W_a (3 × 2) as nested lists."""
    ct = gain * dt
    r0 = [wc[0] * ct, 0.5 * wc[3] * ct, 0.5 * wc[4] * ct]
    r2 = [0.5 * wc[4] * ct, 0.5 * wc[5] * ct, wc[2] * ct]
    m00 = r[0][0] + mu * ct * r0[0]
    m01 = r[0][1] + mu * ct * r0[2]
    m10 = r[1][0] + mu * ct * r2[0]
    m11 = r[1][1] + mu * ct * r2[2]
    f = mu / (m00 * m11 - m01 * m10)
    a, b = f * m11, f * m01
    k0 = [a * x - b * y for x, y in zip(r0, r2, strict=True)]
    a, b = f * m00, f * m10
    k1 = [a * y - b * x for x, y in zip(r0, r2, strict=True)]
    return [[-k0[i], -k1[i]] for i in range(3)]
