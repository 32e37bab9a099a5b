"""What the home origin sees: the merge filter's line-of-sight test (``home_visibility``).

The map is a range image about the home origin: a cell holds the nearest surface along its
direction. Its points come from the left camera, 0.14 m to the left of home, and just left
of a pole the left camera sees wall that home sees the pole in front of; merged, those
points put the wall's range on the pole's directions (gross errors of 60 %). With
``MergeFilterOptions(home_visibility=True)`` the merge filter keeps only the points home
can see:

* :func:`hidden_from_home`: a nearer surface the left camera matched (or ranged by focus)
  stands in front of the line of sight from home, with a rim for the near surface's
  edge, which the matcher places too far right;
* the same test cannot follow a line of sight past the right edge of the left image: a
  point whose line leaves the image before it comes as near as the nearest surface of
  its rows (:func:`nearest_by_rows`) is dropped (a pole just outside the image);
* :func:`behind_the_map`: a point farther than a surface the map already holds in its
  direction is hidden by that surface (an earlier view matched the pole that this view
  missed).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3.3 (patches merged into
   one composite map of the home frame) and Figure 3 (lines of sight and occlusion).
"""

from __future__ import annotations

import numpy as np

from vsrlib.common.head import BASELINE_M
from vsrlib.common.optics import focal_length_px
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.observer.estimate.seed_hypotheses import fine_prior
from vsrlib.observer.estimate.stereo import LocalSurface
from vsrlib.observer.map.field import angles_from_points
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["HOME_VISIBILITY_MARGIN_PX", "HOME_VISIBILITY_EDGE_MARGIN_PX", "HOME_VISIBILITY_RIM_PX",
           "HOME_VISIBILITY_NEAREST_PERCENTILE", "HOME_VISIBILITY_BAND_ROWS", "HOME_VISIBILITY_FOCUS_MARGIN",
           "hidden_from_home", "nearest_by_rows", "visible_from_home", "behind_the_map"]

HOME_VISIBILITY_MARGIN_PX = 1.0
"""Disparity (px) by which a matched surface must stand in front of a line of sight from home to
block it (:func:`hidden_from_home`): the matcher's noise on one surface is a fraction of a pixel."""

HOME_VISIBILITY_EDGE_MARGIN_PX = 3.0
"""Disparity margin (px) of a matched surface counted ``edge_px`` pixels along its row
(:func:`hidden_from_home`): a slanted surface whose disparity grows by less than 0.5 px per column
(a corridor's wall) never blocks itself."""

HOME_VISIBILITY_RIM_PX = 16
"""How far (px) left of its matched pixels a near surface may reach (:func:`hidden_from_home`'s
``edge_px`` in the merge filter, with a margin of 0.5 px per pixel of it): its rim is matched too
far right, with the far surface's disparity, and a line of sight from home just past the matched
rim is hidden by the true one. On the thin-occluders scene a pole's left rim was matched with the
disparity of the surface behind it 6 to 11 px into the pole (seed 0). The views of its
twelve-fixation run (seed 0) replayed through the filter leave field gross errors of 0.24 % with
10 px, 0.16 % with 12, 0.05 % with 16 and 0.02 % with 20, at coverage 0.618, 0.615, 0.610 and
0.605; the lab's views (seed 0) keep 0.918 to 0.917. 16 is the least of these under the 0.1 % the
gross errors are held to."""

HOME_VISIBILITY_NEAREST_PERCENTILE = 99.5
"""The percentile of the matched disparities round a row taken as its nearest surface
(:func:`nearest_by_rows`, :func:`hidden_from_home`'s ``nearest_px``): a line of sight from home that
leaves the left image on the right before it comes that near cannot be checked, and its point is
dropped."""

HOME_VISIBILITY_BAND_ROWS = 32
"""Rows above and below a row whose matched disparities give its nearest surface (:func:`nearest_by_rows`).
The whole view's nearest surface instead (the lab's table edge below the barrel) cost the lab's
replayed map (seed 0, twelve fixations) 1.3 points of coverage, the band 0.1."""

HOME_VISIBILITY_FOCUS_MARGIN = 0.1
"""Relative disparity by which a surface ranged by focus alone must stand in front of a line of
sight from home to block it (:func:`hidden_from_home`)."""


def hidden_from_home(disparity: np.ndarray, origin_left, *, baseline_m: float = BASELINE_M,
                     margin_px: float = HOME_VISIBILITY_MARGIN_PX, focus_disparity=None,
                     focus_margin: float = HOME_VISIBILITY_FOCUS_MARGIN, edge_px: int = 6,
                     edge_margin_px: float = HOME_VISIBILITY_EDGE_MARGIN_PX,
                     nearest_px: float | np.ndarray | None = None) -> np.ndarray:
    """Left-image pixels whose point the home origin does not see: a nearer matched surface is in the way.

    The map holds, per direction about the home origin, the nearest surface (a range
    image), but the points come from the left camera, 0.14 m to the left of home: just
    left of a pole or a barrel the left camera sees the wall that home sees the pole in
    front of, and merged, those wall points would fill the pole's directions with the
    wall's range. On a parallel pair the home origin lies on the baseline, so the line
    of sight from home to the point of pixel (row, u_P) at disparity d_P projects onto the
    same row, its point at disparity d onto column u_P + (d - d_P) / 2 (d > d_P). A
    matched pixel (row, u) to the right blocks it when its disparity exceeds
    ``d_P + 2 (u - u_P) + margin_px``: that surface lies in front of the line of sight.
    One pass per row: the running maximum, from the right, of ``d_u - 2 u``. The test is
    conservative: a line of sight that passes *behind* a near surface, as the left camera
    sees it, counts as blocked (how deep the surface reaches, no camera saw); on a view of
    the thin-occluders scene about a third of the points it drops with its defaults were
    visible from home (0.73 with the merge filter's rim and ``nearest_px``, which drop
    every point hidden there).

    Parameters
    ----------
    disparity : (H, W) float ndarray, px
        The matched disparities of the parallel pair (NaN where none): every match the
        matcher accepted, not only those merged, so that a thin surface the merge filter
        drops still hides what is behind it.
    origin_left : (3,) array_like, m
        The home origin in the left camera frame; it must lie on the baseline (x axis),
        as on the paper's parallel pair, ``(baseline / 2, 0, 0)``.
    baseline_m : float, m
    margin_px : float, px
        How far in front of the line of sight (in disparity) a matched surface must be.
    focus_disparity : (H, W) float ndarray, px, optional
        Disparities of the focus cue (the fine focus grid's, NaN where none): a thin
        surface whose pixels the matcher gave the wrong disparity (carried over from the
        wall) blocks by its focus depth, which must stand ``focus_margin`` (relative) in
        front of the line of sight: focus at 17.5 mm is a few per cent off, a pole 60 %
        nearer than the wall.
    focus_margin : float
        Relative disparity margin of the focus evidence.
    edge_px : int, px
        A near surface's left edge is matched up to this many pixels too far right (the
        far surface's disparity carried onto its rim): each blocker (a matched disparity
        or the focus evidence) also blocks from the ``edge_px`` pixels on its left, by
        ``edge_margin_px`` less. The merge filter passes :data:`HOME_VISIBILITY_RIM_PX`;
        0 turns this off.
    edge_margin_px : float, px
    nearest_px : float or (H,) float ndarray, px, optional
        The disparity of the nearest surface the view may hold (per row, NaN: no bound). A
        line of sight from home reaches the right edge of the left image before it comes nearer than that when
        ``u_P + (nearest_px - d_P) / 2 > W - 1``: past the edge no pixel shows what lies on
        it (a pole just outside the image), so the point counts as hidden. None (the
        default) counts such lines of sight as free.

    Returns
    -------
    (H, W) bool ndarray
        True where a matched pixel's point is hidden from home; False elsewhere.

    Raises
    ------
    ValueError
        The home origin not on the left camera's x axis.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3.3 (patches merged into
       one composite map of the home frame) and Figure 3 (lines of sight and occlusion).
    """
    origin = np.asarray(origin_left, float).reshape(3)
    if abs(origin[1]) > 1e-6 or abs(origin[2]) > 1e-6:
        raise ValueError(f"origin_left must lie on the left camera's x axis (the baseline), got {origin.tolist()}")
    d = np.asarray(disparity, float)
    # d_P + 2 (u - u_P) in units of the half-baseline's parallax: 2 = baseline / (origin x)
    gain = baseline_m / origin[0]
    cols = np.arange(d.shape[1], dtype=float)[None, :]
    # each blocker's disparity less its margin: the matched surfaces', and the focus evidence's
    blockers = np.where(np.isfinite(d), d - margin_px, -np.inf)
    if focus_disparity is not None:
        f = np.asarray(focus_disparity, float)
        if f.shape != d.shape:
            raise ValueError(f"focus_disparity must have the disparity's shape {d.shape}, got {f.shape}")
        blockers = np.maximum(blockers, np.where(np.isfinite(f), f * (1.0 - focus_margin), -np.inf))
    g = blockers - gain * cols
    if edge_px:
        # a near surface's left edge is matched a few pixels too far right (the wall's disparity
        # carried onto it): each blocker also stands for the ``edge_px`` pixels on its left
        shifted = blockers.copy()
        for k in range(1, edge_px + 1):
            np.maximum(shifted[:, :-k], blockers[:, k:], out=shifted[:, :-k])
        g = np.maximum(g, shifted - edge_margin_px - gain * cols)
    ahead = np.maximum.accumulate(g[:, ::-1], axis=1)[:, ::-1]
    beyond = np.full_like(ahead, -np.inf)
    beyond[:, :-1] = ahead[:, 1:]            # the maximum over columns strictly to the right
    hidden = np.isfinite(d) & (beyond > d - gain * cols)
    if nearest_px is not None:
        if np.ndim(nearest_px) and np.shape(nearest_px) != d.shape[:1]:
            raise ValueError(f"nearest_px must be a number or one per row, shape {d.shape[:1]}, "
                             f"got shape {np.shape(nearest_px)}")
        nearest = np.asarray(nearest_px, float)
        nearest = nearest[:, None] if nearest.ndim else nearest     # one per row, along the columns
        with np.errstate(invalid="ignore"):
            hidden |= np.isfinite(d) & (cols + (nearest - d) / gain > d.shape[1] - 1)
    return hidden


def nearest_by_rows(disparity: np.ndarray, *, band: int = HOME_VISIBILITY_BAND_ROWS,
                    percentile: float = HOME_VISIBILITY_NEAREST_PERCENTILE) -> np.ndarray:
    """The nearest surface of each row's neighbourhood: a high percentile of its matched disparities.

    Parameters
    ----------
    disparity : (H, W) float ndarray, px
        NaN where no match.
    band : int, rows
        Rows within ``band`` above and below count (blocks of 16 rows share a value).
    percentile : float
        0..100.

    Returns
    -------
    (H,) float ndarray, px
        NaN where the band holds no match.
    """
    d = np.asarray(disparity, float)
    H = d.shape[0]
    out = np.full(H, np.nan)
    for r0 in range(0, H, 16):
        values = d[max(r0 - band, 0):min(r0 + 16 + band, H)]
        values = values[np.isfinite(values)]
        if values.size:
            out[r0:r0 + 16] = np.percentile(values, percentile)
    return out


def visible_from_home(local_surface: LocalSurface, keep: np.ndarray) -> np.ndarray:
    """``keep`` less the pixels hidden from the home origin (:func:`hidden_from_home`).

    Every match the matcher accepted blocks, and so does the fine focus lattice's evidence,
    each with a rim of :data:`HOME_VISIBILITY_RIM_PX`; each row's nearest surface is the
    :data:`HOME_VISIBILITY_NEAREST_PERCENTILE` percentile of the matches within
    :data:`HOME_VISIBILITY_BAND_ROWS` rows of it (:func:`nearest_by_rows`).
    """
    # a verged pair's rectified cameras sit at the physical optic points, whose midpoint home
    # is, so the home origin lies on the rectified baseline too (hidden_from_home checks it)
    origin = transform_points(invert_transform(local_surface.left_cam2home), np.zeros(3))
    disparity = np.where(local_surface.valid, np.asarray(local_surface.disparity, float), np.nan)
    fine = None if local_surface.grid_left is None else local_surface.grid_left.fine
    focus = None
    if fine is not None:
        focus = fine_prior(fine.depth_m, fine.confidence, fine.cell_windows,
                           focal_px=focal_length_px(local_surface.state.zoom), baseline_m=BASELINE_M,
                           image_shape=disparity.shape)
    nearest = nearest_by_rows(disparity)
    return keep & ~hidden_from_home(disparity, origin, focus_disparity=focus, edge_px=HOME_VISIBILITY_RIM_PX,
                                    edge_margin_px=0.5 * HOME_VISIBILITY_RIM_PX, nearest_px=nearest)


def behind_the_map(surface_map: SurfaceMap, P_home) -> np.ndarray:
    """Points behind a surface the map already holds in their direction: hidden from home.

    A cell holds the nearest surface seen along its direction, so a new point farther
    than the cell's estimate by more than the map's ``relative_tolerance`` lies behind a
    surface an earlier view mapped. Under the default merge such a point's patch replaces
    the cell when its summed confidence is larger, and the wall a camera beside home sees
    past a pole outweighs the pole's few points: on the thin-occluders scene (seed 2,
    twelve fixations, visibility = home with the rest of the filter but not this test) 526
    of the map's 1 569 gross cells had held the pole within 1 % before a later view's wall
    replaced it.

    Parameters
    ----------
    surface_map : SurfaceMap
    P_home : (..., 3) float ndarray, m
        NaN where there is no point.

    Returns
    -------
    (...) bool ndarray
        False where the cell is unmapped, outside the grid, or the point is NaN.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    P = np.asarray(P_home, float)
    if P.shape[-1:] != (3,):
        raise ValueError(f"P_home must be an (..., 3) array of home-frame points, got shape {P.shape}")
    with np.errstate(invalid="ignore"):
        azimuth, elevation, r = angles_from_points(P)
        rows, cols, inside = surface_map.cell_index(azimuth, elevation)
        known = surface_map.range_grid()[rows, cols]
        return inside & np.isfinite(r) & np.isfinite(known) & (r > known * (1.0 + surface_map.relative_tolerance))
