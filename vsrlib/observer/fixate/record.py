"""What one exploratory fixation did, as data: attempts, range estimates, occlusions, and JSON.

A :class:`FixationRecord` keeps every attempt of Section 5's step 2 (a
:class:`FixationAttempt`: the aim, both focus ranges, both vergence ranges and whether
they agree), every range estimate with its source (:class:`RangeEstimate`), each
occlusion detected with its 3-D points (:class:`Occlusion`, Section 2.2.3, Figure 2), the
NCC registration curve, the final head state and fixation point, and the frames used. It
is a pandas row (:meth:`FixationRecord.to_row`), a per-attempt table and a JSON file
(:meth:`FixationRecord.save` / :meth:`FixationRecord.load`; JSON has no NaN or infinity,
so those are stored as strings).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.3 (Figure 2), 5 (step 2)
   and 6.3.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from vsrlib.common.files import atomic_write_bytes
from vsrlib.common.head import SIDES, HeadState
from vsrlib.observer.cues.registration import NCCCurve
from vsrlib.observer.cues.vergence import axis_point

__all__ = ["RangeEstimate", "FixationAttempt", "Occlusion", "FixationRecord"]


def _state_to_dict(state: HeadState | None):
    return None if state is None else asdict(state)


def _state_from_dict(data):
    return None if data is None else HeadState(**{k: int(v) for k, v in data.items()})


def _vec(v):
    return None if v is None else [float(x) for x in np.asarray(v, float)]


def _arr(v):
    return None if v is None else np.asarray(v, float)


def _num(x):
    """JSON has no NaN or inf: store them as strings."""
    x = float(x)
    return x if math.isfinite(x) else str(x)


def _unnum(x):
    return float(x)


@dataclass
class RangeEstimate:
    """One range estimate along an optical axis, with where it came from.

    Attributes
    ----------
    attempt : int
        0 for the initial estimate that made the target, then 1, 2, ... per attempt;
        the registered vergence is tagged with the last attempt.
    stage : {'initial', 'attempt', 'near', 'registered'}
        ``'near'``: the left image centre ranged by stereo, below the nearest focus
        (:mod:`vsrlib.observer.fixate.near`).
    source : {'focus_left', 'focus_right', 'vergence', 'stereo_left'}
    side : {'left', 'right'}
        The camera along whose optical axis the range is measured.
    range_m : float, m
        NaN when focus found no peak; inf for parallel axes.
    point_home : (3,) ndarray or None, m
        The scene point the range locates on that axis.
    found : bool
    confidence : float
        The focus search's confidence (1 for vergence; the best NCC for stereo).
    frames : int
        Frames grabbed for this estimate.
    """

    attempt: int
    stage: str
    source: str
    side: str
    range_m: float
    point_home: np.ndarray | None
    found: bool = True
    confidence: float = 1.0
    frames: int = 0

    def to_dict(self) -> dict:
        return {"attempt": self.attempt, "stage": self.stage, "source": self.source, "side": self.side,
                "range_m": _num(self.range_m), "point_home": _vec(self.point_home), "found": bool(self.found),
                "confidence": _num(self.confidence), "frames": int(self.frames)}

    @classmethod
    def from_dict(cls, d: dict) -> "RangeEstimate":
        return cls(int(d["attempt"]), d["stage"], d["source"], d["side"], _unnum(d["range_m"]),
                   _arr(d["point_home"]), bool(d["found"]), _unnum(d["confidence"]), int(d["frames"]))


@dataclass
class FixationAttempt:
    """One pass of steps 2.2.1 and 2.2.2: aim, focus both cameras, compare with vergence.

    Attributes
    ----------
    index : int
        1, 2, ...
    state : HeadState
        Motor positions while the ranges were measured.
    target_home : (3,) ndarray, m
        The point aimed at.
    focus_range_left, focus_range_right : float, m
        Range along each optical axis by focus (NaN if no focus peak was found).
    vergence_range_left, vergence_range_right : float, m
        Ranges implied by the vergence along each axis.
    agree_left, agree_right : bool
        Whether each focus range agrees with the vergence range.
    tolerance : float
        Relative tolerance used (see :func:`vsrlib.observer.fixate.fixation.ranges_agree`).
    action : str
        What the system did next.
    frames : int
        Frames grabbed in this attempt.
    nearer_than_focus : tuple of str
        The cameras whose focus criterion rose to the nearest focus step without a peak:
        their image centre is nearer than the lens focuses
        (:func:`vsrlib.observer.fixate.near.nearer_than_focus`).
    """

    index: int
    state: HeadState
    target_home: np.ndarray
    focus_range_left: float
    focus_range_right: float
    vergence_range_left: float
    vergence_range_right: float
    agree_left: bool
    agree_right: bool
    tolerance: float
    action: str = ""
    frames: int = 0
    nearer_than_focus: tuple = ()

    @property
    def agreement(self) -> bool:
        """All three ranges agree: both image centres show the same point in focus."""
        return bool(self.agree_left and self.agree_right)

    @property
    def blocked_side(self) -> str | None:
        """The obstructed camera, if exactly one disagrees and sees nearer than the target.

        That camera's image centre shows a surface in front of the point of vergence:
        its view of the target is blocked (Figure 2b). None otherwise (agreement, both
        disagreeing, or a camera that sees farther than the target).
        """
        disagreeing = [s for s in SIDES if not getattr(self, f"agree_{s}")]
        if len(disagreeing) != 1:
            return None
        side = disagreeing[0]
        focus = getattr(self, f"focus_range_{side}")
        return side if math.isfinite(focus) and focus < getattr(self, f"vergence_range_{side}") else None

    def focus_point(self, side: str) -> np.ndarray | None:
        """Home point located by ``side``'s focus range (None if focus failed)."""
        r = self.focus_range_left if side == "left" else self.focus_range_right
        return axis_point(self.state, side, r) if np.isfinite(r) and r > 0 else None

    def row(self) -> dict:
        s = self.state
        return {"attempt": self.index, "pan_deg": math.degrees(s.pan), "tilt_deg": math.degrees(s.tilt),
                "vergence_left_deg": math.degrees(s.vergence_left),
                "vergence_right_deg": math.degrees(s.vergence_right),
                "target_x_m": float(self.target_home[0]), "target_y_m": float(self.target_home[1]),
                "target_z_m": float(self.target_home[2]),
                "focus_range_left_m": self.focus_range_left, "focus_range_right_m": self.focus_range_right,
                "vergence_range_left_m": self.vergence_range_left,
                "vergence_range_right_m": self.vergence_range_right,
                "agree_left": self.agree_left, "agree_right": self.agree_right, "agreement": self.agreement,
                "tolerance": self.tolerance, "action": self.action, "frames": self.frames}

    def to_dict(self) -> dict:
        return {"index": self.index, "state": _state_to_dict(self.state), "target_home": _vec(self.target_home),
                "focus_range_left": _num(self.focus_range_left), "focus_range_right": _num(self.focus_range_right),
                "vergence_range_left": _num(self.vergence_range_left),
                "vergence_range_right": _num(self.vergence_range_right),
                "agree_left": bool(self.agree_left), "agree_right": bool(self.agree_right),
                "tolerance": float(self.tolerance), "action": self.action, "frames": int(self.frames),
                "nearer_than_focus": list(self.nearer_than_focus)}

    @classmethod
    def from_dict(cls, d: dict) -> "FixationAttempt":
        return cls(int(d["index"]), _state_from_dict(d["state"]), _arr(d["target_home"]),
                   _unnum(d["focus_range_left"]), _unnum(d["focus_range_right"]),
                   _unnum(d["vergence_range_left"]), _unnum(d["vergence_range_right"]),
                   bool(d["agree_left"]), bool(d["agree_right"]), float(d["tolerance"]), d.get("action", ""),
                   int(d.get("frames", 0)), tuple(d.get("nearer_than_focus", ())))


@dataclass
class Occlusion:
    """An occlusion detected during fixation (Section 2.2.3, Figure 2b).

    Attributes
    ----------
    attempt : int
        Attempt in which it was detected.
    blocked_side : {'left', 'right'}
        The camera whose view of the target is obstructed.
    occluded_point_home : (3,) ndarray, m
        The target's 3-D estimate from the camera whose focus agrees with it (``P``).
    blocking_point_home : (3,) ndarray, m
        The nearer point at the obstructed camera's image centre, located by its focus
        range (``Q``).
    occluded_range_m, blocking_range_m : float, m
        The two focus ranges (along the seeing and the obstructed camera's axes).
    """

    attempt: int
    blocked_side: str
    occluded_point_home: np.ndarray
    blocking_point_home: np.ndarray
    occluded_range_m: float
    blocking_range_m: float

    def to_dict(self) -> dict:
        return {"attempt": self.attempt, "blocked_side": self.blocked_side,
                "occluded_point_home": _vec(self.occluded_point_home),
                "blocking_point_home": _vec(self.blocking_point_home),
                "occluded_range_m": float(self.occluded_range_m), "blocking_range_m": float(self.blocking_range_m)}

    @classmethod
    def from_dict(cls, d: dict) -> "Occlusion":
        return cls(int(d["attempt"]), d["blocked_side"], _arr(d["occluded_point_home"]),
                   _arr(d["blocking_point_home"]), float(d["occluded_range_m"]), float(d["blocking_range_m"]))


@dataclass
class FixationRecord:
    """Everything one exploratory fixation did (Section 5, step 2).

    Attributes
    ----------
    success : bool
        True when the three ranges agreed (or, with ``near_fixation``, stereo ranged a
        centre nearer than the lenses focus) and the NCC registration found an interior
        peak above ``min_ncc``.
    reason : str
        Why it ended.
    initial_state : HeadState
        Motor positions when fixation started.
    initial_target_home : (3,) ndarray, m
        The first target.
    attempts : list of FixationAttempt
    estimates : list of RangeEstimate
        Every range estimate, with its source.
    occlusions : list of Occlusion
    ncc : NCCCurve or None
    fixated_state : HeadState or None
        Motor positions after registration, still at full zoom (at 17.5 mm after a
        fixation nearer than the lenses focus).
    final_state : HeadState
        Motor positions at the end (shortest focal length, focused at the fixation).
    fixation_point_home : (3,) ndarray or None, m
        Point of vergence at the registered (sub-step) vergence.
    fixation_range_left, fixation_range_right : float, m
        Ranges from each optic point to the fixation point (in ``fixated_state``).
    frames : int
        Frames grabbed from start to end.
    parameters : dict
        The options used.
    images : dict
        Optional pairs (``'full_zoom'``, ``'min_zoom'``) of (left, right) 8-bit images;
        not saved to JSON.
    """

    success: bool
    reason: str
    initial_state: HeadState
    initial_target_home: np.ndarray | None
    attempts: list = field(default_factory=list)
    estimates: list = field(default_factory=list)
    occlusions: list = field(default_factory=list)
    ncc: NCCCurve | None = None
    fixated_state: HeadState | None = None
    final_state: HeadState | None = None
    fixation_point_home: np.ndarray | None = None
    fixation_range_left: float = math.nan
    fixation_range_right: float = math.nan
    frames: int = 0
    parameters: dict = field(default_factory=dict)
    images: dict = field(default_factory=dict, repr=False)

    # summaries
    @property
    def occlusion_detected_first_attempt(self) -> bool:
        return any(o.attempt == 1 for o in self.occlusions)

    @property
    def fixation_distance(self) -> float:
        """Distance (m) from the platform centre (home origin) to the fixation point."""
        return math.nan if self.fixation_point_home is None else float(np.linalg.norm(self.fixation_point_home))

    def to_row(self) -> dict:
        """One flat dict (a pandas row) summarising the fixation."""
        F = self.fixation_point_home if self.fixation_point_home is not None else np.full(3, np.nan)
        s = self.fixated_state
        first = self.occlusions[0] if self.occlusions else None
        return {
            "success": self.success, "reason": self.reason, "attempts": len(self.attempts),
            "occlusions": len(self.occlusions),
            "occlusion_detected_first_attempt": self.occlusion_detected_first_attempt,
            "first_blocked_side": first.blocked_side if first else "",
            "fixation_x_m": float(F[0]), "fixation_y_m": float(F[1]), "fixation_z_m": float(F[2]),
            "fixation_distance_m": self.fixation_distance,
            "fixation_range_left_m": self.fixation_range_left, "fixation_range_right_m": self.fixation_range_right,
            "pan_deg": math.degrees(s.pan) if s else math.nan, "tilt_deg": math.degrees(s.tilt) if s else math.nan,
            "vergence_deg": math.degrees(s.vergence_left) if s else math.nan,
            "registered_vergence_deg": math.degrees(self.ncc.refined_vergence_rad) if self.ncc else math.nan,
            "ncc_best": self.ncc.best_score if self.ncc else math.nan,
            "frames": self.frames,
        }

    def attempts_frame(self):
        """pandas DataFrame, one row per attempt (the focus/vergence agreement table)."""
        import pandas as pd

        return pd.DataFrame([a.row() for a in self.attempts])

    def estimates_frame(self):
        """pandas DataFrame, one row per range estimate."""
        import pandas as pd

        rows = []
        for e in self.estimates:
            P = e.point_home if e.point_home is not None else np.full(3, np.nan)
            rows.append({"attempt": e.attempt, "stage": e.stage, "source": e.source, "side": e.side,
                         "range_m": e.range_m, "x_m": P[0], "y_m": P[1], "z_m": P[2], "found": e.found,
                         "confidence": e.confidence, "frames": e.frames})
        return pd.DataFrame(rows)

    # persistence
    def to_dict(self) -> dict:
        return {
            "success": bool(self.success), "reason": self.reason,
            "initial_state": _state_to_dict(self.initial_state),
            "initial_target_home": _vec(self.initial_target_home),
            "attempts": [a.to_dict() for a in self.attempts],
            "estimates": [e.to_dict() for e in self.estimates],
            "occlusions": [o.to_dict() for o in self.occlusions],
            "ncc": self.ncc.to_dict() if self.ncc else None,
            "fixated_state": _state_to_dict(self.fixated_state), "final_state": _state_to_dict(self.final_state),
            "fixation_point_home": _vec(self.fixation_point_home),
            "fixation_range_left": _num(self.fixation_range_left),
            "fixation_range_right": _num(self.fixation_range_right),
            "frames": int(self.frames), "parameters": self.parameters,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "FixationRecord":
        return cls(
            success=bool(d["success"]), reason=d["reason"], initial_state=_state_from_dict(d["initial_state"]),
            initial_target_home=_arr(d["initial_target_home"]),
            attempts=[FixationAttempt.from_dict(a) for a in d["attempts"]],
            estimates=[RangeEstimate.from_dict(e) for e in d["estimates"]],
            occlusions=[Occlusion.from_dict(o) for o in d["occlusions"]],
            ncc=NCCCurve.from_dict(d["ncc"]) if d.get("ncc") else None,
            fixated_state=_state_from_dict(d.get("fixated_state")), final_state=_state_from_dict(d["final_state"]),
            fixation_point_home=_arr(d.get("fixation_point_home")),
            fixation_range_left=_unnum(d["fixation_range_left"]),
            fixation_range_right=_unnum(d["fixation_range_right"]),
            frames=int(d["frames"]), parameters=dict(d.get("parameters", {})))

    def save(self, path) -> Path:
        """Write the record as JSON (atomically); images are not saved."""
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n"
        atomic_write_bytes(path, text.encode())
        return path

    @classmethod
    def load(cls, path) -> "FixationRecord":
        """Read a record written by :meth:`save`."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except OSError as e:
            raise ValueError(f"cannot read fixation record {path}: {e.strerror}") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"fixation record {path} is not valid JSON: {e}") from None
        try:
            return cls.from_dict(data)
        except (KeyError, TypeError) as e:
            raise ValueError(f"fixation record {path} lacks or misformats a field: {e}") from None
