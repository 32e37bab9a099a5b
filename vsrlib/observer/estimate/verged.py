"""Verged stereo: rectify the verged pair from the head's own geometry (the paper's future work, 6.2).

The paper's stereo module needed parallel optical axes, so "after fixation ... the camera
vergence angle is reduced to zero before extracting final stereo images", and the
authors were modifying it "to accept nonzero vergence angles" (Section 6.2). This module
is that modification: small pure functions on arrays that turn the verged pair the
fixation leaves into a rectified parallel pair, carry the focus-grid seeds into it and
carry the matched points back to the home frame. Running it on the head is
:func:`vsrlib.observer.estimate.stereo.estimate_local_surface` with
``vergence_reset=False``.

*The rectification* (:func:`rectify_from_head`) comes from the hardware's specification
only, as the real system's would: each camera's pose ``left_cam2home``,
``right_cam2home`` at the commanded motor positions (:func:`vsrlib.common.head.camera2home`)
and the pinhole camera matrix at the zoom (:func:`vsrlib.common.optics.intrinsics`),
no distortion (the virtual lenses have none). :func:`cv2.stereoRectify` gives the
rotations ``R1``, ``R2`` of each camera into its rectified frame (``rect_left``,
``rect_right``). A vergence turns each camera about the vertical axis through its own
optic point, so the rectified cameras sit at the physical optic points, ``BASELINE_M``
apart; with the symmetric vergence the head commands, the rectified pair is the pair the
paper's reset would have grabbed, looked at through the verged lenses. Both rectified
cameras share one camera matrix ``K_rect``, the datasheet's with the same focal length
(the ``CALIB_ZERO_DISPARITY`` convention, so ``Z = f B / d``) but on a *wider* image: a
verged camera looks inwards, so the left camera's view lies right of the reset pair's
and the right camera's left of it, and a rectified image of the sensor's own 512 columns
would keep only their overlap (at a fixation 0.8 m away, 275 columns of each camera).
The rectified images are as wide as both views together (:attr:`Rectification.shape`,
``K_rect``'s principal point moved right by the columns added on the left,
:attr:`Rectification.column_shift`), so every pixel either camera grabbed is kept: the
whole region round the fixation point, which both cameras see, can be matched, as the
paper's reason to verge before stereo asks. At zero vergence the rectification is the
identity and the images the sensor's own. :func:`cv2.initUndistortRectifyMap` and
:func:`cv2.remap` (bilinear) resample the images (:func:`rectify_pair`).

*Pixels from outside a source image* are invalid: a frame of ones goes through the same
remap, and a rectified pixel is valid only where all of its bilinear support lies inside
the source (:attr:`Rectification.valid_left`, :attr:`Rectification.valid_right`); their
grey level is 0 and nothing counts them as measured. Matching keeps a further
:data:`MATCH_MARGIN_PX` away from them (:func:`matchable`), so no matching or refinement
window of a valid match holds an invented pixel: a left pixel is seeded only there, and a
match whose right pixel is not there is dropped (:func:`drop_unseen_matches`). At the lab's
first fixation (3.2 deg per camera at 17.5 mm) the rectified images are 670 columns wide:
the left camera's pixels fill the 512 rightmost columns of the left one (less its keystoned
corners), the right camera's the 512 leftmost of the right one.

*The seeds* are the focus grid's, measured at the verged pose (no vergence move), so its
cells lie in each camera's own image and a cell's depth is along that camera's own
optical axis. :func:`rectified_cell_disparity` carries each cell's depth, at the cell's
centre ray, into the rectified frame (``Z_rect = (R1 P_left)_z``, ``d = f B / Z_rect``),
and :func:`to_rectified` carries per-pixel maps of the left image (the cell of each pixel,
hence its seed) into the rectified image by the same maps, nearest pixel, so each
rectified pixel takes the seed of the cell its own source pixel lies in. The same rules
of :mod:`vsrlib.observer.estimate.seeds` (the paper's same-depth rectangle, or every
confident cell) thus pick the same cells, now as slightly keystoned regions.

*The fixation cell.* Verged, the fixation point lies at the image centre, the corner of
four cells of the 10 x 10 grid; the cell of the paper's rule is then the one of those the
fixated area overlaps whose focus depth agrees with the fixation depth
(:func:`fixation_cell_by_focus`; a departure from the paper's words, which never met the
case: after its reset the fixation point lies about 75 px off the centre). Without it, at
the lab's first fixation the rule picks the mixed cell at the barrel's rim and seeds the
barrel's depth over the wall.

*The points* (:func:`rectified_points`) are triangulated in the rectified left frame
(``Z = f B / d``, rays through ``K_rect``) and moved to home by ``rect_left2home``
(= ``left_cam2home`` composed with ``R1`` transposed).

Frames: ``left``, ``right`` are the physical cameras at the head state; ``rect_left``,
``rect_right`` the rectified ones, with the same origins. Transforms are 4 x 4 arrays named
``A2B``; pixel positions are (row, col), px, the pixel centres at whole numbers.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 6.2 ("the stereo module
   requires parallel focal axes ... The current stereo module is being modified to
   accept nonzero vergence angles").
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsrlib.common.head import BASELINE_M, ZOOM_MAX_M, ZOOM_MIN_M, camera2home
from vsrlib.common.optics import SENSOR_PX, intrinsics, pixel_directions
from vsrlib.common.transforms import invert_transform, transform_from, transform_points
from vsrlib.common.validate import check_side, check_state
from vsrlib.observer.cues.matching.triangulate import disparity_to_points
from vsrlib.observer.cues.registration import NCC_WINDOW_PX

__all__ = ["MATCH_MARGIN_PX", "FIXATION_AREA_HALF_PX", "Rectification", "rectify_from_head", "rectify_pair",
           "rectify_pixels", "to_rectified", "fixation_cell_by_focus", "rectified_cell_disparity", "matchable",
           "drop_unseen_matches", "rectified_points"]

MATCH_MARGIN_PX = 4
"""Distance (px) a matched pixel keeps from any invalid rectified pixel, in both images:
half the widest window that reads the images round a match (the 9 px sub-pixel refinement
window of :data:`vsrlib.observer.estimate.stereo.REFINE_WINDOW_PX`; the census window is 7 px
and StereoSGBM's block 5 px)."""

FIXATION_AREA_HALF_PX = NCC_WINDOW_PX / 2 * ZOOM_MIN_M / ZOOM_MAX_M
"""Half the side (px, at 17.5 mm) of the image area a fixation registers: the 48 px focus
and NCC window at 105 mm (:data:`vsrlib.observer.cues.registration.NCC_WINDOW_PX`) is 8 px
wide at 17.5 mm, so 4 px (:func:`fixation_cell_by_focus`)."""


@dataclass(frozen=True, eq=False)
class Rectification:
    """The rectification of one verged pair, from the head's geometry.

    Attributes
    ----------
    zoom_m : float, m
        Focal length of both lenses.
    shape : (int, int), px
        (H, W_rect) of the rectified images: the sensor's rows, and as many columns as
        both cameras' views need (the sensor's own at zero vergence).
    source_shape : (int, int), px
        (H, W) of the images the cameras grab.
    camera_matrix : (3, 3) float ndarray, px
        ``K_rect`` of both rectified cameras: the datasheet's at ``zoom_m`` with its
        principal point ``column_shift`` px further right.
    source_camera_matrix : (3, 3) float ndarray, px
        ``K`` of the physical cameras (the datasheet's at ``zoom_m``).
    column_shift : int, px
        Columns the rectified images add left of the datasheet's principal point's
        place (0 at zero vergence).
    left2rect_left, right2rect_right : (4, 4) float ndarray
        Rotation of each physical camera frame into its rectified frame (``R1``, ``R2``
        of :func:`cv2.stereoRectify`), no translation.
    left_cam2home, right_cam2home : (4, 4) float ndarray
        The physical cameras at the head state.
    rect_left2home, rect_right2home : (4, 4) float ndarray
        The rectified cameras: same origins, rotated.
    maps_left, maps_right : (H, W_rect, 2) float32 ndarray, px
        For each rectified pixel, the (x, y) = (col, row) of its source in the physical
        image (the maps of :func:`cv2.initUndistortRectifyMap`).
    valid_left, valid_right : (H, W_rect) bool ndarray
        Rectified pixels whose bilinear support lies wholly inside the source image.
    opencv_projections : (2, 3, 4) float ndarray, px
        ``P1`` and ``P2`` as :func:`cv2.stereoRectify` returned them (for checks).
    """

    zoom_m: float
    shape: tuple
    source_shape: tuple
    camera_matrix: np.ndarray
    source_camera_matrix: np.ndarray
    column_shift: int
    left2rect_left: np.ndarray
    right2rect_right: np.ndarray
    left_cam2home: np.ndarray
    right_cam2home: np.ndarray
    rect_left2home: np.ndarray
    rect_right2home: np.ndarray
    maps_left: np.ndarray
    maps_right: np.ndarray
    valid_left: np.ndarray
    valid_right: np.ndarray
    opencv_projections: np.ndarray

    @property
    def baseline_m(self) -> float:
        """The rectified pair's baseline (m): :data:`vsrlib.common.head.BASELINE_M`, the optic
        points' distance at any vergence (a camera verges about its own optic point)."""
        return BASELINE_M

    @property
    def principal_point(self) -> tuple:
        """(cx, cy), px: the rectified cameras' principal point."""
        return float(self.camera_matrix[0, 2]), float(self.camera_matrix[1, 2])

    def pixel_directions(self, rows, cols) -> np.ndarray:
        """Ray directions (..., 3) in the rectified camera frame of rectified pixels, z component 1."""
        rows, cols = np.broadcast_arrays(np.asarray(rows, float), np.asarray(cols, float))
        K = self.camera_matrix
        return np.stack([(cols - K[0, 2]) / K[0, 0], (rows - K[1, 2]) / K[1, 1], np.ones(rows.shape)], axis=-1)

    def project(self, P_rect) -> np.ndarray:
        """Pixels (..., 2), (row, col) px, of points (..., 3), m, of the rectified camera frame.

        Through ``K_rect``; NaN at or behind the camera.
        """
        P = np.asarray(P_rect, float)
        K = self.camera_matrix
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(P[..., 2] > 1e-9, P[..., 2], np.nan)
            return np.stack([P[..., 1] / z * K[1, 1] + K[1, 2], P[..., 0] / z * K[0, 0] + K[0, 2]], axis=-1)

    def side(self, side: str) -> tuple:
        """(cam2rect rotation (4, 4), maps (H, W_rect, 2), valid (H, W_rect)) of one camera."""
        if check_side(side) == "left":
            return self.left2rect_left, self.maps_left, self.valid_left
        return self.right2rect_right, self.maps_right, self.valid_right


def _valid_through_remap(maps: np.ndarray, shape: tuple) -> np.ndarray:
    """Rectified pixels whose whole bilinear support is inside the source: ones through the same remap."""
    ones = np.full(shape, 255, np.uint8)
    out = cv2.remap(ones, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0)
    return out == 255


def rectify_from_head(state) -> Rectification:
    """Rectification of the pair at a head state, from the kinematics and the datasheet optics.

    Parameters
    ----------
    state : HeadState
        Commanded motor positions (any pan, tilt, vergences; zoom of both lenses). The
        images are the whole 512 x 512 sensor.

    Returns
    -------
    Rectification

    Raises
    ------
    TypeError
        ``state`` is not a :class:`vsrlib.common.head.HeadState`.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.2.
    """
    state = check_state("state", state)
    H = W = SENSOR_PX
    K = intrinsics(state.zoom)
    left_cam2home, right_cam2home = camera2home(state, "left"), camera2home(state, "right")
    left2right = invert_transform(right_cam2home) @ left_cam2home
    no_distortion = np.zeros(5)
    R1, R2, P1, P2, *_ = cv2.stereoRectify(K, no_distortion, K, no_distortion, (W, H), left2right[:3, :3],
                                           left2right[:3, 3].reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY,
                                           alpha=-1)
    shift, width = _rectified_columns(K, (R1, R2), (H, W))
    K_rect = K.copy()
    K_rect[0, 2] += shift
    rotations, maps, valid = [], [], []
    for R in (R1, R2):
        map_x, map_y = cv2.initUndistortRectifyMap(K, no_distortion, R, K_rect, (width, H), cv2.CV_32FC1)
        pair = np.stack([map_x, map_y], axis=-1)
        rotations.append(transform_from(R, np.zeros(3)))
        maps.append(pair)
        valid.append(_valid_through_remap(pair, (H, W)))
    rect_left2home = left_cam2home @ invert_transform(rotations[0])
    rect_right2home = right_cam2home @ invert_transform(rotations[1])
    return Rectification(float(state.zoom), (H, width), (H, W), K_rect, K, shift, rotations[0], rotations[1],
                         left_cam2home, right_cam2home, rect_left2home, rect_right2home, maps[0], maps[1],
                         valid[0], valid[1], np.stack([P1, P2]))


def _rectified_columns(K: np.ndarray, rotations, shape) -> tuple[int, int]:
    """(column_shift, width) of rectified images that hold every pixel of both cameras.

    The sources' border pixels, rotated into the rectified frame and projected with ``K``:
    the columns of both views together, from the leftmost (at ``-column_shift``) to the
    rightmost, and never fewer than the sensor's own.
    """
    H, W = shape
    edge = np.concatenate([np.stack([np.arange(H), np.zeros(H)], -1), np.stack([np.arange(H), np.full(H, W - 1)], -1),
                           np.stack([np.zeros(W), np.arange(W)], -1), np.stack([np.full(W, H - 1), np.arange(W)], -1)])
    xy = np.ascontiguousarray(edge[:, ::-1].reshape(-1, 1, 2))
    cols = np.concatenate([cv2.undistortPoints(xy, K, None, R=R, P=K).reshape(-1, 2)[:, 0] for R in rotations])
    shift = max(0, int(np.ceil(-cols.min() - 1e-9)))
    width = max(W - 1, int(np.ceil(cols.max() + shift - 1e-9))) + 1
    return shift, width


def _check_rectification(rect) -> Rectification:
    if not isinstance(rect, Rectification):
        raise TypeError(f"rect must be a vsrlib.observer.estimate.verged.Rectification, got {type(rect).__name__}")
    return rect


def _check_image(name: str, image, shape) -> np.ndarray:
    image = np.asarray(image)
    if image.shape != tuple(shape):
        raise ValueError(f"{name} must be a grey image of the rectification's shape {tuple(shape)}, "
                         f"got shape {image.shape}")
    return image


def rectify_pair(left, right, rect: Rectification) -> tuple[np.ndarray, np.ndarray]:
    """The verged pair resampled into the rectified frame (bilinear; 0 where invalid).

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        The pair grabbed at the rectification's head state.
    rect : Rectification

    Returns
    -------
    left_rect, right_rect : (H, W_rect) uint8 ndarray
        Of the rectification's :attr:`~Rectification.shape`; grey 0 where
        :attr:`Rectification.valid_left` / ``valid_right`` is False.

    Raises
    ------
    ValueError
        An image is not of the rectification's shape.
    TypeError
        ``rect`` is not a Rectification.
    """
    rect = _check_rectification(rect)
    out = []
    for name, image in (("left", left), ("right", right)):
        image = _check_image(name, image, rect.source_shape)
        _, maps, valid = rect.side(name)
        warped = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                           borderValue=0)
        out.append(np.where(valid, warped, 0).astype(image.dtype))
    return out[0], out[1]


def rectify_pixels(pixels, rect: Rectification, side: str) -> np.ndarray:
    """Pixel positions of one physical image moved to its rectified image.

    Parameters
    ----------
    pixels : (..., 2) array_like, px
        (row, col) in the ``side`` camera's own image (may lie off it).
    rect : Rectification
    side : {"left", "right"}

    Returns
    -------
    (..., 2) float ndarray, px
        (row, col) in the rectified image (:func:`cv2.undistortPoints` with ``R1`` or
        ``R2`` and the rectified camera matrix). NaN for a pixel whose ray points
        behind the rectified camera.
    """
    rect = _check_rectification(rect)
    pixels = np.asarray(pixels, float)
    if pixels.shape[-1:] != (2,):
        raise ValueError(f"pixels must be (..., 2) positions (row, col), got shape {pixels.shape}")
    cam2rect, _, _ = rect.side(side)
    K = rect.source_camera_matrix
    xy = np.ascontiguousarray(pixels[..., ::-1].reshape(-1, 1, 2))
    moved = cv2.undistortPoints(xy, K, None, R=cam2rect[:3, :3], P=rect.camera_matrix)
    moved = moved.reshape(pixels.shape)[..., ::-1]
    # the rotated ray's depth: undistortPoints divides by it whatever its sign
    rays = np.stack([(pixels[..., 1] - K[0, 2]) / K[0, 0], (pixels[..., 0] - K[1, 2]) / K[1, 1],
                     np.ones(pixels.shape[:-1])], axis=-1)
    ahead = rays @ cam2rect[2, :3] > 0
    return np.where(ahead[..., None], moved, np.nan)


def to_rectified(values, rect: Rectification, side: str = "left") -> np.ndarray:
    """A per-pixel map of a physical image carried into the rectified image, nearest pixel.

    Parameters
    ----------
    values : (H, W) float array_like
        One value per pixel of the ``side`` camera's own image (e.g. a seed disparity
        per focus-grid cell, broadcast to the cell's pixels).
    rect : Rectification
    side : {"left", "right"}

    Returns
    -------
    (H, W_rect) float ndarray
        Each rectified pixel takes the value of the source pixel nearest its source
        position; NaN where the rectified pixel is invalid (:attr:`Rectification.valid_left`).
    """
    rect = _check_rectification(rect)
    values = _check_image("values", values, rect.source_shape).astype(np.float32)
    _, maps, valid = rect.side(side)
    warped = cv2.remap(values, maps[..., 0], maps[..., 1], cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=float("nan"))
    return np.where(valid, warped.astype(float), np.nan)


def fixation_cell_by_focus(pixel, grid_depth_m, fixation_depth_m: float, *, image_shape=(SENSOR_PX, SENSOR_PX),
                           half_px: float = FIXATION_AREA_HALF_PX) -> tuple[int, int]:
    """The focus-grid cell of the fixation point, where the fixated area straddles cells.

    Verged, both cameras look at the fixation point, so it lies at the image centre: the
    corner of four cells of the paper's 10 x 10 grid, where "the grid cell of the
    fixation point" (Section 6.3) is whichever the rounding picks, often a mixed cell at
    the fixated object's edge. Of the cells the fixated area (``half_px`` either side of
    the pixel) overlaps, this is the one whose focus depth is nearest the fixation depth
    (relative difference; the cell holding the pixel wins a tie). A pixel farther than
    ``half_px`` from every cell edge gets its own cell, as in the paper.

    Parameters
    ----------
    pixel : (float, float), px
        (row, col) of the fixation point in the left camera's own image.
    grid_depth_m : (n, m) float array_like, m
        Focus depth of each cell (NaN where none).
    fixation_depth_m : float, m
        Depth of the fixation point along the same camera's axis.
    image_shape : (int, int), px
    half_px : float, px
        Half the side of the fixated area (default :data:`FIXATION_AREA_HALF_PX`).

    Returns
    -------
    (int, int)
        The cell (i, j).

    Raises
    ------
    ValueError
        The pixel lies off the image; the grid is not 2-D.
    """
    grid = np.asarray(grid_depth_m, float)
    if grid.ndim != 2:
        raise ValueError(f"grid_depth_m must be an (n, m) grid, got shape {grid.shape}")
    (H, W), (n, m) = image_shape, grid.shape
    r, c = float(pixel[0]), float(pixel[1])
    if not (0 <= r < H and 0 <= c < W):
        raise ValueError(f"fixation pixel (row, col) = ({r}, {c}) lies off the {H} x {W} image")
    own = (int(r * n // H), int(c * m // W))
    rows = range(int(max(r - half_px, 0) * n // H), int(min(r + half_px, H - 1) * n // H) + 1)
    cols = range(int(max(c - half_px, 0) * m // W), int(min(c + half_px, W - 1) * m // W) + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        misfit = np.abs(np.log(grid / float(fixation_depth_m)))
    misfit = np.where(np.isfinite(misfit), misfit, np.inf)
    best = own
    for cell in ((i, j) for i in rows for j in cols):
        if misfit[cell] < misfit[best]:
            best = cell
    return best


def rectified_cell_disparity(depth_m, rect: Rectification) -> np.ndarray:
    """Disparity (px) in the rectified pair of each focus-grid cell's seed depth.

    Parameters
    ----------
    depth_m : (n, m) float array_like, m
        Seed depth of each cell of the left camera's own image, along its optical axis
        (a focus depth, or the fixation depth); NaN where there is none.
    rect : Rectification

    Returns
    -------
    (n, m) float ndarray, px
        ``f B / Z_rect`` of the point at that depth on the ray through the cell's centre,
        ``Z_rect`` its depth along the rectified left axis; NaN where there is no seed.
    """
    rect = _check_rectification(rect)
    depth = np.asarray(depth_m, float)
    if depth.ndim != 2:
        raise ValueError(f"depth_m must be an (n, m) grid of seed depths (m), got shape {depth.shape}")
    (H, W), (n, m) = rect.source_shape, depth.shape
    rows = (np.arange(n) + 0.5) * H / n - 0.5
    cols = (np.arange(m) + 0.5) * W / m - 0.5
    rays = pixel_directions(rect.zoom_m, rows[:, None], cols[None, :])   # z component 1: depth scale
    z_rect = (rays @ rect.left2rect_left[2, :3]) * depth
    f_px = rect.camera_matrix[0, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.isfinite(depth) & (depth > 0) & (z_rect > 0), f_px * rect.baseline_m / z_rect, np.nan)


def _eroded(valid: np.ndarray, margin: int) -> np.ndarray:
    if margin == 0:
        return valid.copy()
    kernel = np.ones((2 * margin + 1, 2 * margin + 1), np.uint8)
    # the image's own border is no invalid pixel: pad with valid
    return cv2.erode(valid.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)


def matchable(prior, rect: Rectification, *, margin: int = MATCH_MARGIN_PX) -> np.ndarray:
    """Rectified left pixels stereo may match: seeded, away from invalid pixels in both images.

    Parameters
    ----------
    prior : (H, W_rect) float array_like, px
        Seed disparity per rectified left pixel (NaN where none).
    rect : Rectification
    margin : int, px
        Distance kept from invalid pixels (default :data:`MATCH_MARGIN_PX`).

    Returns
    -------
    (H, W_rect) bool ndarray
        The pixel is valid and ``margin`` px inside the valid region of the rectified
        left image, and its right pixel at the rounded prior, ``(row, col - prior)``,
        is so in the rectified right image.
    """
    rect = _check_rectification(rect)
    prior = _check_image("prior", prior, rect.shape).astype(float)
    if isinstance(margin, bool) or not isinstance(margin, (int, np.integer)) or margin < 0:
        raise ValueError(f"margin must be an integer >= 0 px, got {margin!r}")
    left_ok, right_ok = _eroded(rect.valid_left, margin), _eroded(rect.valid_right, margin)
    H, W = rect.shape
    cols = np.arange(W)[None, :] - np.rint(np.nan_to_num(prior, nan=-1e6))
    inside = np.isfinite(prior) & (cols >= 0) & (cols <= W - 1)
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    seen = np.zeros((H, W), bool)
    seen[inside] = right_ok[rows[inside], cols[inside].astype(np.int64)]
    return left_ok & seen


def drop_unseen_matches(disparity, rect: Rectification, *, margin: int = MATCH_MARGIN_PX) -> np.ndarray:
    """The matches whose right pixel is a real pixel of the right camera, (H, W_rect) bool.

    A left pixel ``(r, c)`` of disparity ``d`` matches the right pixel ``(r, c - d)``;
    it is kept only when both whole pixels bracketing ``c - d`` are ``margin`` px inside
    the valid region of the rectified right image (and the left pixel inside the left's).

    Parameters
    ----------
    disparity : (H, W_rect) float array_like, px
        NaN where there is no match.
    rect : Rectification
    margin : int, px

    Returns
    -------
    keep : (H, W_rect) bool ndarray
    """
    rect = _check_rectification(rect)
    d = _check_image("disparity", disparity, rect.shape).astype(float)
    left_ok, right_ok = _eroded(rect.valid_left, margin), _eroded(rect.valid_right, margin)
    H, W = rect.shape
    col = np.arange(W)[None, :] - np.nan_to_num(d, nan=1e6)
    inside = np.isfinite(d) & (col >= 0) & (col <= W - 1)
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))[inside]
    lo = np.floor(col[inside]).astype(np.int64)
    hi = np.minimum(lo + 1, W - 1)
    keep = np.zeros((H, W), bool)
    keep[inside] = right_ok[rows, lo] & right_ok[rows, hi]
    return keep & left_ok


def rectified_points(disparity, rect: Rectification) -> tuple[np.ndarray, np.ndarray]:
    """Points of a rectified left disparity map, in the rectified left frame and in home.

    Parameters
    ----------
    disparity : (H, W_rect) float array_like, px
        NaN or <= 0 where there is no point.
    rect : Rectification

    Returns
    -------
    P_rect_left : (H, W_rect, 3) float ndarray, m
        ``Z = f B / d`` along the rectified left axis
        (:func:`vsrlib.observer.cues.matching.triangulate.disparity_to_points`).
    P_home : (H, W_rect, 3) float ndarray, m
        The same points moved by ``rect_left2home``.
    """
    rect = _check_rectification(rect)
    d = _check_image("disparity", disparity, rect.shape)
    K = rect.camera_matrix
    P_rect_left = disparity_to_points(d, focal_px=K[0, 0], baseline_m=rect.baseline_m,
                                      principal_point=(K[0, 2], K[1, 2]))
    return P_rect_left, transform_points(rect.rect_left2home, P_rect_left)

