"""Which stereo points are merged into the map (Section 5, step 3: estimate, filter, merge).

The seeded matcher is accurate inside surfaces, but at depth edges a few pixels take
the disparity of the neighbouring surface (foreground fattening), and the map would
place barrel depths on wall directions. Before merging, a pixel is dropped when it
lies within ``edge_margin_px`` (6) of a region without disparity (holes of up to
``max_hole_px``, 64 pixels, whose rim fits one plane do not count) or of a disparity
jump: a step between 4-neighbours that departs by more than ``disparity_jump_px`` (3 px)
from the median step along its line (:func:`reliable_stereo_points`). A slanted surface
is kept however steep (the table top changes by 0.9 px of disparity per row at
17.5 mm, and its foreshortened texture leaves scattered holes and +-1 px noise), a step
onto another surface is not. The rule uses the disparity map alone. Each kept point's
confidence is the share of kept pixels in its 5 x 5 neighbourhood, so the interior of a
patch outweighs its fringes in the merge.

The options are one frozen dataclass, :class:`MergeFilterOptions`, the single source of
their defaults. :func:`surface_patch` moves the kept points to the home frame, and
:func:`searched_without_estimate` marks the directions stereo searched in vain (the loop
does not choose targets there).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 (step 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from vsrlib.common.head import BASELINE_M, camera2home
from vsrlib.common.optics import focal_length_px, pixel_directions
from vsrlib.common.transforms import transform_points
from vsrlib.common.validate import check_number
from vsrlib.observer.estimate.home_visibility import behind_the_map, visible_from_home
from vsrlib.observer.estimate.seed_hypotheses import local_census_costs
from vsrlib.observer.estimate.stereo import LocalSurface
from vsrlib.observer.estimate.uncertainty import range_sigma
from vsrlib.observer.map.field import angles_from_points
from vsrlib.observer.map.patch import patch_from_camera_points
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["FAILED_REGION_MIN_PX", "MergeFilterOptions", "reliable_stereo_points", "surface_patch",
           "patch_from_local_surface", "searched_without_estimate"]

FAILED_REGION_MIN_PX = 500
"""Size (pixels) from which a region searched in vain gets the wide ``failed_margin_px``."""


@dataclass(frozen=True)
class MergeFilterOptions:
    """Options of :func:`reliable_stereo_points`, the filter before merging (checked on creation).

    Attributes
    ----------
    edge_margin_px : int, px
        Margin (city-block distance) round regions without disparity and round
        disparity jumps, 0..100; 0 keeps every valid pixel.
    disparity_jump_px : float, px
        Largest departure (> 0) of a step between 4-neighbours from the local median
        step inside one surface.
    max_hole_px : int, px
        Largest hole (pixels, 4-connected, 0..1e6) that may count as a pinhole inside
        one surface rather than an edge; 0 treats every pixel without disparity as an edge.
    failed_margin_px : int, px
        Margin, along the rows, round regions of at least :data:`FAILED_REGION_MIN_PX`
        pixels searched in vain, 0..100.
    max_local_cost_ratio : float or None
        The local matching-cost test (> 0); None skips it.
    home_visibility : bool
        Drop the points the home origin cannot see past a nearer surface the left
        camera matched or the map holds
        (:mod:`vsrlib.observer.estimate.home_visibility`); False, the default, keeps them
        (the paper's merge).

    Raises
    ------
    TypeError, ValueError
        An option of the wrong type or out of range (named in the message).
    """

    edge_margin_px: int = 6
    disparity_jump_px: float = 3.0
    max_hole_px: int = 64
    failed_margin_px: int = 14
    max_local_cost_ratio: float | None = 0.5
    home_visibility: bool = False

    def __post_init__(self):
        if not isinstance(self.home_visibility, (bool, np.bool_)):
            raise ValueError(f"home_visibility must be True or False, got {self.home_visibility!r}")
        checked = {
            "edge_margin_px": check_number("edge_margin_px", self.edge_margin_px, lo=0, hi=100, integer=True),
            "disparity_jump_px": check_number("disparity_jump_px", self.disparity_jump_px, lo=0.0, lo_open=True),
            "max_hole_px": check_number("max_hole_px", self.max_hole_px, lo=0, hi=1_000_000, integer=True),
            "failed_margin_px": check_number("failed_margin_px", self.failed_margin_px, lo=0, hi=100, integer=True),
            "max_local_cost_ratio": (None if self.max_local_cost_ratio is None else
                                     check_number("max_local_cost_ratio", self.max_local_cost_ratio, lo=0.0,
                                                  lo_open=True)),
        }
        for name, value in checked.items():
            object.__setattr__(self, name, value)      # canonical int / float


def _check_options(options) -> MergeFilterOptions:
    if options is None:
        return MergeFilterOptions()
    if not isinstance(options, MergeFilterOptions):
        raise TypeError(f"options must be a vsrlib.observer.estimate.merge_filter.MergeFilterOptions or None, "
                        f"got {type(options).__name__}")
    return options


def _jumps(step: np.ndarray, *, axis: int, threshold: float, span: int = 7) -> np.ndarray:
    """Disparity steps between neighbours that depart from the surface's own slope.

    ``step`` holds the differences between neighbours along ``axis``; the local slope is
    their median over ``span`` neighbours along the same axis, so a steeply slanted but
    smooth surface (the table top: about 0.9 px per row) is not an edge, while a step
    onto another surface is. NaN steps (next to a pixel without disparity) are not
    jumps: the caller treats pixels without disparity as edges anyway.
    """
    finite = np.isfinite(step)
    size = [1, 1]
    size[axis] = span
    slope = ndimage.median_filter(np.where(finite, step, 0.0), size=tuple(size), mode="nearest")
    return finite & (np.abs(np.where(finite, step, 0.0) - slope) > threshold)


def _pinholes(missing: np.ndarray, disparity: np.ndarray, *, max_hole_px: int, tolerance: float) -> np.ndarray:
    """Pixels of small holes that lie inside one smooth surface, (H, W) bool.

    A hole (a 4-connected component of ``missing`` of at most ``max_hole_px`` pixels,
    off the image border) is a pinhole when the disparities round it (its 8-neighbours
    with a disparity) fit one plane ``d = a + b row + c col`` to within ``tolerance``
    px: a slanted surface with a foreshortened texture leaves many such holes. A hole
    between two surfaces (at a depth edge, say a barrel's rim over the wall behind) has
    both round it and fits no plane, so it stays an edge.
    """
    labels, n = ndimage.label(missing)
    out = np.zeros(missing.shape, bool)
    if n == 0:
        return out
    sizes = np.bincount(labels.ravel(), minlength=n + 1)
    small = sizes <= max_hole_px
    small[0] = False
    small[np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))] = False
    if not small.any():
        return out
    # each disparity pixel next to a small hole belongs to the ring of (one of) its holes
    ring_label = ndimage.grey_dilation(np.where(small[labels], labels, 0), size=(3, 3))
    ring = np.isfinite(disparity) & (ring_label > 0)
    lab = ring_label[ring]
    rows, cols = np.nonzero(ring)
    d = disparity[ring]
    count = np.bincount(lab, minlength=n + 1).astype(float)
    safe = np.maximum(count, 1.0)
    # centred coordinates per hole keep the 3 x 3 normal equations well conditioned
    r = rows - (np.bincount(lab, rows, n + 1) / safe)[lab]
    c = cols - (np.bincount(lab, cols, n + 1) / safe)[lab]

    def total(values):
        return np.bincount(lab, values, n + 1)

    A = np.stack([np.stack([count, total(r), total(c)], -1),
                  np.stack([total(r), total(r * r), total(r * c)], -1),
                  np.stack([total(c), total(r * c), total(c * c)], -1)], -2)
    b = np.stack([total(d), total(r * d), total(c * d)], -1)
    fit = (count >= 6) & small & (np.abs(np.linalg.det(A)) > 1e-6)
    coef = np.zeros((n + 1, 3))
    coef[fit] = np.linalg.solve(A[fit], b[fit][..., None])[..., 0]
    residual = np.abs(d - (coef[lab, 0] + coef[lab, 1] * r + coef[lab, 2] * c))
    worst = np.zeros(n + 1)
    np.maximum.at(worst, lab, residual)
    pinhole = fit & (worst <= tolerance)
    return pinhole[labels]


def _wide_failures(edge: np.ndarray, local_surface: LocalSurface) -> np.ndarray:
    """Edge pixels the matcher searched in vain, in regions of at least FAILED_REGION_MIN_PX."""
    match = local_surface.match
    searched = (np.asarray(match.searched_min) >= 0 if match is not None
                else np.isfinite(np.asarray(local_surface.prior, float)))
    failed = edge & searched
    if failed.any():
        # only wide failures: a surface whose disparity lay outside the window, not a
        # textureless patch or a cluster of pinholes
        labels, n = ndimage.label(failed)
        failed &= (np.bincount(labels.ravel(), minlength=n + 1) >= FAILED_REGION_MIN_PX)[labels] & (labels > 0)
    return failed


def _away_from_edges(local_surface: LocalSurface, valid: np.ndarray, options: MergeFilterOptions) -> np.ndarray:
    """Valid pixels farther than the margins from holes, jumps and regions searched in vain."""
    if options.edge_margin_px == 0:
        return valid.copy()
    disparity = np.where(valid, np.asarray(local_surface.disparity, float), np.nan)
    edge = ~valid
    if options.max_hole_px > 0:
        edge &= ~_pinholes(edge, disparity, max_hole_px=options.max_hole_px, tolerance=options.disparity_jump_px)
    failed = _wide_failures(edge, local_surface)
    jump_rows = _jumps(np.diff(disparity, axis=0), axis=0, threshold=options.disparity_jump_px)
    jump_cols = _jumps(np.diff(disparity, axis=1), axis=1, threshold=options.disparity_jump_px)
    edge[:-1] |= jump_rows
    edge[1:] |= jump_rows
    edge[:, :-1] |= jump_cols
    edge[:, 1:] |= jump_cols
    near_edge = ndimage.binary_dilation(edge, iterations=options.edge_margin_px)
    if options.failed_margin_px > options.edge_margin_px and failed.any():
        # along the epipolar lines only: the matcher's disparities spread along them
        near_edge |= ndimage.binary_dilation(failed, structure=np.ones((1, 3), bool),
                                             iterations=options.failed_margin_px)
    return valid & ~near_edge


def _pass_local_cost(local_surface: LocalSurface, keep: np.ndarray, max_ratio: float) -> np.ndarray:
    """``keep`` less the pixels whose 9 x 9 census cost exceeds ``max_ratio`` of the chance level."""
    disparity = np.where(keep, np.asarray(local_surface.disparity, float), np.nan)
    cost, above, below = local_census_costs(local_surface.left, local_surface.right,
                                            (disparity, disparity + 9.0, disparity - 9.0), box=9)
    chance = 0.5 * (above + below)
    with np.errstate(invalid="ignore"):
        # where a shifted match falls off the image (inf) the test has no chance level: keep
        return keep & ~(np.isfinite(chance) & (cost > max_ratio * chance))


def reliable_stereo_points(local_surface: LocalSurface, *, options: MergeFilterOptions | None = None,
                           surface_map: SurfaceMap | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Stereo pixels safe to merge, and their confidence.

    A pixel is dropped when it lies within ``edge_margin_px`` (city-block distance)
    of a region without disparity or of a disparity jump between two 4-neighbours:
    at depth edges the matcher gives a few pixels the disparity of the neighbouring
    surface. A jump is a step that departs by more than ``disparity_jump_px`` from the
    median step of the 7 neighbours along the same line, so that a smooth surface
    however slanted is kept (the table top changes by about 0.9 px per row at 17.5 mm).
    Holes of at most ``max_hole_px`` pixels whose surrounding disparities fit one plane
    (within ``disparity_jump_px``) are not regions without disparity: a foreshortened
    texture (the table top again) leaves many such pinholes, and dilating each would
    erase the surface; a hole between two surfaces fits no plane and stays an edge.
    Next to pixels the matcher searched and left without disparity the margin is the
    wider ``failed_margin_px``: that is where a surface whose true disparity lay outside
    the window meets the one matched, and the matcher's smoothness carries the matched
    surface's disparity up to a dozen pixels across the boundary (measured at the
    barrel's rim over the wall in a paper-mode patch). Last, a pixel is dropped when the
    census cost of its match, averaged over 9 x 9 pixels, exceeds
    ``max_local_cost_ratio`` times that of the disparities 9 px either side (a wrong
    surface carried over matches no better than chance). With ``home_visibility`` the
    points home cannot see are dropped too
    (:func:`vsrlib.observer.estimate.home_visibility.visible_from_home`, and
    :func:`~vsrlib.observer.estimate.home_visibility.behind_the_map` when a map is
    given). The confidence of a kept pixel is the share of kept pixels in its 5 x 5
    neighbourhood (0..1).

    Parameters
    ----------
    local_surface : LocalSurface
        From :func:`vsrlib.observer.estimate.stereo.estimate_local_surface`.
    options : MergeFilterOptions, optional
        The margins and thresholds (default ``MergeFilterOptions()``).
    surface_map : SurfaceMap, optional
        The map the points are about to be merged into; with ``home_visibility`` the
        points behind a surface it holds are dropped. None skips that test.

    Returns
    -------
    keep : (H, W) bool ndarray
    confidence : (H, W) float ndarray
        0 where not kept.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3.3 (merging only what
       the local surface estimate supports).
    """
    if not isinstance(local_surface, LocalSurface):
        raise TypeError(f"local_surface must be a vsrlib.observer.estimate.stereo.LocalSurface, "
                        f"got {type(local_surface).__name__}")
    options = _check_options(options)
    valid = np.asarray(local_surface.valid, bool) & np.all(np.isfinite(local_surface.P_left), axis=2)
    keep = _away_from_edges(local_surface, valid, options)
    if options.max_local_cost_ratio is not None and keep.any():
        keep = _pass_local_cost(local_surface, keep, options.max_local_cost_ratio)
    if options.home_visibility and keep.any():
        keep = visible_from_home(local_surface, keep)
        if surface_map is not None:
            keep &= ~behind_the_map(surface_map, local_surface.P_home)
    confidence = ndimage.uniform_filter(keep.astype(float), size=5, mode="constant")
    confidence = np.where(keep, np.clip(confidence, 0.0, 1.0), 0.0)
    return keep, confidence


def surface_patch(local_surface: LocalSurface, confidence: np.ndarray, *, fixation: int, with_sigma: bool = False):
    """The home-frame :class:`~vsrlib.observer.map.patch.SurfacePatch` of the points with ``confidence`` > 0.

    The left-camera point image is moved to the home frame by the pose the pair was
    grabbed at (rigid transform only, Section 5 step 3); ``confidence`` (H, W) is the
    weight of each point in the merge (:func:`reliable_stereo_points`). With
    ``with_sigma`` each point carries its range's standard deviation
    (:func:`vsrlib.observer.estimate.uncertainty.range_sigma`), for a map that fuses by
    inverse variance; a point without a finite one is left out.
    """
    state = local_surface.state
    return patch_from_camera_points(local_surface.P_left, confidence, local_surface.left_cam2home,
                                    camera2home(state, "right"), zoom_m=state.zoom, fixation=fixation,
                                    cue="stereo", sigma=range_sigma(local_surface) if with_sigma else None)


def patch_from_local_surface(local_surface: LocalSurface, *, fixation: int,
                             options: MergeFilterOptions | None = None):
    """A home-frame :class:`~vsrlib.observer.map.patch.SurfacePatch` from a local surface.

    The reliable pixels (:func:`reliable_stereo_points`) of the left-camera point
    image are moved to the home frame (:func:`surface_patch`).

    Parameters
    ----------
    local_surface : LocalSurface
    fixation : int
        The fixation number recorded as the points' provenance.
    options : MergeFilterOptions, optional
        The filter's options (default ``MergeFilterOptions()``).

    Returns
    -------
    patch : SurfacePatch or None
        None when no pixel is left.
    n_kept : int
        Points in the patch.
    """
    keep, confidence = reliable_stereo_points(local_surface, options=options)
    if not keep.any():
        return None, 0
    patch = surface_patch(local_surface, confidence, fixation=fixation)
    return patch, len(patch)


def searched_without_estimate(local_surface: LocalSurface, keep: np.ndarray, surface_map: SurfaceMap, *,
                              half_width: int = 6, subsample: int = 2) -> np.ndarray:
    """Map cells that stereo searched in this pair and left without a reliable point.

    A left-image pixel was *searched* when it had an initial disparity (a seed) and
    its whole search window lies inside the right image. Where such a pixel is not
    kept (:func:`reliable_stereo_points`), its direction, cast at the seed depth from
    the left camera into the home frame, is marked. Looking there again from nearly
    the same place would search the same windows, so
    :func:`vsrlib.observer.loop.reconstruct` does not choose targets there while they
    stay unmapped (in the paper's rectangle mode only the rectangle was searched; in
    the full-grid mode every confident cell).

    Parameters
    ----------
    local_surface : LocalSurface
    keep : (H, W) bool ndarray
        The pixels merged into the map.
    surface_map : SurfaceMap
        Gives the direction grid.
    half_width : int, px
        The matcher's search half-width.
    subsample : int
        Every ``subsample``-th pixel in each direction is cast (cells are 2.4 px at
        17.5 mm, so 2 leaves no holes).

    Returns
    -------
    searched : (n_el, n_az) bool ndarray
    """
    prior = np.asarray(local_surface.prior, float)[::subsample, ::subsample]
    keep = np.asarray(keep, bool)[::subsample, ::subsample]
    rows = np.arange(0, local_surface.prior.shape[0], subsample)[:, None]
    cols = np.arange(0, local_surface.prior.shape[1], subsample)[None, :]
    with np.errstate(invalid="ignore"):
        searched = np.isfinite(prior) & (prior > 0) & (cols - prior - half_width >= 0) & ~keep
    out = np.zeros(surface_map.shape, bool)
    if not searched.any():
        return out
    r, c = np.nonzero(searched)
    zoom = local_surface.state.zoom
    depth = focal_length_px(zoom) * BASELINE_M / prior[r, c]
    rect = local_surface.rectification          # a verged pair's rectified camera: its own principal point
    rays = pixel_directions(zoom, rows[r, 0], cols[0, c]) if rect is None else rect.pixel_directions(rows[r, 0],
                                                                                                       cols[0, c])
    P_left = rays * depth[:, None]
    az, el, _ = angles_from_points(transform_points(local_surface.left_cam2home, P_left))
    rr, cc, inside = surface_map.cell_index(az, el)
    out[rr[inside], cc[inside]] = True
    return out
