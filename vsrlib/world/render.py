"""The virtual head: images of an analytic scene through thin lenses, and its two interfaces.

A frame is made in two stages (docs/architecture.md, "Images"):

1. **Pinhole ray casting** of the scene for every pixel: nearest hit, depth along
   the optical axis, object id, radiance (pre-filtered texture x Lambertian shading).
   It depends on the camera pose and zoom only, so it is cached (in 32 x 32 tiles
   that may lie outside the sensor, see below) and a focus sweep re-uses it.
2. **Thin-lens defocus.** A point at depth u, with the sensor at s behind a lens of
   focal length f and aperture D = f/N, blurs into a disk of diameter
   c = D |s - v| / v, v = 1/(1/f - 1/u) (paper Section 2.3). Each pixel's light is split between the two
   precomputed disk kernels whose diameters bracket its own (weights linear in c**2,
   so the blur's second moment is exact); pixels are grouped into occlusion layers
   by blur diameter on each side of the plane of focus; the kernels of one layer add,
   and the layers are composited front to back (premultiplied alpha, then normalised
   by the accumulated coverage). A blurred near edge therefore spreads over the far surface and not the
   reverse. The approximation: the pinhole image has no information about surface
   hidden behind a near edge, so where a real lens would see a little round the edge
   the composite renormalises the colour it has. The disk kernel is band-limited
   (its spectrum is the exact jinc of a disk of diameter c, truncated 2 px past the
   rim) so that sub-pixel blurs are represented too.

Light from outside the sensor's field of view blurs into the border of a frame, as
on a real camera: the ray casting covers the region around the window out to the
largest blur radius, so any window of a frame is computed exactly like the same
window of the full frame (and equals its crop).

Read noise is Gaussian, ``noise_sigma`` grey levels, drawn per pixel from a
counter-based hash of (seed, camera, row, col) so that a window's noise is the crop
of the frame's; then the image is rounded and clipped to 0..255.

Previews (:meth:`VirtualHead.preview`, the device's ``grab_preview``) are for people: the
same two stages on a grid of d x d sensor blocks (a ray through each block's centre, the
texture pre-filtered for the wider pixel, blur diameters divided by d, read noise sigma / d),
about d**2 times less work, so that the explorer can follow a dragged slider. They have
their own stage-1 caches and their own noise counter and leave the full-resolution path
untouched: a frame's bytes do not depend on whether previews were made before it.

Interfaces (the world/observer rule): :class:`VirtualHead` is the world. The
observer holds only its :attr:`VirtualHead.device`, a :class:`HeadDevice` that moves
motors, grabs 8-bit images and reports motor positions; it has no reference to the
scene or to the true lens. Ground truth is reached through
:attr:`VirtualHead.truth` (a :class:`GroundTruth`), used by :mod:`vsrlib.evaluate`
and the tests only.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import cv2
import numpy as np
from scipy.special import j1

from vsrlib.common.validate import check_side
from vsrlib.common import head as headmod
from vsrlib.common.head import SIDES, HeadState, camera2home
# the window helpers live with the sensor in optics; re-exported here for the world's users
from vsrlib.common.optics import (FocusMotor, NOMINAL_FOCUS_MOTOR, PIXEL_PITCH_M, SENSOR_PX, Window,  # noqa: F401
                     blur_diameter_px, centre_window, check_decimation, check_window, focal_length_px,
                     full_frame, pixel_directions)
from vsrlib.world.scene import Scene
from vsrlib.common.transforms import rotate_vectors

TILE = 32
_PREVIEW_PAD = 2          # preview pixels cast past the region a preview asks for (see _GridCache)
MAX_BLUR_PX = 160.0
"""Blur diameters are capped here (px), a third of the frame: a window blurred more is
featureless anyway, and the cap only flattens the far tails of focus curves."""
_BIN_C0 = 0.5             # px: below this the blur levels are spaced linearly, above it geometrically
_LEVEL_DELTA = 0.25       # kernel levels 25 % apart in log(1 + c / 0.5 px)
_PYRAMID_MIN_PX = 16.0    # disks from this diameter up are applied at reduced resolution
_OCCLUSION_LEVELS = 2     # kernel levels per occlusion layer

# The hidden truth of the focus motors: a little different from the datasheet
# (NOMINAL_FOCUS_MOTOR) so that calibration matters. Observer code never imports it.
_TRUE_FOCUS_MOTOR = FocusMotor(offset_m=-0.155e-3, gain_m_per_step=12.36e-6)


# ------------------------------------------------------------------ stage 1: pinhole
_CAST_CHUNK = 16000   # rays per batch: keeps temporaries small enough to be reused, not page-faulted;
# the scene and the texture batch by 16000 too (a batch of 16384 would leave them a costly 384-ray tail)


def _cast_pixels(scene: Scene, cam2home: np.ndarray, zoom_m: float, rows: np.ndarray, cols: np.ndarray,
                 *, decimation: int = 1):
    """Ray-cast pixel centres (flat arrays). Returns depth (camera z), range, object id, radiance.

    Each ray's result depends on that ray alone (so a window equals the crop of a frame).
    With ``decimation`` d > 1, ``rows`` and ``cols`` index a grid of d x d blocks of the
    sensor (a preview's pixels): the ray goes through the block's centre, sensor pixel
    (d * row + (d - 1) / 2, d * col + (d - 1) / 2), and the texture is pre-filtered for
    a pixel d times as wide.
    """
    n = rows.size
    depth, rng = np.empty(n), np.empty(n)
    obj, radiance = np.empty(n, np.int16), np.empty(n, np.float32)
    origin = cam2home[:3, 3]
    pitch_m = PIXEL_PITCH_M * decimation      # exactly PIXEL_PITCH_M for the sensor's own pixels
    if decimation != 1:
        rows = rows * decimation + (decimation - 1) / 2.0
        cols = cols * decimation + (decimation - 1) / 2.0
    for a in range(0, n, _CAST_CHUNK):
        b = min(a + _CAST_CHUNK, n)
        d_cam = pixel_directions(zoom_m, rows[a:b], cols[a:b])
        norm = np.sqrt(d_cam[:, 0] ** 2 + d_cam[:, 1] ** 2 + d_cam[:, 2] ** 2)
        d_cam /= norm[:, None]
        d_home = rotate_vectors(cam2home, d_cam)
        hits = scene.raycast(origin, d_home)
        depth[a:b] = hits.t * d_cam[:, 2]          # distance along the optical axis
        cos_inc = np.abs(hits.normal[:, 0] * d_home[:, 0] + hits.normal[:, 1] * d_home[:, 1]
                         + hits.normal[:, 2] * d_home[:, 2])
        footprint = hits.t * pitch_m / zoom_m / np.maximum(cos_inc, 0.05)
        footprint = np.where(np.isfinite(footprint), footprint, 1.0)
        rng[a:b] = hits.t
        obj[a:b] = hits.object_id
        radiance[a:b] = scene.radiance(hits, footprint)
    return depth, rng, obj, radiance


class _PinholeCache:
    """Stage-1 results of one camera pose, in TILE x TILE tiles (computed on demand)."""

    def __init__(self, scene: Scene, cam2home: np.ndarray, zoom_m: float):
        self.scene, self.cam2home, self.zoom = scene, cam2home, zoom_m
        self.tiles: dict[tuple[int, int], tuple] = {}
        # the last regions assembled: a focus sweep asks for the same region at every step
        self._regions: OrderedDict = OrderedDict()

    def region(self, r0: int, c0: int, h: int, w: int):
        """(depth, range, object_id, radiance) arrays of shape (h, w) for rows r0.., cols c0..

        The tile-aligned blocks they are cut from are kept and cut again for any region
        inside them (a focus sweep asks for nearly the same region at every step).
        """
        tr0, tr1 = r0 // TILE, (r0 + h - 1) // TILE
        tc0, tc1 = c0 // TILE, (c0 + w - 1) // TILE
        block = None
        for key in reversed(self._regions):
            b0, b1, d0, d1 = key
            if b0 <= tr0 and tr1 <= b1 and d0 <= tc0 and tc1 <= d1:
                block = key
                break
        if block is None:
            block = (tr0, tr1, tc0, tc1)
            arrays = self._assemble(*block)
            for a in arrays:
                a.flags.writeable = False
            self._regions[block] = arrays
            while len(self._regions) > 2:
                self._regions.popitem(last=False)
        self._regions.move_to_end(block)
        ro, co = r0 - block[0] * TILE, c0 - block[2] * TILE
        # contiguous copies: the defocus stage runs faster on them than on strided views
        return tuple(np.ascontiguousarray(a[ro:ro + h, co:co + w]) for a in self._regions[block])

    def _assemble(self, tr0: int, tr1: int, tc0: int, tc1: int):
        """The tile rows tr0..tr1 and columns tc0..tc1 as four whole arrays (computed on demand)."""
        missing = [(i, j) for i in range(tr0, tr1 + 1) for j in range(tc0, tc1 + 1) if (i, j) not in self.tiles]
        if missing:
            ii, jj = np.mgrid[0:TILE, 0:TILE]
            rows = np.concatenate([(i * TILE + ii).ravel() for i, _ in missing])
            cols = np.concatenate([(j * TILE + jj).ravel() for _, j in missing])
            out = _cast_pixels(self.scene, self.cam2home, self.zoom, rows, cols)
            n = TILE * TILE
            for k, key in enumerate(missing):
                self.tiles[key] = tuple(a[k * n:(k + 1) * n].reshape(TILE, TILE) for a in out)
        H, W = (tr1 - tr0 + 1) * TILE, (tc1 - tc0 + 1) * TILE
        arrays = []
        for a_idx, dtype in enumerate((np.float64, np.float64, np.int16, np.float32)):
            big = np.empty((H, W), dtype)
            for i in range(tr0, tr1 + 1):
                for j in range(tc0, tc1 + 1):
                    big[(i - tr0) * TILE:(i - tr0 + 1) * TILE, (j - tc0) * TILE:(j - tc0 + 1) * TILE] = \
                        self.tiles[(i, j)][a_idx]
            arrays.append(big)
        return tuple(arrays)


class _GridCache:
    """Stage-1 results of one camera pose on a preview's grid of d x d sensor blocks.

    One block of the grid is kept (previews are small: tiles would cost more in
    bookkeeping than they save). A region that reaches past it grows it: only the rays
    of the new ring are cast (each ray's result depends on that ray alone, so the block
    is what one cast of all its rays would give).
    """

    def __init__(self, scene: Scene, cam2home: np.ndarray, zoom_m: float, decimation: int):
        self.scene, self.cam2home, self.zoom, self.decimation = scene, cam2home, zoom_m, decimation
        self._block = None        # (r0, c0, h, w) on the grid
        self._arrays = ()         # depth, range, object id, radiance of the block

    def _contains(self, r0: int, c0: int, h: int, w: int) -> bool:
        b = self._block
        return b is not None and b[0] <= r0 and b[1] <= c0 and r0 + h <= b[0] + b[2] and c0 + w <= b[1] + b[3]

    def region(self, r0: int, c0: int, h: int, w: int):
        """(depth, range, object_id, radiance) arrays of shape (h, w) for grid rows r0.., cols c0.."""
        if not self._contains(r0, c0, h, w):
            self._grow(r0, c0, h, w)
        ro, co = r0 - self._block[0], c0 - self._block[1]
        return tuple(np.ascontiguousarray(a[ro:ro + h, co:co + w]) for a in self._arrays)

    def _grow(self, r0: int, c0: int, h: int, w: int) -> None:
        lo_r, lo_c, hi_r, hi_c = r0, c0, r0 + h, c0 + w
        old = self._block
        if old is not None:
            lo_r, lo_c = min(lo_r, old[0]), min(lo_c, old[1])
            hi_r, hi_c = max(hi_r, old[0] + old[2]), max(hi_c, old[1] + old[3])
        # a few grid pixels more on each side: the blur margin grows a little at a time
        lo_r, lo_c, hi_r, hi_c = lo_r - _PREVIEW_PAD, lo_c - _PREVIEW_PAD, hi_r + _PREVIEW_PAD, hi_c + _PREVIEW_PAD
        shape = (hi_r - lo_r, hi_c - lo_c)
        if old is None:   # the first region: every ray of the block
            rr, cc = (a.ravel() for a in np.mgrid[0:shape[0], 0:shape[1]])
            out = _cast_pixels(self.scene, self.cam2home, self.zoom, rr + lo_r, cc + lo_c, decimation=self.decimation)
            self._block, self._arrays = (lo_r, lo_c) + shape, tuple(a.reshape(shape) for a in out)
            return
        arrays = tuple(np.empty(shape, dtype) for dtype in (np.float64, np.float64, np.int16, np.float32))
        todo = np.ones(shape, bool)
        inner = (slice(old[0] - lo_r, old[0] - lo_r + old[2]), slice(old[1] - lo_c, old[1] - lo_c + old[3]))
        for new, kept in zip(arrays, self._arrays):
            new[inner] = kept
        todo[inner] = False
        rr, cc = np.nonzero(todo)
        out = _cast_pixels(self.scene, self.cam2home, self.zoom, rr + lo_r, cc + lo_c, decimation=self.decimation)
        for new, cast in zip(arrays, out):
            new[rr, cc] = cast
        self._block, self._arrays = (lo_r, lo_c) + shape, arrays


# ------------------------------------------------------------------ stage 2: defocus
def _reach(c: float) -> int:
    """How far (px) the blur of a disk of diameter ``c`` reaches: rim, kernel tail
    (2 px at the resolution it is applied) and, for large disks, the resampling."""
    F = _pyramid_factor(c)
    return F * int(math.ceil(c / (2.0 * F) + 2.0)) + F


def _level_position(c: np.ndarray) -> np.ndarray:
    return np.log1p(c / _BIN_C0) / _LEVEL_DELTA


def _level(k) -> np.ndarray:
    """Blur diameter (px) of kernel level k: 0, 0.08, 0.17, ... spaced 25 % in log(1 + c/0.5)."""
    return _BIN_C0 * np.expm1(np.asarray(k, float) * _LEVEL_DELTA)


@lru_cache(maxsize=512)
def disk_kernel(diameter_px: float) -> np.ndarray:
    """Band-limited disk PSF of the given diameter (px), normalised to sum 1.

    Its spectrum is the exact transfer function of a uniform disk,
    2 J1(pi c rho) / (pi c rho); the kernel is truncated 3 px past the rim with a
    smooth taper. Diameter 0 gives the identity (a single 1).
    """
    c = float(diameter_px)
    if c < 1e-3:
        return np.ones((1, 1))
    radius = int(math.ceil(c / 2.0 + 2.0))
    n = 1 << int(math.ceil(math.log2(2 * radius + 33)))
    f = np.fft.fftfreq(n)
    rho = np.hypot(f[:, None], f[None, :])
    x = np.pi * c * rho
    with np.errstate(invalid="ignore", divide="ignore"):
        otf = np.where(x > 1e-12, 2.0 * j1(x) / x, 1.0)
    psf = np.fft.fftshift(np.real(np.fft.ifft2(otf)))
    mid = n // 2
    k = psf[mid - radius:mid + radius + 1, mid - radius:mid + radius + 1].copy()
    yy, xx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    r = np.hypot(yy, xx)
    taper = np.clip((c / 2.0 + 2.0 - r) / 1.5, 0.0, 1.0)   # fade out over the last 1.5 px
    k *= taper
    return k / k.sum()


def _pyramid_factor(c: float) -> int:
    """Downsampling factor for blurring with a disk of diameter ``c`` (px): 1 below 16 px."""
    return 1 if c < _PYRAMID_MIN_PX else 1 << int(math.floor(math.log2(c / 8.0)))


def _blur_level(colour: np.ndarray, mask: np.ndarray, c: float, origin: tuple[int, int]):
    """Blur a level's premultiplied colour and coverage with a disk of diameter ``c`` px.

    Large disks are applied at a reduced resolution F (area downsampling on blocks
    aligned to absolute sensor coordinates, so that any window computes the same
    blocks; bilinear upsampling). The disk used at low resolution is shrunk so that
    the total second moment, including that of the box and tent resampling
    (F**2 / 4 per axis), equals the disk's c**2 / 16.
    """
    F = _pyramid_factor(c)
    if F == 1:
        kernel = disk_kernel(c)
        if kernel.size == 1:
            return colour, mask
        return (cv2.filter2D(colour, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT),
                cv2.filter2D(mask, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT))
    h, w = colour.shape
    oy, ox = origin
    py0, px0 = oy % F, ox % F                      # pad so blocks start on multiples of F
    hh = -(-(h + py0) // F) * F
    ww = -(-(w + px0) // F) * F
    kernel = disk_kernel(math.sqrt(max((c / F) ** 2 - 4.0, 0.0)))
    out = []
    for img in (colour, mask):
        big = np.zeros((hh, ww))
        big[py0:py0 + h, px0:px0 + w] = img
        small = big.reshape(hh // F, F, ww // F, F).mean(axis=(1, 3))
        small = cv2.filter2D(small, cv2.CV_64F, kernel, borderType=cv2.BORDER_CONSTANT)
        up = cv2.resize(small, (ww, hh), interpolation=cv2.INTER_LINEAR)
        out.append(up[py0:py0 + h, px0:px0 + w])
    return out[0], out[1]


_LEVEL_BITS = 6
"""Bits of a pixel's lower kernel level in its sort key (levels run 0..23 below MAX_BLUR_PX)."""
_ORDER_OFFSET = 32
"""Added to the occlusion order (-12..11 below MAX_BLUR_PX) to make it a small positive rank."""
_MISS_RANK = 63
"""Rank of "no surface": composited last."""


def _layer_keys(pos: np.ndarray, depth: np.ndarray, u_focus: float):
    """Per pixel: lower kernel level ``k0`` and a sort key (int16) = occlusion order, then level.

    Front-to-back order: near side, most blurred (nearest) first; then far side, least
    blurred first; misses (no surface) last. Small integer keys let numpy's stable sort
    run as a radix sort.
    """
    k0 = np.floor(pos).astype(np.int64)
    occ = np.floor(pos / _OCCLUSION_LEVELS).astype(np.int64)
    order = np.where(depth >= u_focus, occ, -occ - 1)
    ranks = np.where(np.isfinite(depth), order + _ORDER_OFFSET, _MISS_RANK)
    return k0, ((ranks << _LEVEL_BITS) + k0).astype(np.int16)


def _level_mask(shape, ly, lx, w_hi, level: int, bounds):
    """The weights a layer's pixels give kernel ``level``, as an array of the layer's box.

    A pixel at lower level k gives 1 - w_hi to level k and w_hi to level k + 1; with
    the layer's pixels sorted by k, both groups are slices (``bounds``: level -> slice).
    Returns None when no weight exceeds 1e-9.
    """
    mask = None
    for k, weight in ((level, None), (level - 1, "hi")):
        sl = bounds.get(k)
        if sl is None:
            continue
        w = w_hi[sl] if weight == "hi" else 1.0 - w_hi[sl]
        use = w > 1e-9
        if not use.any():
            continue
        if mask is None:
            mask = np.zeros(shape)
        mask[ly[sl][use], lx[sl][use]] = w[use]
    return mask


def _composite_layer(idx, k_layer, w_layer, rad64, trans, acc, origin):
    """Blur one occlusion layer's pixels (flat indices ``idx``) and composite it behind what
    is already in ``acc`` = (colour, coverage); ``trans`` is what still shows through."""
    H, W = rad64.shape
    k_lo, k_hi = int(k_layer[0]), int(k_layer[-1]) + 1
    rad_max = _reach(float(min(_level(k_hi), MAX_BLUR_PX)))
    rr, cc = np.divmod(idx, W)
    y0, y1 = max(int(rr.min()) - rad_max, 0), min(int(rr.max()) + rad_max + 1, H)
    x0, x1 = max(int(cc.min()) - rad_max, 0), min(int(cc.max()) + rad_max + 1, W)
    ly, lx = rr - y0, cc - x0
    box = (slice(y0, y1), slice(x0, x1))
    shape = (y1 - y0, x1 - x0)
    rad_box = rad64[box]
    levels, first = np.unique(k_layer, return_index=True)
    last = np.append(first[1:], k_layer.size)
    bounds = {int(k): slice(int(a), int(b)) for k, a, b in zip(levels, first, last)}
    layer_c = np.zeros(shape)
    layer_a = np.zeros(shape)
    for level in range(k_lo, k_hi + 1):
        mask = _level_mask(shape, ly, lx, w_layer, level, bounds)
        if mask is None:
            continue
        colour, mask = _blur_level(mask * rad_box, mask, float(min(_level(level), MAX_BLUR_PX)),
                                   (origin[0] + y0, origin[1] + x0))
        layer_c += colour
        layer_a += mask
    alpha = np.clip(layer_a, 0.0, 1.0)
    t = trans[box]
    acc[0][box] += t * layer_c
    acc[1][box] += t * alpha
    trans[box] = t * (1.0 - alpha)


def _defocus(radiance: np.ndarray, depth: np.ndarray, blur: np.ndarray, u_focus: float,
             origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Layered thin-lens defocus of a region (float64 result, same shape).

    ``blur`` holds each pixel's blur diameter (px), ``depth`` its depth (m) and
    ``u_focus`` the in-focus distance, which splits near and far layers; ``origin``
    is the region's top-left pixel on the sensor (row, col), which aligns the
    low-resolution blocks used for large blurs.

    Each pixel's light is split between the two kernel levels that bracket its blur
    diameter, with weights that preserve the second moment (linear in c**2), and the
    levels of one occlusion layer add. Occlusion layers (bins of blur diameter on
    each side of the plane of focus, two levels wide) are composited front to back.
    """
    H, W = radiance.shape
    pos = _level_position(blur)
    k0, keys = _layer_keys(pos, depth, u_focus)
    c_lo, c_hi = _level(k0), _level(k0 + 1)
    w_hi = np.clip((blur ** 2 - c_lo ** 2) / (c_hi ** 2 - c_lo ** 2), 0.0, 1.0)
    # one stable sort groups the pixels by layer and, inside a layer, by level
    sort = np.argsort(keys.ravel(), kind="stable")
    layer_of = keys.ravel()[sort] >> _LEVEL_BITS
    starts = np.flatnonzero(np.diff(layer_of)) + 1
    bounds = zip(np.concatenate(([0], starts)), np.append(starts, sort.size))
    acc = (np.zeros((H, W)), np.zeros((H, W)))
    trans = np.ones((H, W))
    rad64 = radiance.astype(np.float64)
    k_sorted, w_sorted = k0.ravel()[sort], w_hi.ravel()[sort]
    for s0, s1 in bounds:
        _composite_layer(sort[s0:s1], k_sorted[s0:s1], w_sorted[s0:s1], rad64, trans, acc, origin)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(acc[1] > 1e-9, acc[0] / acc[1], 0.0)


# ---------------------------------------------------------------------------- noise
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_PREVIEW_STREAM = np.uint64(0x5052455649455721)   # "PREVIEW!": the previews' noise seeds, apart from the grabs'


def _splitmix(z: np.ndarray) -> np.ndarray:
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


def pixel_noise(seed: int, camera: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Standard normal noise per pixel from a counter-based hash (float64, rows x cols grid).

    The value at (row, col) depends only on (seed, camera, row, col), so the noise of
    a window is the crop of the frame's.
    """
    with np.errstate(over="ignore"):
        base = _splitmix(np.uint64(seed & 0xFFFFFFFFFFFFFFFF) * np.uint64(4) + np.uint64(camera))
        r = np.asarray(rows, np.int64)[:, None].astype(np.uint64)
        c = np.asarray(cols, np.int64)[None, :].astype(np.uint64)
        z = _splitmix(base ^ _splitmix(r * np.uint64(0x10001) + c + np.uint64(0x5BD1E995)))
        u1 = ((z >> np.uint64(32)).astype(np.float64) + 0.5) / 4294967296.0
        u2 = ((z & np.uint64(0xFFFFFFFF)).astype(np.float64) + 0.5) / 4294967296.0
    return np.sqrt(-2.0 * np.log(u1)) * np.cos(2.0 * np.pi * u2)


# ------------------------------------------------------------------------ the world
_PAIR_POOL: ThreadPoolExecutor | None = None
_PAIR_POOL_LOCK = threading.Lock()


def _pair_pool() -> ThreadPoolExecutor:
    """Two threads that render the two cameras of a pair at once (numpy and OpenCV release
    the GIL in their array work, so on a machine with free cores a pair takes about as long
    as one frame)."""
    global _PAIR_POOL
    with _PAIR_POOL_LOCK:
        if _PAIR_POOL is None:
            _PAIR_POOL = ThreadPoolExecutor(max_workers=2, thread_name_prefix="vsr-render")
        return _PAIR_POOL


class VirtualHead:
    """The world: a scene seen by the virtual stereo head.

    Parameters
    ----------
    scene : Scene
    seed : int
        Drives all image noise; the same seed and command sequence give the same bytes.
    noise_sigma : float
        Read noise, grey levels (default 1).
    state : HeadState, optional
        Initial motor positions (default: pan, tilt, vergence 0; 17.5 mm; f/1.4).
    focus_motor : FocusMotor, optional
        The true focus motor (hidden from the observer). Defaults to the world's
        built-in truth, which differs a little from the datasheet.

    Attributes
    ----------
    device : HeadDevice
        What the observer holds.
    truth : GroundTruth
        What evaluation and tests hold.
    """

    def __init__(self, scene: Scene, *, seed: int = 0, noise_sigma: float = 1.0,
                 state: HeadState | None = None, focus_motor: FocusMotor | None = None):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if isinstance(noise_sigma, bool) or not isinstance(noise_sigma, (int, float)) or not 0 <= noise_sigma < 100:
            raise ValueError(f"noise_sigma must be a number of grey levels in 0..100, got {noise_sigma!r}")
        self._scene = scene
        self._seed = int(seed)
        self._noise_sigma = float(noise_sigma)
        self._focus_motor = focus_motor or _TRUE_FOCUS_MOTOR
        self._caches: OrderedDict = OrderedDict()
        self._preview_caches: OrderedDict = OrderedDict()   # apart, so previews evict no frame's cache
        self._caches_lock = threading.Lock()   # the two cameras of a pair render in two threads
        self._grab_count = 0
        self._preview_count = 0                # previews have their own noise counter (see preview)
        grab, grab_pair, preview = _grab_functions(self)
        self.device = HeadDevice(state or HeadState(), grab, grab_pair, preview_fn=preview)
        self.truth = GroundTruth(self)

    # the one place images are made
    def _pinhole(self, state: HeadState, side: str, decimation: int = 1):
        """The stage-1 cache of a camera pose: the sensor's tiles (a :class:`_PinholeCache`)
        or, with ``decimation`` > 1, a preview's grid (a :class:`_GridCache`, kept apart so
        that previews evict no frame's cache)."""
        key, caches = state.key(side), self._caches
        if decimation != 1:
            key, caches = (key, decimation), self._preview_caches
        with self._caches_lock:
            cache = caches.get(key)
            if cache is None:
                cache = (_PinholeCache(self._scene, camera2home(state, side), state.zoom) if decimation == 1
                         else _GridCache(self._scene, camera2home(state, side), state.zoom, decimation))
                caches[key] = cache
                while len(caches) > 6:
                    caches.popitem(last=False)
            else:
                caches.move_to_end(key)
        return cache

    def render(self, state: HeadState, side: str, window=None, *, noise_seed: int = 0,
               noise_sigma: float | None = None) -> np.ndarray:
        """Render an 8-bit image (height, width) of ``window`` for a head state.

        This is the pure renderer (no grab counter): the same arguments give the same
        bytes, and a window equals the crop of the full frame.
        """
        r0, c0, h, w = check_window(window)
        check_side(side)
        sigma = self._noise_sigma if noise_sigma is None else float(noise_sigma)
        blurred = self._blurred(state, side, (r0, c0, h, w))
        if sigma > 0:
            blurred = blurred + sigma * pixel_noise(noise_seed, 0 if side == "left" else 1,
                                                    np.arange(r0, r0 + h), np.arange(c0, c0 + w))
        return np.clip(np.rint(blurred), 0, 255).astype(np.uint8)

    def preview(self, state: HeadState, side: str, *, decimation: int = 4, noise_seed: int = 0,
                noise_sigma: float | None = None) -> np.ndarray:
        """A low-resolution picture of the full frame, for people (the live explorer).

        Preview pixel (i, j) stands for the ``decimation`` x ``decimation`` block of sensor
        pixels whose corner is (d i, d j): the same scene through the same optics on a
        sensor with d times the pixel pitch. Its ray passes through the block's centre,
        the texture is pre-filtered for the wider pixel, blur diameters are measured in
        block widths (the thin-lens disk of the full frame, divided by d; the same layered
        defocus, light from outside the field included) and the read noise is
        ``noise_sigma / d``, that of the mean of d**2 independent pixels. So it
        approximates the block means of :meth:`render`'s frame (tests/test_render.py
        measures how closely); it is not rounded to 8 bits.

        Parameters
        ----------
        state : HeadState
        side : {'left', 'right'}
        decimation : int
            One of :data:`vsrlib.common.optics.PREVIEW_DECIMATIONS`.
        noise_seed : int
        noise_sigma : float, optional
            Read noise of a sensor pixel (grey levels); default the world's.

        Returns
        -------
        (512 // d, 512 // d) float64 ndarray
            Grey levels, clipped to 0..255. Pure: the same arguments give the same values.
        """
        check_side(side)
        d = check_decimation(decimation)
        n = SENSOR_PX // d
        sigma = self._noise_sigma if noise_sigma is None else float(noise_sigma)
        blurred = self._blurred(state, side, (0, 0, n, n), decimation=d)
        if sigma > 0:
            grid = np.arange(n)
            blurred = blurred + (sigma / d) * pixel_noise(noise_seed, 0 if side == "left" else 1, grid, grid)
        return np.clip(blurred, 0.0, 255.0)

    def _grid_blur(self, state: HeadState, side: str, depth: np.ndarray, decimation: int):
        """Blur diameters (px of the grid: the sensor's, or a preview's d x d blocks) and the
        in-focus distance (m)."""
        c, u_focus = self._blur_px(state, side, depth)
        return (c if decimation == 1 else c / decimation), u_focus

    def _blur_px(self, state: HeadState, side: str, depth: np.ndarray) -> tuple[np.ndarray, float]:
        f = state.zoom
        s = float(self._focus_motor.sensor_distance(state.focus(side), f))
        u_focus = float(self._focus_motor.in_focus_distance(state.focus(side), f))
        with np.errstate(invalid="ignore"):
            c = blur_diameter_px(np.where(np.isfinite(depth), depth, np.inf), s, f, state.f_number)
        return np.minimum(np.nan_to_num(c, nan=MAX_BLUR_PX), MAX_BLUR_PX), u_focus

    def _blurred(self, state: HeadState, side: str, window: tuple, *, decimation: int = 1) -> np.ndarray:
        """Noise-free defocused image of a window (float64 grey levels); with ``decimation``
        d > 1, of a window of a preview's grid (see :meth:`preview`)."""
        r0, c0, h, w = window
        cache = self._pinhole(state, side, decimation)
        # Grow the margin until it covers the reach of the largest blur in the region.
        # Blur grows monotonically away from the plane of focus, so the depth
        # extremes of the region (and "no surface") bound it.
        margin = 4
        for _ in range(8):
            region = cache.region(r0 - margin, c0 - margin, h + 2 * margin, w + 2 * margin)
            depth = region[0]
            finite = depth[np.isfinite(depth)]
            probe = [finite.min(), finite.max()] if finite.size else []
            if finite.size < depth.size:
                probe.append(np.inf)
            probe = np.array(probe)
            c_max = float(self._grid_blur(state, side, probe, decimation)[0].max())
            # the widest kernel used is the level just above the largest blur
            c_kernel = min(float(_level(np.floor(_level_position(c_max)) + 1)), MAX_BLUR_PX)
            need = _reach(c_kernel) + _pyramid_factor(c_kernel)
            if need <= margin:
                break
            margin = need
        else:
            region = cache.region(r0 - margin, c0 - margin, h + 2 * margin, w + 2 * margin)
        depth, _, _, radiance = region
        c, u_focus = self._grid_blur(state, side, depth, decimation)
        out = _defocus(radiance, depth, c, u_focus, (r0 - margin, c0 - margin))
        return out[margin:margin + h, margin:margin + w]

    def _next_noise_seed(self) -> int:
        """The noise seed of the next grab: every grab has its own noise, reproducibly."""
        self._grab_count += 1
        with np.errstate(over="ignore"):
            return int(_splitmix(np.uint64(self._seed) * np.uint64(1_000_003) + np.uint64(self._grab_count)))

    def _grab_for_device(self, state: HeadState, side: str, window) -> np.ndarray:
        return self.render(state, side, window, noise_seed=self._next_noise_seed())

    def _next_preview_seed(self) -> int:
        """The noise seed of the next preview, from a counter of its own: a preview leaves
        the grab counter alone, so the grabs after it have the noise they have without it."""
        self._preview_count += 1
        with np.errstate(over="ignore"):
            stream = _splitmix(np.uint64(self._seed) ^ _PREVIEW_STREAM)
            return int(_splitmix(stream + np.uint64(self._preview_count)))

    def _preview_for_device(self, state: HeadState, side: str, decimation: int) -> np.ndarray:
        return self.preview(state, side, decimation=decimation, noise_seed=self._next_preview_seed())

    def _grab_pair_for_device(self, state: HeadState, window) -> tuple[np.ndarray, np.ndarray]:
        """Left then right, as two grabs (same noise seeds, same bytes), rendered at once."""
        seeds = [self._next_noise_seed() for _ in SIDES]
        futures = [_pair_pool().submit(self.render, state, side, window, noise_seed=seed)
                   for side, seed in zip(SIDES, seeds)]
        left, right = (f.result() for f in futures)
        return left, right


def _grab_functions(world: VirtualHead):
    """The device's ways to grab (one image, a pair): plain functions, so that no attribute
    of the device is a bound method of the world (``device._grab.__self__`` would be the
    VirtualHead)."""
    grab_for_device, pair_for_device = world._grab_for_device, world._grab_pair_for_device
    preview_for_device = world._preview_for_device

    def grab(state: HeadState, side: str, window) -> np.ndarray:
        return grab_for_device(state, side, window)

    def grab_pair(state: HeadState, window) -> tuple[np.ndarray, np.ndarray]:
        return pair_for_device(state, window)

    def preview(state: HeadState, side: str, decimation: int) -> np.ndarray:
        return preview_for_device(state, side, decimation)

    return grab, grab_pair, preview


class HeadDevice:
    """The world's implementation of :class:`vsrlib.observer.device.HeadDevice`:
    motors in, 8-bit images out.

    It reports the motor positions it was commanded to (:attr:`state`) and grabs
    images; it has no way to reach the scene, the true depth, the object ids or the
    true lens parameters. The lens is known only through the datasheet
    (:attr:`nominal_focus_motor`) and the observer's own calibration.
    """

    nominal_focus_motor = NOMINAL_FOCUS_MOTOR
    sensor_px = SENSOR_PX

    def __init__(self, state: HeadState, grab_fn, grab_pair_fn=None, *, preview_fn=None):
        self._state = state
        self._grab_fn = grab_fn
        self._grab_pair_fn = grab_pair_fn
        self._preview_fn = preview_fn
        self.frames_grabbed = 0
        self.pixels_grabbed = 0

    @property
    def state(self) -> HeadState:
        """The current motor positions (steps; angles via properties)."""
        return self._state

    def move(self, **commands) -> HeadState:
        """Command motors (see :func:`vsrlib.common.head.command`); returns the new state.

        A command past a travel limit raises :class:`vsrlib.common.head.MotorLimitError`
        and nothing moves.
        """
        self._state = headmod.command(self._state, **commands)
        return self._state

    def set_state(self, state: HeadState) -> HeadState:
        """Drive every motor to the positions of ``state`` (a HeadState)."""
        if not isinstance(state, HeadState):
            raise TypeError(f"set_state needs a HeadState, got {type(state).__name__}")
        return self.move(pan=state.pan, tilt=state.tilt, vergence_left=state.vergence_left,
                         vergence_right=state.vergence_right, zoom=state.zoom,
                         focus_left=state.focus_left, focus_right=state.focus_right, f_number=state.f_number)

    def grab(self, side: str, window=None) -> np.ndarray:
        """Grab an 8-bit image (height, width) from the ``side`` camera.

        Parameters
        ----------
        side : {'left', 'right'}
        window : (row, col, height, width), optional
            Read out only this part of the sensor (default: the full 512 x 512).
        """
        window = check_window(window)
        check_side(side)
        img = self._grab_fn(self._state, side, window)
        self.frames_grabbed += 1
        self.pixels_grabbed += img.size
        return img

    def grab_pair(self, window=None) -> tuple[np.ndarray, np.ndarray]:
        """Grab (left, right) images of the same window (exactly as ``grab("left")`` then
        ``grab("right")``; the world may render the two at once)."""
        if self._grab_pair_fn is None:
            return self.grab("left", window), self.grab("right", window)
        window = check_window(window)
        left, right = self._grab_pair_fn(self._state, window)
        self.frames_grabbed += 2
        self.pixels_grabbed += left.size + right.size
        return left, right

    def grab_preview(self, side: str, *, decimation: int = 4) -> np.ndarray:
        """A low-resolution preview of the ``side`` camera's full frame, for people.

        See :meth:`vsrlib.observer.device.HeadDevice.grab_preview`. It is not counted in
        :attr:`frames_grabbed` or :attr:`pixels_grabbed` (those count what an algorithm
        read), and its noise comes from a counter of its own, so the grabs after a preview
        have the bytes they would have without it.

        Returns
        -------
        (512 // decimation, 512 // decimation) float64 ndarray
            Grey levels 0..255 (not rounded).
        """
        check_side(side)
        decimation = check_decimation(decimation)
        if self._preview_fn is None:
            raise NotImplementedError("this device was built without a preview renderer")
        return self._preview_fn(self._state, side, decimation)


class GroundTruth:
    """Ground truth of a :class:`VirtualHead`, for :mod:`vsrlib.evaluate` and tests only."""

    def __init__(self, world: VirtualHead):
        self._world = world

    @property
    def scene(self) -> Scene:
        return self._world._scene

    @property
    def focus_motor(self) -> FocusMotor:
        """The true focus motor (offset and gain differ from the datasheet)."""
        return self._world._focus_motor

    def _state(self, state):
        return self._world.device.state if state is None else state

    def maps(self, side: str, state: HeadState | None = None, window=None) -> dict:
        """Per-pixel truth of a window: depth (camera z, m), range (m), object_id, radiance.

        Misses have depth and range ``inf`` and object id -1.
        """
        r0, c0, h, w = check_window(window)
        depth, rng, obj, rad = self._world._pinhole(self._state(state), side).region(r0, c0, h, w)
        return {"depth": depth.copy(), "range": rng.copy(), "object_id": obj.copy(), "radiance": rad.copy()}

    def depth_map(self, side: str, state: HeadState | None = None, window=None) -> np.ndarray:
        """Depth along the optical axis (m) of each pixel's surface point."""
        return self.maps(side, state, window)["depth"]

    def points_home(self, side: str, state: HeadState | None = None, window=None) -> np.ndarray:
        """(h, w, 3) surface points in the home frame (NaN for misses)."""
        state = self._state(state)
        r0, c0, h, w = check_window(window)
        rng = self.maps(side, state, window)["range"]
        rows, cols = np.mgrid[r0:r0 + h, c0:c0 + w]
        d = pixel_directions(state.zoom, rows, cols)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        A2B = camera2home(state, side)
        P = A2B[:3, 3] + rotate_vectors(A2B, d) * np.where(np.isfinite(rng), rng, np.nan)[..., None]
        return P

    def blur_map(self, side: str, state: HeadState | None = None, window=None) -> np.ndarray:
        """True blur diameter (px) of each pixel's surface point."""
        state = self._state(state)
        return self._world._blur_px(state, side, self.depth_map(side, state, window))[0]

    def in_focus_distance(self, step, zoom_m: float):
        """True in-focus distance (m) at a focus step and focal length (m)."""
        return self.focus_motor.in_focus_distance(step, zoom_m)

    def best_focus_step(self, distance_m: float, zoom_m: float) -> int:
        """The integer focus step whose true in-focus distance is nearest ``distance_m``."""
        steps = np.arange(headmod.FOCUS_STEPS + 1)
        u = self.focus_motor.in_focus_distance(steps, zoom_m)
        return int(steps[np.argmin(np.abs(np.where(np.isfinite(u), u, 1e9) - distance_m))])

    def raycast(self, origin_home, directions_home):
        """Scene ray cast in the home frame (see :meth:`vsrlib.world.scene.Scene.raycast`)."""
        return self.scene.raycast(origin_home, directions_home)

    def sharp_image(self, side: str, state: HeadState | None = None, window=None) -> np.ndarray:
        """The noise-free pinhole (all-in-focus) image of a window, float grey levels."""
        return self.maps(side, state, window)["radiance"].astype(np.float64)

    def render(self, state: HeadState, side: str, window=None, *, noise_seed: int = 0,
               noise_sigma: float | None = None) -> np.ndarray:
        """The pure renderer (see :meth:`VirtualHead.render`), for tests and figures."""
        return self._world.render(state, side, window, noise_seed=noise_seed, noise_sigma=noise_sigma)
