"""Argument checks shared by every package: one home for each validator.

Each check returns the value in its canonical form or raises an error that names the
argument, the value given and what is allowed (``TypeError`` for a wrong type,
``ValueError`` for a value out of range).
"""

from __future__ import annotations

import math

import numpy as np

SIDES = ("left", "right")
"""The two cameras."""


def check_side(side) -> str:
    """``side`` if it names a camera (``'left'`` or ``'right'``)."""
    if side not in SIDES:
        raise ValueError(f"camera side must be one of {SIDES}, got {side!r}")
    return side


def _bounds_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    parts = []
    if lo > -math.inf:
        parts.append(f"> {lo}" if lo_open else f">= {lo}")
    if hi < math.inf:
        parts.append(f"< {hi}" if hi_open else f"<= {hi}")
    return " and ".join(parts)


def check_number(name: str, value, *, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False,
                 hi_open: bool = False, integer: bool = False):
    """A finite real number (``float``) or, with ``integer``, a whole number (``int``) within bounds.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : int or float
        The value to check; ``bool`` is refused.
    lo, hi : float
        Bounds; ``lo_open`` / ``hi_open`` exclude them.
    integer : bool
        Require a whole number and return an ``int``.

    Raises
    ------
    TypeError
        ``value`` is not a number (or, with ``integer``, not an integer).
    ValueError
        ``value`` is not finite or lies outside the bounds.
    """
    kinds = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    if isinstance(value, bool) or not isinstance(value, kinds):
        what = "an integer" if integer else "a number"
        raise TypeError(f"{name} must be {what}, got {type(value).__name__} {value!r}")
    v = float(value)
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        allowed = _bounds_text(lo, hi, lo_open, hi_open)
        if not math.isfinite(v):
            allowed = " ".join(["a finite number", allowed]).strip()
        raise ValueError(f"{name} must be {allowed}, got {value!r}")
    return int(value) if integer else v


def check_point3(name: str, value, *, frame: str = "home") -> np.ndarray:
    """A finite 3-D point, shape (3,), metres, in ``frame`` (named in the message only)."""
    try:
        P = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a 3-D point (x, y, z) in metres ({frame} frame), got {value!r}") from None
    if P.shape != (3,) or not np.all(np.isfinite(P)):
        raise ValueError(f"{name} must be a finite 3-D point (x, y, z) in metres ({frame} frame), got {value!r}")
    return P


def check_grid_shape(name: str, grid) -> tuple[int, int]:
    """A grid shape (rows, cols) of two positive integers."""
    try:
        n, m = grid
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (rows, cols) of a grid, got {grid!r}") from None
    if any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in (n, m)):
        raise ValueError(f"{name} must be two positive integers (rows, cols), got {grid!r}")
    return int(n), int(m)
