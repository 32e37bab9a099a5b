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


def check_state(name: str, value):
    """``value`` if it is a :class:`vsrlib.common.head.HeadState` (motor positions)."""
    from vsrlib.common.head import HeadState  # here, not at the top: head imports this module

    if not isinstance(value, HeadState):
        raise TypeError(f"{name} must be a vsrlib.common.head.HeadState, got {type(value).__name__}")
    return value


def check_focus_steps(name: str, steps) -> np.ndarray:
    """Focus motor steps: a non-empty 1-D sequence of whole numbers in 0..FOCUS_STEPS.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    steps : (n,) array_like of int
        Integer-valued floats are accepted.

    Returns
    -------
    (n,) ndarray of int64

    Raises
    ------
    TypeError
        ``steps`` is not a sequence of whole numbers.
    ValueError
        ``steps`` is empty, not 1-D, or has a step outside the focus motor's travel.
    """
    from vsrlib.common.head import FOCUS_STEPS  # here, not at the top: head imports this module

    try:
        arr = np.asarray(steps)
    except Exception:  # pragma: no cover - exotic input
        raise TypeError(f"{name} must be a sequence of integer focus steps, got {steps!r}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D sequence of focus steps, got {steps!r}")
    if not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or np.any(arr != np.round(arr)):
            raise TypeError(f"{name} must be integer focus steps, got {steps!r}")
    arr = arr.astype(np.int64)
    if arr.min() < 0 or arr.max() > FOCUS_STEPS:
        raise ValueError(f"{name} must lie in 0..{FOCUS_STEPS}, got {arr.min()}..{arr.max()}")
    return arr
