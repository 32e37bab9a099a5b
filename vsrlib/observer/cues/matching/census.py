"""The census transform, of a whole image or of a lattice of its pixels.

The matching cost of the numpy backend and of both backends' evidence test is the
Hamming distance between census transforms of a ``block_size x block_size`` window
(Zabih & Woodfill 1994). Census is area-based and invariant to any monotonic change of
brightness, so the two cameras' small gain and offset differences cost nothing, and the
cost at ``(pixel, disparity)`` depends on that pixel and disparity only. The latter
matters for seeded windows: a box-filtered SAD or ZNCC over a window that straddles a
seed cell boundary would mix costs of *different* absolute disparities (a label is a
different disparity on each side), whereas the census window is compared at one
absolute disparity.

References
----------
.. [1] R. Zabih and J. Woodfill, "Non-parametric local transforms for computing visual
       correspondence", ECCV 1994.
.. [2] A. L. Abbott and N. Ahuja, ICCV 1988, Section 5 step 3 (the stereo module's
       matching).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["MAX_BLOCK_SIZE", "census", "census_rows", "smoothed_census"]

MAX_BLOCK_SIZE = 15
"""Largest census window side (px): 224 bits, so Hamming distances fit in uint8."""


def census(image: np.ndarray, block_size: int) -> np.ndarray:
    """Census transform of a whole image, packed into uint64 words.

    Parameters
    ----------
    image : (H, W) ndarray, grey levels
        Any real dtype (smoothed images are float32).
    block_size : int, px
        Side of the census window (odd, 3 to :data:`MAX_BLOCK_SIZE`; not checked here).

    Returns
    -------
    (n_words, H * W) uint64 ndarray
        Bit set where a neighbour in the ``block_size`` square is darker than the
        centre; the border is replicated. ``n_words = ceil((block_size**2 - 1) / 64)``.
    """
    radius = block_size // 2
    height, width = image.shape
    padded = np.pad(image, radius, mode="edge")
    n_bits = block_size * block_size - 1
    n_words = (n_bits + 63) // 64
    # Eight bits per uint8 plane, then the planes of a pixel viewed as uint64.
    byte_planes = np.zeros((8 * n_words, height, width), dtype=np.uint8)
    darker = np.empty((height, width), dtype=bool)
    bit = 0
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            if dr == 0 and dc == 0:
                continue
            neighbour = padded[radius + dr:radius + dr + height,
                               radius + dc:radius + dc + width]
            np.less(neighbour, image, out=darker)
            byte_planes[bit // 8] |= darker.view(np.uint8) << np.uint8(bit % 8)
            bit += 1
    words = np.ascontiguousarray(byte_planes.reshape(8 * n_words, -1).T).view(np.uint64)
    return np.ascontiguousarray(words.T)  # (n_words, H * W)


def census_rows(image, block_size, rows, *, col_step=1) -> list:
    """Census words at rows ``rows`` and columns ``col_step // 2 :: col_step``.

    The same bits as :func:`census` (neighbour darker than the centre, edge
    replicated), computed at those pixels only, with OpenCV's comparisons
    (several times faster than numpy's on these small arrays).

    Parameters
    ----------
    image : (H, W) uint8 or int16 ndarray, grey levels
        Types ``cv2.compare`` takes (the evidence lattice uses 1/16 grey level
        fixed point in int16).
    block_size : int, px
        Side of the census window (odd).
    rows : (R,) int ndarray
        Image rows to transform.
    col_step : int, px
        Column stride of the lattice (1: every column).

    Returns
    -------
    list of n_words (R, C) uint64 ndarray
        ``C`` the number of lattice columns.
    """
    radius = block_size // 2
    width = image.shape[1]
    padded = cv2.copyMakeBorder(image, radius, radius, radius, radius, cv2.BORDER_REPLICATE)
    n_words = (block_size * block_size - 1 + 63) // 64
    first = radius + col_step // 2
    centre = np.ascontiguousarray(padded[rows + radius, first:radius + width:col_step])
    n_cols = centre.shape[1]
    byte_planes = np.zeros((8 * n_words, rows.size, n_cols), dtype=np.uint8)
    darker = np.empty((rows.size, n_cols), dtype=np.uint8)
    bit = 0
    for dr in range(-radius, radius + 1):
        band = padded[rows + radius + dr]
        for dc in range(-radius, radius + 1):
            if dr == 0 and dc == 0:
                continue
            neighbour = band[:, first + dc:radius + dc + width:col_step]
            if col_step > 1:
                neighbour = np.ascontiguousarray(neighbour)
            cv2.compare(neighbour, centre, cv2.CMP_LT, dst=darker)
            cv2.bitwise_and(darker, 1 << (bit % 8), dst=darker)
            cv2.bitwise_or(byte_planes[bit // 8], darker, dst=byte_planes[bit // 8])
            bit += 1
    # interleave the byte planes of each word (cv2.merge is a fast transpose)
    return [cv2.merge(list(byte_planes[8 * i:8 * i + 8])).view(np.uint64)[..., 0]
            for i in range(n_words)]


def smoothed_census(image, block_size, *, presmooth_sigma) -> np.ndarray:
    """:func:`census` of an image after Gaussian smoothing (against sensor-noise bit flips).

    Parameters
    ----------
    image : (H, W) ndarray, grey levels
    block_size : int, px
        Side of the census window (odd).
    presmooth_sigma : float, px
        Standard deviation of the smoothing, in float32; 0 transforms ``image`` as given.

    Returns
    -------
    (n_words, H * W) uint64 ndarray
        As :func:`census`.
    """
    image = np.asarray(image)
    if presmooth_sigma > 0:
        image = cv2.GaussianBlur(image.astype(np.float32), (0, 0), presmooth_sigma)
    return census(image, block_size)
