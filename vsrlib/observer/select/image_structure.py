"""Image-structure target criteria: what the last wide image and the map show about a candidate.

Section 4.1.2 lists eight criteria for choosing the next fixation point; the paper's model
"incorporates criteria (1, 4, 6-8), but excludes the more complex criteria (2, 3, 5) which
will be included in a later version". This module scores candidate viewing directions by
two of those three, as plain functions on arrays, each giving an (N,) array of terms in
0..1 (1 the most promising) that :func:`vsrlib.observer.select.targets.select_target`
adds to f(P) with the weights k5 and k6:

* criterion 2, *2D image characteristics* (:func:`image_structure_score`): the texture or
  edge content a candidate's view is expected to hold, the mean Sobel gradient energy in a
  window about the candidate's projection into the last wide (17.5 mm) left image the
  observer grabbed, measured against the sensor noise's own gradient energy (the noise
  estimated from that image, :func:`noise_floor_sigma`). Fixations and stereo need texture
  (the focus search refuses a textureless window, the matcher has nothing to match); the
  psychological findings (e)-(g) of Section 4.1.1 point the same way (fixations gather at
  vertices and informative detail).
* criterion 5, *object boundaries* (:func:`boundary_score`): "when the selected point lies
  across an object boundary, any known qualitative relative distance information should be
  used to select a new object for fixation". A candidate whose border cell has, within a
  small disc on the map, mapped cells of another surface segment at a range that jumps by
  more than the map's ``discontinuity`` fraction sits on an object boundary; it scores by
  the share of those cells that lie *behind* it, so the nearer object is preferred
  (criterion 6: scan from near objects to farther ones).

Criterion 3, *temporal changes* (finding (h): a sudden peripheral stimulus draws a saccade),
is left out: it needs a moving scene, and the scenes here are stationary (the paper's
footnote 1: "our domain of research is presently limited to the case of stationary scenes").

Both scores are observer quantities: an 8-bit image grabbed through the head, the camera
pose the observer commanded (its cam2home), the datasheet intrinsics
(:func:`vsrlib.common.optics.project`) and the composite map.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 4.1.1 and 4.1.2 (criteria 2,
   3 and 5).
.. [2] J. Immerkaer, "Fast noise variance estimation", CVIU 64 (1996) 300-302.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vsrlib.common.head import ZOOM_MIN_M
from vsrlib.common.optics import focal_length_px, project
from vsrlib.common.transforms import invert_transform, transform_points
from vsrlib.common.validate import check_number
from vsrlib.observer.cues.focus_criteria import IMMERKAER_MASK
from vsrlib.observer.map.checks import check_rigid_transform
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["NEUTRAL_SCORE", "SOBEL_NOISE_GAIN", "DEFAULT_WINDOW_HALF_WIDTH_RAD", "DEFAULT_HALF_SNR",
           "DEFAULT_BOUNDARY_RADIUS_RAD", "DEFAULT_MIN_BOUNDARY_CELLS", "check_image", "gradient_energy",
           "noise_floor_sigma", "image_structure_score", "boundary_score"]

NEUTRAL_SCORE = 0.5
"""The score of a candidate a criterion knows nothing about (dimensionless): the middle of
0..1, so the term neither favours nor penalises it against the candidates it does score,
and all such candidates tie on it (their order stays that of the other terms)."""

SOBEL_NOISE_GAIN = 24.0
"""Mean Sobel gradient energy gx**2 + gy**2 of white noise of unit variance (3 x 3 Sobel:
each kernel's squared weights sum to 12, two kernels): noise of sigma grey levels gives
24 sigma**2 grey levels squared."""

DEFAULT_WINDOW_HALF_WIDTH_RAD = math.atan(25.6 / focal_length_px(ZOOM_MIN_M))
"""Default half-width of the window about a candidate (rad, about 1.08 deg; 25 px at 17.5 mm):
the window is one cell of the 10 x 10 focus grid at 17.5 mm (51.2 px), the cell whose focus
depth seeds the paper mode's stereo about the fixation point (Section 6.3)."""

DEFAULT_HALF_SNR = 4.0
"""Default gradient-energy ratio (above the noise's) at which the criterion-2 score is 0.5:
a window whose mean gradient energy is 5 x the noise's (4 x above it) scores 0.5, and the
score saturates towards 1 for strong texture (see :func:`image_structure_score`). Measured on
the low-texture gallery scene at 17.5 mm: windows on the blank board (texture contrast 0) score
0.003 to 0.03 (median), on the faint panel (contrast 0.02, about 1 grey level) 0.28 and on surfaces of
the usual contrast 0.3 0.95 to 0.99."""

DEFAULT_BOUNDARY_RADIUS_RAD = math.radians(2.0)
"""Default radius (rad, 2 deg) of the disc about a border cell in which mapped cells of another
object are looked for (criterion 5). Beside a near object the map has a strip that only one
camera sees (a half-occlusion), b (1 / r_near - 1 / r_far) wide (b = 0.28 m): 1.7 deg between
the lab's barrel (2.62 m) and its wall (3.6 m), so a disc of 2 deg reaches across it; on the lab
map after six fixations a disc of 1 deg finds no boundary at all and one of 2 deg finds the
barrel's edges."""

DEFAULT_MIN_BOUNDARY_CELLS = 5
"""Default least number of cells across a depth jump (in the disc) for a border cell to sit
on an object boundary: fewer are taken for stereo specks, not an object."""

_NOISE_TILE_PX = 32
_NOISE_PERCENTILE = 10.0
_NOISE_TILE_SPREAD = 1.3
_MIN_NOISE_SIGMA = 0.5     # 8-bit rounding alone is about 0.3 grey levels (as focus_criteria.texture_snr)
_GATHER_ROWS = 1024


def check_image(image, valid=None, *, name: str = "image",
                valid_name: str = "valid") -> tuple[np.ndarray, np.ndarray]:
    """A grey image and its mask of real pixels, checked.

    Parameters
    ----------
    image : (H, W) array_like, uint8 or float
        Finite grey levels, at least 3 x 3 px.
    valid : (H, W) bool ndarray, optional
        None: every pixel.
    name, valid_name : str
        The arguments' names, for the messages.

    Returns
    -------
    image : (H, W) float64 ndarray
    valid : (H, W) bool ndarray

    Raises
    ------
    ValueError
        Not a 2-D numeric image, not finite, or a mask of another shape or dtype.
    """
    a = np.asarray(image)
    if a.ndim != 2 or min(a.shape) < 3 or not (np.issubdtype(a.dtype, np.integer)
                                               or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"{name} must be a 2-D grey image (H, W) of numbers, at least 3 x 3 px, "
                         f"got {a.dtype} {a.shape}")
    g = a.astype(np.float64)
    if not np.all(np.isfinite(g)):
        raise ValueError(f"{name} must hold finite grey levels")
    if valid is None:
        return g, np.ones(g.shape, bool)
    v = np.asarray(valid)
    if v.dtype != bool or v.shape != g.shape:
        raise ValueError(f"{valid_name} must be a bool array of the image's shape {g.shape}, "
                         f"got {v.dtype} {v.shape}")
    return g, v


def gradient_energy(image, *, valid=None) -> tuple[np.ndarray, np.ndarray]:
    """Sobel gradient energy per pixel, and where it is measured from real pixels only.

    Parameters
    ----------
    image : (H, W) array_like, uint8 or float
        Grey levels.
    valid : (H, W) bool ndarray, optional
        Pixels that hold image (e.g. a rectified image's ``valid_left``); None: all.

    Returns
    -------
    energy : (H, W) float ndarray, grey levels squared
        gx**2 + gy**2 of the 3 x 3 Sobel derivatives (the paper's gradient norm, 4.2.2).
    usable : (H, W) bool ndarray
        Pixels whose 3 x 3 support lies inside the image and inside ``valid`` (the
        image's outer ring and pixels next to invalid ones are not usable).
    """
    g, v = check_image(image, valid)
    gx = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=3)
    usable = cv2.erode(v.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT,
                       borderValue=0).astype(bool)
    return gx * gx + gy * gy, usable


def noise_floor_sigma(image, *, valid=None) -> float:
    """The image noise's standard deviation (grey levels), estimated from the image itself.

    Immerkaer's estimate (blind to locally planar grey levels) on every 32 x 32 tile wholly
    inside ``valid``; then the mean over the tiles whose estimate is at most 1.3 times the
    tiles' 10th percentile, the tiles that show noise alone, so that texture (which inflates
    the estimate where it is fine) is left out when the image holds some smooth surface (the
    lowest decile alone would be biased low by about 6 %); at least 0.5 grey levels (8-bit
    rounding). An image that is textured everywhere gives a high estimate, so its texture is
    then scored conservatively.

    Parameters
    ----------
    image : (H, W) array_like, uint8 or float
        At least 34 x 34 px (one tile and its filter border).
    valid : (H, W) bool ndarray, optional

    Returns
    -------
    float, grey levels

    Raises
    ------
    ValueError
        A bad image or mask, or no whole tile inside ``valid``.

    References
    ----------
    .. [1] J. Immerkaer, "Fast noise variance estimation", CVIU 64 (1996) 300-302.
    """
    g, v = check_image(image, valid)
    r = np.abs(cv2.filter2D(g, cv2.CV_64F, IMMERKAER_MASK))
    t = _NOISE_TILE_PX
    n_r, n_c = (g.shape[0] - 2) // t, (g.shape[1] - 2) // t
    if n_r == 0 or n_c == 0:
        raise ValueError(f"image must be at least {t + 2} x {t + 2} px to estimate its noise, got {g.shape}")
    crop = (slice(1, 1 + n_r * t), slice(1, 1 + n_c * t))
    tiles = r[crop].reshape(n_r, t, n_c, t).mean(axis=(1, 3))
    whole = v[crop].reshape(n_r, t, n_c, t).all(axis=(1, 3))
    if not whole.any():
        raise ValueError(f"valid must hold at least one whole {t} x {t} px tile of the image")
    tiles = tiles[whole]
    low = float(np.percentile(tiles, _NOISE_PERCENTILE))
    # the tiles that show noise alone: within 30 % of the lowest decile (their mean is unbiased)
    sigma = math.sqrt(math.pi / 2.0) * float(np.mean(tiles[tiles <= _NOISE_TILE_SPREAD * low])) / 6.0
    return max(sigma, _MIN_NOISE_SIGMA)


def _window_means(energy: np.ndarray, usable: np.ndarray, rc: np.ndarray, half_px: int):
    """Mean energy over the usable pixels of the (2 h + 1)**2 windows about pixels ``rc`` (N, 2)
    (row, col; NaN allowed), and the usable share of each window."""
    H, W = energy.shape
    I_e = np.zeros((H + 1, W + 1))
    I_e[1:, 1:] = np.cumsum(np.cumsum(np.where(usable, energy, 0.0), axis=0), axis=1)
    I_n = np.zeros((H + 1, W + 1))
    I_n[1:, 1:] = np.cumsum(np.cumsum(usable.astype(float), axis=0), axis=1)
    finite = np.all(np.isfinite(rc), axis=1)
    # off-image and non-finite projections clip to empty windows
    centre = np.clip(np.rint(np.nan_to_num(rc, nan=-2.0 * (H + W))), -2 * (H + W), 2 * (H + W)).astype(np.int64)
    r0 = np.clip(centre[:, 0] - half_px, 0, H)
    r1 = np.clip(centre[:, 0] + half_px + 1, 0, H)
    c0 = np.clip(centre[:, 1] - half_px, 0, W)
    c1 = np.clip(centre[:, 1] + half_px + 1, 0, W)

    def box(I):
        return I[r1, c1] - I[r0, c1] - I[r1, c0] + I[r0, c0]

    n = box(I_n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, box(I_e) / np.maximum(n, 1.0), np.nan)
    return mean, np.where(finite, n / float((2 * half_px + 1) ** 2), 0.0)


def image_structure_score(image, cam2home, points_home, *, zoom_m: float = ZOOM_MIN_M, valid=None,
                          half_width: float = DEFAULT_WINDOW_HALF_WIDTH_RAD, noise_sigma: float | None = None,
                          half_snr: float = DEFAULT_HALF_SNR, outside: float = NEUTRAL_SCORE,
                          min_inside: float = 0.5) -> np.ndarray:
    """Criterion 2 of Section 4.1.2: the texture a candidate's view is expected to hold, 0..1.

    Each candidate point is projected into the image (pinhole, the datasheet intrinsics
    at ``zoom_m``, the pose ``cam2home``), and the mean Sobel gradient energy E over the
    usable pixels of a square window about its projection is set against the noise's
    own, E_n = 24 sigma**2 (:data:`SOBEL_NOISE_GAIN`, sigma from :func:`noise_floor_sigma`
    unless given). With the excess x = max(E / E_n - 1, 0), the score is

        S = x / (x + half_snr),

    0 for a window of noise alone (a blank surface), 0.5 at x = ``half_snr`` and towards 1
    for strong texture or edges. The scale is the sensor noise's, not the scene's: the
    same surface scores the same in any scene.

    Parameters
    ----------
    image : (H, W) array_like, uint8 or float
        The last wide (17.5 mm) left image the observer grabbed (grey levels).
    cam2home : (4, 4) float ndarray
        The pose of the camera that grabbed it (for a rectified image, the rectified
        camera's pose).
    points_home : (N, 3) float ndarray, m
        The candidates' points (home frame), e.g. each step-out direction at its border
        point's range; the point, not only its direction, because the camera's optic
        point is not the home origin (0.14 m of baseline is 63 px of parallax at 3 m).
    zoom_m : float, m
        Focal length of the image (datasheet intrinsics); default 17.5 mm.
    valid : (H, W) bool ndarray, optional
        The pixels that hold image (e.g. ``Rectification.valid_left``); None: all.
    half_width : float, rad
        Half-width of the window about each projection (default
        :data:`DEFAULT_WINDOW_HALF_WIDTH_RAD`, 25 px at 17.5 mm).
    noise_sigma : float, grey levels, optional
        The image noise; None estimates it from ``image`` (:func:`noise_floor_sigma`).
    half_snr : float
        The excess x at which the score is 0.5 (> 0; default :data:`DEFAULT_HALF_SNR`).
    outside : float
        The score (0..1) of a candidate behind the camera, or whose window holds fewer
        than ``min_inside`` of its pixels as usable image: default
        :data:`NEUTRAL_SCORE` (0.5). The image says nothing there, so such a candidate
        neither gains nor loses against the others, and the other terms order it.
    min_inside : float
        Least usable share (0 < min_inside <= 1) of a window for a measured score.

    Returns
    -------
    (N,) float ndarray
        Scores in 0..1 (dimensionless).

    Raises
    ------
    ValueError
        A bad image, mask, pose, point array or option (the message names it).

    Notes
    -----
    The image is focused at the last fixation's depth, so a candidate at another depth is
    seen somewhat blurred (about 1.8 px per metre at 17.5 mm f/1.4), and a candidate
    hidden in that image by a nearer surface is scored by the nearer surface's texture.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 4.1.2, criterion 2 ("2D image
       characteristics"), and findings (e)-(g) of 4.1.1.
    """
    T = check_rigid_transform("cam2home", cam2home)
    P = np.asarray(points_home, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise ValueError(f"points_home must be finite points (N, 3) in metres (home frame), got shape {P.shape}")
    zoom_m = check_number("zoom_m", zoom_m, lo=0.0, hi=1.0, lo_open=True)     # m, not mm
    check_number("half_width", half_width, lo=0.0, hi=math.radians(20.0), lo_open=True)
    check_number("half_snr", half_snr, lo=0.0, lo_open=True)
    check_number("outside", outside, lo=0.0, hi=1.0)
    check_number("min_inside", min_inside, lo=0.0, hi=1.0, lo_open=True)
    energy, usable = gradient_energy(image, valid=valid)
    if noise_sigma is None:
        noise_sigma = noise_floor_sigma(image, valid=valid)
    noise_sigma = check_number("noise_sigma", noise_sigma, lo=0.0, lo_open=True)
    half_px = max(int(round(focal_length_px(zoom_m) * math.tan(half_width))), 1)
    rc = project(transform_points(invert_transform(T), P), zoom_m) if len(P) else np.zeros((0, 2))
    mean, inside = _window_means(energy, usable, rc, half_px)
    excess = np.maximum(mean / (SOBEL_NOISE_GAIN * noise_sigma ** 2) - 1.0, 0.0)
    measured = inside >= min_inside
    return np.where(measured, excess / (np.where(measured, excess, 0.0) + half_snr), float(outside))


def _disc_offsets(radius_cells: float) -> tuple[np.ndarray, np.ndarray]:
    """(dr, dc) int offsets of the cells within ``radius_cells`` of a cell, the cell itself left out."""
    k = int(math.floor(radius_cells))
    dr, dc = np.mgrid[-k:k + 1, -k:k + 1]
    keep = (dr * dr + dc * dc <= radius_cells * radius_cells) & ((dr != 0) | (dc != 0))
    return dr[keep], dc[keep]


def _check_cells(surface_map: SurfaceMap, rows, cols) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(rows)
    c = np.asarray(cols)
    for name, a, n in (("rows", r, surface_map.shape[0]), ("cols", c, surface_map.shape[1])):
        if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer) or (a.size and (a.min() < 0 or a.max() >= n)):
            raise ValueError(f"{name} must be (N,) integer cell indices of the map (0..{n - 1}), "
                             f"got {a.dtype} {a.shape}")
    if r.shape != c.shape:
        raise ValueError(f"rows and cols must have the same shape, got {r.shape} and {c.shape}")
    return r.astype(np.int64), c.astype(np.int64)


def boundary_score(surface_map: SurfaceMap, rows, cols, *, radius: float = DEFAULT_BOUNDARY_RADIUS_RAD,
                   min_cells: int = DEFAULT_MIN_BOUNDARY_CELLS, discontinuity: float | None = None) -> np.ndarray:
    """Criterion 5 of Section 4.1.2: at an object boundary, prefer the nearer object, 0..1.

    For each candidate's border cell B (range r_B), the mapped cells within ``radius`` of
    it on the map's grid that belong to another segment (:meth:`SurfaceMap.segments`: no
    chain of neighbours without a depth jump joins them to B) and whose range r differs
    from r_B by more than ``discontinuity`` times the smaller of the two are the cells
    *across the boundary*. With at least ``min_cells`` of them, B sits on an object
    boundary and scores

        S = n_farther / (n_farther + n_nearer),

    the share of them that lie behind B: 1 when B is on the nearer object (the step past
    it stays on the object in front), 0 when B is on the farther one (the step goes
    towards the region the nearer object hides). This is the paper's "qualitative
    relative distance": which side is nearer, not by how much. A cell on no boundary
    (or not mapped) gets :data:`NEUTRAL_SCORE`.

    Parameters
    ----------
    surface_map : SurfaceMap
    rows, cols : (N,) int ndarray
        The candidates' border cells (e.g. ``MapBorder.rows``, ``MapBorder.cols``).
    radius : float, rad
        Radius of the disc about each border cell (default
        :data:`DEFAULT_BOUNDARY_RADIUS_RAD`, 2 deg); at least one cell, at most 20 deg.
    min_cells : int
        Least number of cells across a jump for a boundary (default 5, >= 1).
    discontinuity : float, optional
        Relative range jump of a boundary (> 0); default the map's own
        (``surface_map.discontinuity``, 0.05), the one its segments use.

    Returns
    -------
    (N,) float ndarray
        Scores in 0..1 (dimensionless).

    Raises
    ------
    TypeError
        ``surface_map`` is not a SurfaceMap.
    ValueError
        Cell indices outside the grid, or a bad option (the message names it).

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, Section 4.1.2, criteria 5 ("object
       boundaries") and 6 ("the scan should proceed from near objects to farther objects").
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    rows, cols = _check_cells(surface_map, rows, cols)
    radius = check_number("radius", radius, lo=surface_map.resolution, hi=math.radians(20.0))
    min_cells = check_number("min_cells", min_cells, lo=1, integer=True)
    jump = surface_map.discontinuity if discontinuity is None else \
        check_number("discontinuity", discontinuity, lo=0.0, lo_open=True)
    dr, dc = _disc_offsets(radius / surface_map.resolution)
    # the grids padded by the disc's reach, so that every neighbour is one flat gather
    k = int(np.max(np.abs(dr)))
    labels = np.pad(surface_map.segments(), k, constant_values=-1).ravel()
    ranges = np.pad(surface_map.range_grid(), k, constant_values=np.nan).ravel()
    width = surface_map.shape[1] + 2 * k
    offsets = dr * width + dc
    out = np.full(rows.size, NEUTRAL_SCORE)
    for s in range(0, rows.size, _GATHER_ROWS):
        centre = (rows[s:s + _GATHER_ROWS] + k) * width + cols[s:s + _GATHER_ROWS] + k
        r_b, lab_b = ranges[centre][:, None], labels[centre][:, None]
        idx = centre[:, None] + offsets[None]
        r_n, lab_n = ranges[idx], labels[idx]
        with np.errstate(invalid="ignore"):
            across = (lab_n >= 0) & (lab_n != lab_b) & (np.abs(r_n - r_b) > jump * np.fmin(r_n, r_b))
            n_far = np.count_nonzero(across & (r_n > r_b), axis=1)
        n_all = np.count_nonzero(across, axis=1)
        boundary = (lab_b[:, 0] >= 0) & (n_all >= min_cells)
        out[s:s + centre.size] = np.where(boundary, n_far / np.maximum(n_all, 1), NEUTRAL_SCORE)
    return out
