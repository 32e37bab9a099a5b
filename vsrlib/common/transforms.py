"""Rigid transforms as 4 x 4 homogeneous arrays.

Conventions follow pytransform3d: a transform named ``A2B`` maps points expressed in
frame A to frame B (``P_B = A2B @ P_A``); transforms compose left to right as
``A2C = B2C @ A2B``. All frames are right-handed with x right, y down, z forward
(OpenCV's camera convention); angles are in radians.
"""

from __future__ import annotations

import numpy as np


def rotation_x(angle: float) -> np.ndarray:
    """3 x 3 rotation about the x axis by ``angle`` (rad), right-handed.

    With y down and z forward, a positive angle turns the z axis towards -y (up).
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_y(angle: float) -> np.ndarray:
    """3 x 3 rotation about the y axis by ``angle`` (rad), right-handed.

    With y down and z forward, a positive angle turns the z axis towards +x (right).
    """
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def transform_from(R: np.ndarray, p) -> np.ndarray:
    """4 x 4 transform from a 3 x 3 rotation ``R`` and a translation ``p`` (m)."""
    R = np.asarray(R, dtype=float)
    p = np.asarray(p, dtype=float)
    if R.shape != (3, 3) or p.shape != (3,):
        raise ValueError(f"expected R of shape (3, 3) and p of shape (3,), got {R.shape} and {p.shape}")
    A2B = np.eye(4)
    A2B[:3, :3] = R
    A2B[:3, 3] = p
    return A2B


def invert_transform(A2B: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``B2A``."""
    A2B = np.asarray(A2B, dtype=float)
    if A2B.shape != (4, 4):
        raise ValueError(f"expected a 4 x 4 transform, got shape {A2B.shape}")
    R = A2B[:3, :3]
    B2A = np.eye(4)
    B2A[:3, :3] = R.T
    B2A[:3, 3] = -R.T @ A2B[:3, 3]
    return B2A


_CHUNK = 16000
"""Rows per batch in :func:`rotate_vectors`: small temporaries stay in cache."""


def transform_points(A2B: np.ndarray, P_A) -> np.ndarray:
    """Apply ``A2B`` to points ``P_A`` of shape (..., 3); returns ``P_B`` (..., 3).

    NaN points stay NaN.
    """
    A2B = np.asarray(A2B, dtype=float)
    P_A = np.asarray(P_A, dtype=float)
    if A2B.shape != (4, 4):
        raise ValueError(f"expected a 4 x 4 transform, got shape {A2B.shape}")
    if P_A.shape[-1:] != (3,):
        raise ValueError(f"points must have shape (..., 3), got {P_A.shape}")
    P_B = rotate_vectors(A2B, P_A)
    P_B += A2B[:3, 3]
    return P_B


def rotate_vectors(A2B: np.ndarray, V_A) -> np.ndarray:
    """Rotate direction vectors ``V_A`` (..., 3) by the rotation part of ``A2B``.

    Computed element by element (not by a BLAS product, whose threads are slow on a
    busy machine and whose rounding may depend on a row's position in the array), so
    each vector's result depends on that vector alone.
    """
    A2B = np.asarray(A2B, dtype=float)
    V_A = np.asarray(V_A, dtype=float)
    if A2B.shape != (4, 4):
        raise ValueError(f"expected a 4 x 4 transform, got shape {A2B.shape}")
    if V_A.shape[-1:] != (3,):
        raise ValueError(f"vectors must have shape (..., 3), got {V_A.shape}")
    R = [[float(c) for c in row] for row in A2B[:3, :3]]
    flat = V_A.reshape(-1, 3)
    out = np.empty(flat.shape)
    for s in range(0, len(flat), _CHUNK):
        v, o = flat[s:s + _CHUNK], out[s:s + _CHUNK]
        x, y, z = v[:, 0], v[:, 1], v[:, 2]
        for i in range(3):
            col = o[:, i]
            np.multiply(x, R[i][0], out=col)
            col += y * R[i][1]
            col += z * R[i][2]
    return out.reshape(V_A.shape)
