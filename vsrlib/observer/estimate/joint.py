"""Fixation and surface estimation as one criterion: Section 4.2.2, the paper's future work.

Section 4.2.2 states the goal of surface estimation as the minimum, over the vergence v,
both lenses' focus a_L, a_R and the local surface s, of

    g(v, a_L, a_R, s) + m(I_l, I_r) + integral w_s C(s) + integral w_a [focus term],
    g = w_LR |R_a(a_L) - R_a(a_R)| + w_LV |R_a(a_L) - R_v(v)| + w_LS |R_a(a_L) - R_s(s)|,

and Section 5 says the algorithm "divides the step of integrated surface estimation into
two separate steps: fixation and surface estimation", leaving out s from g and the third
term; "in the future, we plan to extend this algorithm to integrate the fixation and
surface-estimation steps". :func:`estimate_jointly` does so after the paper's exploratory
fixation: it evaluates the whole criterion (:func:`joint_criterion`) over candidate states
(v, s) and keeps the state of least criterion, the fixation point *and* the local surface
together, "in a stepwise fashion" towards a (possibly local) minimum, as Section 5 puts it.

The candidates (:func:`candidate_vergences`, :func:`candidate_widths`):

* v: the registered sub-step vergence (the two-step loop's), the whole-step NCC samples
  next to it, and the vergence at which the left range equals the left focus range (where
  w_LV's term is zero), when that lies within the registered curve;
* s: the stereo surface seeded at that v's fixation depth (the paper's rule, Section 6.3)
  with the paper's depth-class width and with twice that width (the same-depth rectangle
  grows where the focus grid says the surface continues: the surface-smoothness hypothesis
  that stereo then confirms or rejects; unmatched pixels count as coarse).

All candidates share the stereo pair the two-step loop grabbed: no frame is added; a
candidate whose seeds give the same prior as one already matched (within
:data:`PRIOR_QUANTUM_PX`) reuses its match.

Terms and weights (:class:`JointWeights`), and where they depart from the paper's words:

* ``w_LV |R_a(a_L) - R_v(v)|`` and ``w_LS |R_a(a_L) - R_s(s)|``, in units of the fixation's
  agreement tolerance (2 % of the range, :func:`vsrlib.observer.fixate.fixation.ranges_agree`)
  and capped at :data:`MAX_DISAGREEMENT` (a candidate without a stereo range at the
  fixation pixel gets the cap). ``w_LR |R_a(a_L) - R_a(a_R)|`` is the same for every
  candidate (both focus ranges are measured once) and is reported, not summed.
* m, the NCC term: ``1 - NCC(v)``, the registration curve at v, by the parabola through
  the three samples nearest v (:func:`ncc_at`; the parabola the registration refines its
  peak with, so the registered vergence scores its own vertex, not a chord below it).
* ``integral w_s C(s)``: the surface's coarseness over the whole view (:func:`coarseness`):
  per pixel min(1, |d - median5(d)| / 1 px) where stereo matched, 1 where it did not; so
  "the goodness of stereo fusion in terms of the smoothness of the computed surface".
* The focus term (written ``|grad I_l|^2 - |grad I_r|^2``) is minimised by the focus
  searches themselves, which leave each lens at its criterion peak; it is the same for every
  candidate and is left out of the sum.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.2.2 (the criterion), 5 (its
   split into fixation and estimation) and 6.3 (the seeding rule).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import pandas as pd

from vsrlib.common.head import BASELINE_M, VERGENCE_STEP_RAD, camera2home
from vsrlib.common.optics import focal_length_px
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.common.validate import check_number
from vsrlib.observer.cues.vergence import optic_point, vergence_point, vergence_ranges
from vsrlib.observer.estimate.seeds import full_grid_seeds, paper_seeds
from vsrlib.observer.estimate.stereo import LocalSurface, reseed

__all__ = ["MAX_DISAGREEMENT", "PRIOR_QUANTUM_PX", "JointWeights", "JointCandidate", "JointEstimate",
           "coarseness", "stereo_range", "ncc_at", "candidate_vergences", "candidate_widths", "joint_criterion",
           "estimate_jointly"]

MAX_DISAGREEMENT = 3.0
"""Cap of an agreement term, in tolerances: a range three tolerances off is as wrong as any."""
PRIOR_QUANTUM_PX = 0.25
"""Seeds whose prior disparities differ by less than this (px) are matched once: the matcher
searches +-6 px about the prior, so a quarter-pixel shift of it changes nothing it finds."""
ROUGHNESS_PX = 1.0
"""Disparity roughness (px) at which a matched pixel counts as fully coarse."""


@dataclass(frozen=True)
class JointWeights:
    """The weights of the Section 4.2.2 criterion (:func:`joint_criterion`), each >= 0.

    Attributes
    ----------
    vergence : float
        w_LV, per tolerance of disagreement between the left focus range and the vergence's.
    stereo : float
        w_LS, per tolerance of disagreement between the left focus range and the surface's.
    registration : float
        Weight of m = 1 - NCC(v) (the paper writes it unweighted: 1).
    coarseness : float
        w_s, per unit of :func:`coarseness` (0..1).
    """

    vergence: float = 1.0
    stereo: float = 1.0
    registration: float = 1.0
    coarseness: float = 1.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, check_number(f"JointWeights.{f.name}", getattr(self, f.name), lo=0))


@dataclass
class JointCandidate:
    """One state (v, s) the criterion was evaluated at.

    Attributes
    ----------
    vergence_rad : float, rad
        Per-camera inward vergence.
    relative_width : float
        Depth-class width of the seeds (the paper's rule; NaN in the full-grid mode).
    fixation_point_home : (3,) ndarray, m
    range_vergence_m, range_stereo_m : float, m
        R_v(v) and R_s(s) from the left optic point (NaN: no stereo at the fixation pixel).
    ncc : float
        The registration curve at v.
    coarseness : float
        C(s), 0..1.
    terms : dict
        Each weighted term of the sum (``vergence``, ``stereo``, ``registration``, ``coarseness``).
    criterion : float
        Their sum.
    surface_index : int
        Which of :attr:`JointEstimate.surfaces` is this candidate's s.
    """

    vergence_rad: float
    relative_width: float
    fixation_point_home: np.ndarray
    range_vergence_m: float
    range_stereo_m: float
    ncc: float
    coarseness: float
    terms: dict
    criterion: float
    surface_index: int


@dataclass
class JointEstimate:
    """What :func:`estimate_jointly` evaluated and chose.

    Attributes
    ----------
    candidates : list of JointCandidate
    chosen : int
        Index of the candidate of least criterion (ties: the first, the two-step's state).
    surfaces : list of LocalSurface
        The distinct matches; ``surfaces[0]`` is the two-step loop's.
    focus_range_left_m, focus_range_right_m : float, m
        R_a(a_L), R_a(a_R): the fixation's settled focus ranges.
    tolerance : float
        The agreement tolerance (relative) the disagreement terms are measured in.
    weights : JointWeights
        The weights the criterion was evaluated with.
    """

    candidates: list
    chosen: int
    surfaces: list
    focus_range_left_m: float
    focus_range_right_m: float
    tolerance: float
    weights: JointWeights = field(default_factory=JointWeights)

    @property
    def choice(self) -> JointCandidate:
        return self.candidates[self.chosen]

    @property
    def surface(self) -> LocalSurface:
        """The chosen local surface."""
        return self.surfaces[self.choice.surface_index]

    @property
    def fixation_point_home(self) -> np.ndarray:
        return self.choice.fixation_point_home

    @property
    def focus_disagreement(self) -> float:
        """w_LR's |R_a(a_L) - R_a(a_R)| in tolerances (the same for every candidate; not summed)."""
        return _disagreement(self.focus_range_left_m, self.focus_range_right_m, self.tolerance)

    def table(self, *, vergence_step_rad: float = VERGENCE_STEP_RAD) -> pd.DataFrame:
        """Every state evaluated, a row each: its vergence offset from the two-step state (motor
        steps), seed width, ranges (m), NCC, weighted terms, criterion and whether it was chosen."""
        v0 = self.candidates[0].vergence_rad
        return pd.DataFrame([{"vergence_offset_steps": (c.vergence_rad - v0) / vergence_step_rad,
                              "relative_width": c.relative_width, "range_vergence_m": c.range_vergence_m,
                              "range_stereo_m": c.range_stereo_m, "ncc": c.ncc, **c.terms,
                              "criterion": c.criterion, "chosen": i == self.chosen}
                             for i, c in enumerate(self.candidates)])

    def log_row(self, vergence_step_rad: float = VERGENCE_STEP_RAD) -> dict:
        """The choice in a fixation log's columns (``joint_*``)."""
        c, two_step = self.choice, self.candidates[0]
        return {"joint_candidates": len(self.candidates), "joint_matches": len(self.surfaces) - 1,
                "joint_vergence_offset_steps": (c.vergence_rad - two_step.vergence_rad) / vergence_step_rad,
                "joint_relative_width": c.relative_width, "joint_criterion": c.criterion,
                "joint_two_step_criterion": two_step.criterion, "joint_coarseness": c.coarseness,
                "joint_moved_mm": 1e3 * float(np.linalg.norm(c.fixation_point_home - two_step.fixation_point_home))}


def coarseness(surface: LocalSurface, *, roughness_px: float = ROUGHNESS_PX) -> float:
    """C(s): how coarse the stereo surface is over the whole view, 0 (smooth everywhere) .. 1.

    Per pixel, ``min(1, |d - median5(d)| / roughness_px)`` where stereo gave a disparity d
    (median5: the 5 x 5 median of the valid disparities), 1 where it gave none; the mean
    over the image. A wrong seed that fuses nothing, and one that fuses noise, are both coarse.

    Parameters
    ----------
    surface : LocalSurface
    roughness_px : float, px
    """
    roughness_px = check_number("roughness_px", roughness_px, lo=0, lo_open=True)
    d = np.where(surface.valid, surface.disparity, 0).astype(np.float32)
    median = cv2.medianBlur(d, 5)
    rough = np.where(surface.valid, np.minimum(1.0, np.abs(d - median) / roughness_px), 1.0)
    return float(rough.mean())


def stereo_range(surface: LocalSurface, point_home, optic_home, *, half_window_px: int = 4) -> float:
    """R_s(s): the stereo surface's range (m) from ``optic_home`` at the pixel of ``point_home``.

    The median distance from ``optic_home`` of the surface's points within
    ``half_window_px`` of where ``point_home`` projects into the pair's left image; NaN
    when none is valid there (or it projects off the image or behind the camera).
    """
    pixel = surface.project_left(transform_points(invert_transform(surface.left_cam2home),
                                                  np.asarray(point_home, float)))
    if not np.all(np.isfinite(pixel)):
        return math.nan
    row, col = (int(round(v)) for v in pixel)
    h, w = surface.valid.shape
    r0, r1 = max(row - half_window_px, 0), min(row + half_window_px + 1, h)
    c0, c1 = max(col - half_window_px, 0), min(col + half_window_px + 1, w)
    if r0 >= r1 or c0 >= c1:
        return math.nan
    points = surface.P_home[r0:r1, c0:c1][surface.valid[r0:r1, c0:c1]]
    if not len(points):
        return math.nan
    return float(np.median(np.linalg.norm(points - np.asarray(optic_home, float), axis=1)))


def ncc_at(curve, vergence_rad: float) -> float:
    """The registration curve's NCC at a vergence (rad): the parabola through the three nearest samples.

    Parameters
    ----------
    curve : NCCCurve
        Its samples (a curve of fewer than three, cut short by the vergence travel, is
        interpolated linearly).
    vergence_rad : float, rad
        Inside the sampled range.

    Raises
    ------
    ValueError
        A vergence outside the sampled range.
    """
    v, score = np.asarray(curve.vergence_rad, float), np.asarray(curve.score, float)
    if not v.min() - 1e-12 <= vergence_rad <= v.max() + 1e-12:
        raise ValueError(f"vergence {vergence_rad!r} rad lies outside the curve's {v.min()!r}..{v.max()!r} rad")
    if len(v) < 3:
        return float(np.interp(vergence_rad, v, score))
    i = int(np.clip(np.argmin(np.abs(v - vergence_rad)), 1, len(v) - 2))
    coefficients = np.polyfit(v[i - 1:i + 2] - v[i], score[i - 1:i + 2], 2)
    return float(np.polyval(coefficients, vergence_rad - v[i]))


def _disagreement(a: float, b: float, tolerance: float) -> float:
    """|a - b| in tolerances of b, capped at :data:`MAX_DISAGREEMENT` (NaN: the cap)."""
    if not (math.isfinite(a) and math.isfinite(b) and b > 0):
        return MAX_DISAGREEMENT
    return min(abs(a - b) / (tolerance * b), MAX_DISAGREEMENT)


def candidate_vergences(curve, state, focus_range_left_m: float, *, neighbours: int = 1) -> list:
    """The vergences (rad) tried: the registered one, its whole-step neighbours, the focus-agreeing one.

    Parameters
    ----------
    curve : NCCCurve
        The fixation's registration.
    state : HeadState
        The fixated state (pan, tilt).
    focus_range_left_m : float, m
        R_a(a_L); the vergence whose left range equals it is added when it lies inside the curve.
    neighbours : int
        Whole-step samples each side of the best one.
    """
    v = [float(curve.refined_vergence_rad)]
    lo, hi = max(curve.best_index - neighbours, 0), min(curve.best_index + neighbours, len(curve.score) - 1)
    v += [float(curve.vergence_rad[i]) for i in range(lo, hi + 1)]
    v_focus = _vergence_at_range(state, focus_range_left_m, float(curve.vergence_rad[0]),
                                 float(curve.vergence_rad[-1]))
    if v_focus is not None:
        v.append(v_focus)
    return list(dict.fromkeys(round(x, 12) for x in v))


def _vergence_at_range(state, range_m: float, v0: float, v1: float) -> float | None:
    """The symmetric vergence in [v0, v1] whose left range is ``range_m`` (bisection), or None."""
    if not math.isfinite(range_m):
        return None
    lo, hi = sorted((v0, v1))
    left = lambda v: vergence_ranges(state, vergence_left=v, vergence_right=v)[0] - range_m  # noqa: E731
    if lo <= 0 or left(lo) * left(hi) > 0:
        return None
    for _ in range(60):  # the range falls as the vergence grows
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if left(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def candidate_widths(mode: str, relative_width: float) -> tuple:
    """The seeds' depth-class widths tried: the paper's and twice it (paper mode); NaN in full grid."""
    return (relative_width, 2 * relative_width) if mode == "paper" else (math.nan,)


def joint_criterion(*, focus_range_left_m, range_vergence_m, range_stereo_m, ncc, surface_coarseness, tolerance,
                    weights: JointWeights) -> dict:
    """The weighted terms of the Section 4.2.2 criterion at one state, and their sum (``total``)."""
    terms = {"vergence": weights.vergence * _disagreement(focus_range_left_m, range_vergence_m, tolerance),
             "stereo": weights.stereo * _disagreement(focus_range_left_m, range_stereo_m, tolerance),
             "registration": weights.registration * (1.0 - float(ncc)),
             "coarseness": weights.coarseness * float(surface_coarseness)}
    return {**terms, "total": float(sum(terms.values()))}


def _seeds(surface: LocalSurface, depth_m: float, width: float, min_confidence: float):
    grid = surface.grid_left
    if surface.mode == "paper":
        return paper_seeds(grid.depth_m, depth_m, surface.fixation_cell, relative_width=width)
    return full_grid_seeds(grid.depth_m, grid.confidence, min_confidence=min_confidence, fixation_depth_m=depth_m,
                           fixation_cell=surface.fixation_cell)


class _Matches:
    """The distinct matches of the candidates' seeds (the two-step's first), by quantised prior."""

    def __init__(self, two_step: LocalSurface, matcher: dict):
        self.surfaces, self.keys, self.matcher = [two_step], [self._key(two_step.seeds, two_step)], matcher

    @staticmethod
    def _key(seeds, surface) -> bytes:
        disparity = focal_length_px(surface.state.zoom) * BASELINE_M / seeds.depth_m   # the parallel pair's
        return np.where(seeds.mask, np.round(disparity / PRIOR_QUANTUM_PX), -1).astype(np.int64).tobytes()

    def index(self, seeds) -> int:
        key = self._key(seeds, self.surfaces[0])
        if key not in self.keys:
            self.surfaces.append(reseed(self.surfaces[0], seeds, **self.matcher))
            self.keys.append(key)
        return self.keys.index(key)


def estimate_jointly(record, two_step: LocalSurface, *, weights: JointWeights | None = None,
                     relative_width: float = 0.05, min_confidence: float = 0.2, neighbours: int = 1,
                     matcher: dict | None = None) -> JointEstimate:
    """Choose the fixation point and the local surface together by the Section 4.2.2 criterion.

    Parameters
    ----------
    record : FixationRecord
        A successful fixation (its registration curve, fixated state and settled attempt).
    two_step : LocalSurface
        The two-step loop's surface at that fixation ("paper" or "full_grid" seeds); its
        pair serves every candidate (no frame is grabbed).
    weights : JointWeights, optional
    relative_width : float
        The paper's depth-class width; twice it is tried too (paper mode).
    min_confidence : float
        The full-grid seeds' focus-peak prominence.
    neighbours : int
        Whole vergence steps each side of the registered one.
    matcher : dict, optional
        ``half_width``, ``backend``, ``matcher_options``, ``hypotheses`` of
        :func:`vsrlib.observer.estimate.stereo.reseed` (default: the two-step surface's).

    Returns
    -------
    JointEstimate
        Candidate 0 is the two-step loop's own state (registered vergence, paper width).

    Raises
    ------
    ValueError
        A fixation without a registration, or a surface without a focus grid or fixation cell.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 4.2.2 and 5.
    """
    weights = JointWeights() if weights is None else weights
    if record.ncc is None or record.fixated_state is None or not record.attempts:
        raise ValueError("estimate_jointly needs a registered fixation (record.ncc and record.fixated_state)")
    if two_step.grid_left is None or two_step.fixation_cell is None or two_step.mode not in ("paper", "full_grid"):
        raise ValueError(f"estimate_jointly needs a paper or full-grid surface with its focus grid and fixation "
                         f"cell, got mode {two_step.mode!r}")
    state, settled = record.fixated_state, record.attempts[-1]
    focus_left, tol = float(settled.focus_range_left), float(settled.tolerance)
    optic = optic_point(state, "left")
    stereo_left2home = camera2home(two_step.state, "left")   # the physical camera the focus grid was taken with
    matches = _Matches(two_step, dict(matcher or {}))
    vergences = candidate_vergences(record.ncc, state, focus_left, neighbours=neighbours)
    candidates = []
    for v in vergences:
        F = vergence_point(state, vergence_left=v, vergence_right=v)
        depth = float(transform_points(invert_transform(stereo_left2home), F)[2])
        ncc = ncc_at(record.ncc, v)
        for width in candidate_widths(two_step.mode, relative_width):
            k = matches.index(_seeds(two_step, depth, width, min_confidence))
            s = matches.surfaces[k]
            c, r_s = coarseness(s), stereo_range(s, F, optic)
            r_v = float(np.linalg.norm(F - optic))
            terms = joint_criterion(focus_range_left_m=focus_left, range_vergence_m=r_v, range_stereo_m=r_s,
                                    ncc=ncc, surface_coarseness=c, tolerance=tol, weights=weights)
            total = terms.pop("total")
            candidates.append(JointCandidate(v, width, F, r_v, r_s, ncc, c, terms, total, k))
    chosen = int(np.argmin([c.criterion for c in candidates]))
    surfaces = [_with_fixation(s, candidates[chosen]) if i == candidates[chosen].surface_index else s
                for i, s in enumerate(matches.surfaces)]
    return JointEstimate(candidates, chosen, surfaces, focus_left, float(settled.focus_range_right), tol, weights)


def _with_fixation(surface: LocalSurface, candidate: JointCandidate) -> LocalSurface:
    """The chosen surface carrying the chosen fixation point's depth and pixel, and the pair's frames."""
    P = transform_points(invert_transform(surface.left_cam2home), candidate.fixation_point_home)
    pixel = tuple(float(v) for v in surface.project_left(P))
    return dataclasses.replace(surface, fixation_depth_m=float(P[2]), fixation_pixel=pixel)
