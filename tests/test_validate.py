"""The shared argument checks: the value back in canonical form, or an error naming it."""

import math

import numpy as np
import pytest

from vsrlib.common.validate import (check_focus_steps, check_grid_shape, check_number, check_point3, check_side,
                                    check_state)


def test_check_side():
    assert check_side("left") == "left" and check_side("right") == "right"
    with pytest.raises(ValueError, match=r"camera side must be one of \('left', 'right'\), got 'centre'"):
        check_side("centre")


def test_check_number_bounds_and_types():
    assert check_number("gain", 2) == 2.0 and isinstance(check_number("gain", 2), float)
    assert check_number("steps", np.int64(3), integer=True, lo=1) == 3
    with pytest.raises(ValueError, match=r"gain must be > 0, got 0"):
        check_number("gain", 0, lo=0, lo_open=True)
    with pytest.raises(ValueError, match=r"size must be >= 8 and <= 512, got 600"):
        check_number("size", 600, lo=8, hi=512, integer=True)
    with pytest.raises(ValueError, match=r"gain must be a finite number, got nan"):
        check_number("gain", math.nan)
    with pytest.raises(TypeError, match=r"steps must be an integer, got float 2.5"):
        check_number("steps", 2.5, integer=True)
    with pytest.raises(TypeError, match=r"gain must be a number, got bool True"):
        check_number("gain", True)


def test_check_point3_and_grid_shape():
    np.testing.assert_array_equal(check_point3("target", [0, 0, 2.5]), [0.0, 0.0, 2.5])
    with pytest.raises(ValueError, match=r"target must be a finite 3-D point .* \(home frame\)"):
        check_point3("target", [0, np.inf, 1])
    with pytest.raises(ValueError, match="target must be a 3-D point"):
        check_point3("target", "abc")
    assert check_grid_shape("grid", (10, 8)) == (10, 8)
    with pytest.raises(ValueError, match=r"grid must be two positive integers \(rows, cols\), got \(0, 3\)"):
        check_grid_shape("grid", (0, 3))
    with pytest.raises(ValueError, match=r"grid must be \(rows, cols\) of a grid, got 5"):
        check_grid_shape("grid", 5)


def test_check_number_says_finite_for_infinity():
    with pytest.raises(ValueError, match=r"gain must be a finite number > 0, got inf"):
        check_number("gain", math.inf, lo=0, lo_open=True)


def test_check_state():
    from vsrlib.common.head import HeadState

    state = HeadState()
    assert check_state("state", state) is state
    with pytest.raises(TypeError, match=r"state must be a vsrlib.common.head.HeadState, got dict"):
        check_state("state", {"pan": 0})


def test_check_focus_steps():
    steps = check_focus_steps("steps", [0, 250.0, 1000])
    assert steps.dtype == np.int64 and steps.tolist() == [0, 250, 1000]
    with pytest.raises(ValueError, match=r"steps must lie in 0..1000, got -5..1000"):
        check_focus_steps("steps", [-5, 1000])
    with pytest.raises(TypeError, match=r"sweep must be integer focus steps"):
        check_focus_steps("sweep", [0.5, 10])
    with pytest.raises(ValueError, match=r"steps must be a non-empty 1-D sequence of focus steps"):
        check_focus_steps("steps", [])
    with pytest.raises(ValueError, match=r"steps must be a non-empty 1-D sequence of focus steps"):
        check_focus_steps("steps", [[1, 2], [3, 4]])
