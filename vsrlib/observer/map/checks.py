"""Argument checks the map's modules share: numeric arrays and rigid transforms.

Scalar checks are :func:`vsrlib.common.validate.check_number`; these two are specific to
the arrays the map takes (patches' points, camera poses, viewpoints).
"""

from __future__ import annotations

import numpy as np

__all__ = ["as_float_array", "check_rigid_transform"]


def as_float_array(name: str, value) -> np.ndarray:
    """``value`` as a float ndarray (any shape).

    Raises
    ------
    TypeError
        ``value`` cannot be converted to numbers (the message names ``name`` and the type).
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    return arr


def check_rigid_transform(name: str, A2B) -> np.ndarray:
    """A finite rigid transform as a (4, 4) float ndarray.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    A2B : (4, 4) array-like
        Rotation block orthonormal with determinant +1 (tolerance 1e-6), last row
        ``0 0 0 1`` (tolerance 1e-9).

    Raises
    ------
    TypeError
        Not numeric.
    ValueError
        Wrong shape, not finite, or not rigid.
    """
    T = as_float_array(name, A2B)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4 x 4 rigid transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be finite")
    R = T[:3, :3]
    if (not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9)
            or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0):
        raise ValueError(f"{name} must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
    return T
