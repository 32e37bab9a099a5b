"""Kinematics of the head (Section 2.2.1, Figure 1) and the 4 x 4 transform helpers.

Expected values come from the geometry of docs/architecture.md worked out here by hand (optic
points 0.28 m apart on the platform's right axis, pan about home y, tilt about the
panned x axis, vergence about each camera's own vertical axis), not from the code
under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vsrlib.common.head import BASELINE_M, HeadState, command, left_cam2home, right_cam2home
from vsrlib.common.transforms import (invert_transform, rotate_vectors, rotation_x, rotation_y, transform_from,
                               transform_points)

DEG = math.pi / 180.0
HALF = 0.14  # half the baseline (m)


def optic_point(cam2home):
    return cam2home[:3, 3]


def optical_axis(cam2home):
    return cam2home[:3, 2]


def closest_points(p1, d1, p2, d2):
    """Closest points of the lines p1 + s d1 and p2 + t d2 (own least squares)."""
    A = np.array([[d1 @ d1, -(d1 @ d2)], [d1 @ d2, -(d2 @ d2)]])
    rhs = np.array([(p2 - p1) @ d1, (p2 - p1) @ d2])
    s, t = np.linalg.solve(A, rhs)
    return p1 + s * d1, p2 + t * d2


# ---------------------------------------------------------------------- kinematics
def test_optic_points_at_rest():
    state = HeadState()
    np.testing.assert_allclose(optic_point(left_cam2home(state)), [-HALF, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(optic_point(right_cam2home(state)), [HALF, 0.0, 0.0], atol=1e-15)
    # parallel axes straight ahead, camera axes aligned with home
    for A in (left_cam2home(state), right_cam2home(state)):
        np.testing.assert_allclose(A[:3, :3], np.eye(3), atol=1e-15)
    assert BASELINE_M == pytest.approx(0.28)


@pytest.mark.parametrize("vergence_deg", [0.5, 2.0, 5.0, 15.0])
def test_symmetric_vergence_axes_meet_straight_ahead(vergence_deg):
    state = command(HeadState(), vergence=vergence_deg * DEG)
    v = state.vergence_left                      # the quantised angle actually set
    assert state.vergence_right == v
    L, R = left_cam2home(state), right_cam2home(state)
    # inward: the left camera turns right (+x), the right camera left
    assert optical_axis(L)[0] > 0 > optical_axis(R)[0]
    a, b = closest_points(optic_point(L), optical_axis(L), optic_point(R), optical_axis(R))
    assert np.linalg.norm(a - b) < 1e-12        # the axes really intersect
    np.testing.assert_allclose(a, [0.0, 0.0, HALF / math.tan(v)], rtol=1e-12, atol=1e-12)


def test_asymmetric_vergence_moves_only_one_camera():
    state = command(HeadState(), vergence_left=3 * DEG, vergence_right=0.0)
    L, R = left_cam2home(state), right_cam2home(state)
    v = state.vergence_left
    np.testing.assert_allclose(optical_axis(L), [math.sin(v), 0.0, math.cos(v)], atol=1e-15)
    np.testing.assert_allclose(optical_axis(R), [0.0, 0.0, 1.0], atol=1e-15)
    # vergence turns a camera about its own vertical axis: the optic point stays put
    np.testing.assert_allclose(optic_point(L), [-HALF, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("pan_deg", [-60.0, -7.5, 12.0, 90.0])
def test_pan_rotates_both_cameras_about_the_platform_centre(pan_deg):
    state = command(HeadState(), pan=pan_deg * DEG, vergence=1.0 * DEG)
    p, v = state.pan, state.vergence_left
    # pan turns the platform right: forward becomes (sin p, 0, cos p), right (cos p, 0, -sin p)
    right = np.array([math.cos(p), 0.0, -math.sin(p)])
    L, R = left_cam2home(state), right_cam2home(state)
    np.testing.assert_allclose(optic_point(L), -HALF * right, atol=1e-15)
    np.testing.assert_allclose(optic_point(R), HALF * right, atol=1e-15)
    # each optical axis is the platform's forward turned inward by the vergence
    np.testing.assert_allclose(optical_axis(L), [math.sin(p + v), 0.0, math.cos(p + v)], atol=1e-14)
    np.testing.assert_allclose(optical_axis(R), [math.sin(p - v), 0.0, math.cos(p - v)], atol=1e-14)
    # and the vergence point turns with the platform, at the same distance
    a, _ = closest_points(optic_point(L), optical_axis(L), optic_point(R), optical_axis(R))
    assert np.linalg.norm(a) == pytest.approx(HALF / math.tan(v), rel=1e-12)
    forward = np.array([math.sin(p), 0.0, math.cos(p)])
    np.testing.assert_allclose(a / np.linalg.norm(a), forward, atol=1e-12)


def test_tilt_turns_the_axes_up_and_keeps_the_optic_points():
    state = command(HeadState(), pan=20 * DEG, tilt=10 * DEG)
    p, t = state.pan, state.tilt
    L, R = left_cam2home(state), right_cam2home(state)
    # positive tilt turns up (-y); the optic points lie on the tilt axis
    expected_axis = [math.cos(t) * math.sin(p), -math.sin(t), math.cos(t) * math.cos(p)]
    np.testing.assert_allclose(optical_axis(L), expected_axis, atol=1e-14)
    np.testing.assert_allclose(optical_axis(R), expected_axis, atol=1e-14)
    np.testing.assert_allclose(optic_point(L), -HALF * np.array([math.cos(p), 0.0, -math.sin(p)]), atol=1e-15)
    # the camera's y axis (image down) stays perpendicular to the baseline
    assert abs(L[:3, 1] @ (optic_point(R) - optic_point(L))) < 1e-15


@pytest.mark.parametrize("side_fn", [left_cam2home, right_cam2home])
def test_camera_transforms_are_rigid(side_fn):
    A = side_fn(command(HeadState(), pan=-33 * DEG, tilt=-12 * DEG, vergence_left=4 * DEG, vergence_right=9 * DEG))
    R = A[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_array_equal(A[3], [0, 0, 0, 1])


# ---------------------------------------------------------------------- transforms
def test_rotations_follow_the_documented_senses():
    a = 0.3
    # about x, positive turns z towards -y (up); about y, positive turns z towards +x
    np.testing.assert_allclose(rotation_x(a) @ [0, 0, 1], [0, -math.sin(a), math.cos(a)], atol=1e-15)
    np.testing.assert_allclose(rotation_y(a) @ [0, 0, 1], [math.sin(a), 0, math.cos(a)], atol=1e-15)


def test_invert_transform_round_trips():
    rng = np.random.default_rng(5)
    A2B = transform_from(rotation_y(0.7) @ rotation_x(-0.4), [0.3, -1.2, 2.0])
    B2A = invert_transform(A2B)
    np.testing.assert_allclose(B2A @ A2B, np.eye(4), atol=1e-15)
    np.testing.assert_allclose(A2B @ B2A, np.eye(4), atol=1e-15)
    P_A = rng.normal(size=(4, 5, 3))
    P_B = transform_points(A2B, P_A)
    assert P_B.shape == P_A.shape
    np.testing.assert_allclose(transform_points(B2A, P_B), P_A, atol=1e-14)
    # against the homogeneous product
    homog = np.concatenate([P_A, np.ones(P_A.shape[:-1] + (1,))], axis=-1) @ A2B.T
    np.testing.assert_allclose(P_B, homog[..., :3], atol=1e-14)
    # directions rotate without the translation
    np.testing.assert_allclose(rotate_vectors(A2B, P_A), P_A @ A2B[:3, :3].T, atol=1e-14)


def test_transforms_compose_left_to_right():
    cam2head = transform_from(rotation_y(0.1), [0.14, 0, 0])
    head2home = transform_from(rotation_y(0.5), [0, 0, 0])
    cam2home = head2home @ cam2head
    P_cam = np.array([0.2, -0.1, 3.0])
    np.testing.assert_allclose(transform_points(cam2home, P_cam),
                               transform_points(head2home, transform_points(cam2head, P_cam)), atol=1e-15)


def test_rotate_vectors_is_per_vector():
    """A vector's result does not depend on the others rotated with it (bit for bit)."""
    rng = np.random.default_rng(9)
    A = transform_from(rotation_y(1.1) @ rotation_x(0.3), [1.0, 2.0, 3.0])
    V = rng.normal(size=(40_000, 3))
    pick = rng.choice(len(V), 777, replace=False)
    np.testing.assert_array_equal(rotate_vectors(A, V)[pick], rotate_vectors(A, V[pick]))
    np.testing.assert_array_equal(transform_points(A, V)[pick], transform_points(A, V[pick]))


@pytest.mark.parametrize("call, match", [
    (lambda: transform_from(np.eye(2), [0, 0, 0]), r"R of shape \(3, 3\)"),
    (lambda: transform_from(np.eye(3), [0, 0]), r"p of shape \(3,\)"),
    (lambda: invert_transform(np.eye(3)), r"4 x 4 transform, got shape \(3, 3\)"),
    (lambda: transform_points(np.eye(4), np.zeros((5, 2))), r"points must have shape \(\.\.\., 3\)"),
    (lambda: rotate_vectors(np.eye(4), np.zeros(4)), r"vectors must have shape \(\.\.\., 3\)"),
])
def test_bad_shapes_raise(call, match):
    with pytest.raises(ValueError, match=match):
        call()
