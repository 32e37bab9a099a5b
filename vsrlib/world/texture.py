"""Band-limited, multi-scale surface textures attached to surface coordinates.

A texture is a sum of octaves of band-pass random noise, defined on the surface's
own coordinates (u, v) in metres, so that it moves with the surface and carries
detail from sub-millimetre to decimetre scale: the same wall shows texture at
105 mm and at 17.5 mm. Each octave is a periodic band-pass tile (one octave wide,
centred on 8 texels per wavelength) looked up with bilinear interpolation at its own
scale, rotation and offset; the tile is made once per texture from its seed.

Pre-filtering (why the images do not alias): the pinhole image samples each pixel's
surface point, so octaves much finer than the pixel's footprint on the surface would
alias into noise. Each octave is attenuated by ``exp(-3 (footprint / wavelength)**2)``,
a Gaussian stand-in for the pixel's area integration (like a mip-map), and left out
at pixels where that gain is below 1e-3, so the pinhole image is what an ideal pixel
would see and is still a per-pixel function (a window equals the crop of a frame).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

TILE_TEXELS = 256
TEXELS_PER_WAVELENGTH = 8.0
_PREFILTER = 3.0


@dataclass(frozen=True)
class Texture:
    """Reflectance texture of one surface.

    Attributes
    ----------
    seed : int
        Seeds the noise tile and the octaves' rotations and offsets.
    mean : float
        Mean albedo, 0..1.
    contrast : float
        Standard deviation of the albedo relative to the mean (before clipping).
    wavelength_min_m, wavelength_max_m : float
        Finest and coarsest octave wavelengths (m).
    """

    seed: int = 0
    mean: float = 0.5
    contrast: float = 0.3
    wavelength_min_m: float = 0.5e-3
    wavelength_max_m: float = 0.25

    @property
    def wavelengths(self) -> np.ndarray:
        """Octave wavelengths (m), finest first."""
        n = int(np.floor(np.log2(self.wavelength_max_m / self.wavelength_min_m) + 1e-9)) + 1
        return self.wavelength_min_m * 2.0 ** np.arange(n)


@lru_cache(maxsize=64)
def _band_tile(seed: int) -> np.ndarray:
    """Periodic band-pass noise tile (float32, unit variance), one octave wide."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E47]))
    n = TILE_TEXELS
    white = rng.standard_normal((n, n))
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.fftfreq(n)[None, :]
    f = np.hypot(fx, fy)
    f0 = 1.0 / TEXELS_PER_WAVELENGTH
    with np.errstate(divide="ignore"):
        band = np.exp(-0.5 * (np.log2(np.where(f > 0, f, 1e-12) / f0) / 0.5) ** 2)
    band[0, 0] = 0.0
    tile = np.real(np.fft.ifft2(np.fft.fft2(white) * band))
    tile /= tile.std()
    return tile.astype(np.float32)


@lru_cache(maxsize=256)
def _octave_params(seed: int, n_octaves: int) -> np.ndarray:
    """(n, 4) rotation cos, sin and texel offsets of each octave."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x0C7A]))
    theta = rng.uniform(0, 2 * np.pi, n_octaves)
    off = rng.uniform(0, TILE_TEXELS, (n_octaves, 2))
    return np.column_stack([np.cos(theta), np.sin(theta), off])


_MAP_WIDTH = 1000   # cv2.remap maps are 2-D with sides below 32767: flat arrays are folded
_CHUNK = 16000
_MIN_GAIN = 1e-3
"""An octave whose pre-filter gain is below this at a pixel is left out at that pixel."""


def _texel_coordinate(a: np.ndarray, b: np.ndarray, ca: float, cb: float, offset: float, out: np.ndarray):
    """``ca * a + cb * b + offset`` (texels), computed in float64 and reduced to one tile
    period (0..256) before it is stored in float32 ``out``, which keeps sub-texel
    precision at the finest octaves, where coordinates reach millions of texels."""
    x = a * ca
    periods = b * cb
    x += periods
    x += offset
    np.multiply(x, 1.0 / TILE_TEXELS, out=periods)   # exact: scaling by powers of two
    np.floor(periods, out=periods)
    periods *= TILE_TEXELS
    np.subtract(x, periods, out=out, casting="same_kind")


@lru_cache(maxsize=64)
def _padded_tile(seed: int) -> np.ndarray:
    """The tile with its first row and column repeated after the last, so that bilinear
    lookups at 0..256 never reach cv2.remap's (much slower) border handling."""
    tile = _band_tile(seed)
    return np.ascontiguousarray(np.pad(tile, ((0, 1), (0, 1)), mode="wrap"))


def albedo(texture: Texture, u, v, footprint_m) -> np.ndarray:
    """Albedo at surface coordinates.

    Each pixel's value depends on its own (u, v, footprint) only, so any subset of
    pixels gets the same values as the whole.

    Parameters
    ----------
    texture : Texture
    u, v : (N,) ndarray
        Surface coordinates (m).
    footprint_m : (N,) ndarray
        Size of the pixel's footprint on the surface (m), for pre-filtering.

    Returns
    -------
    (N,) float32 ndarray
        Albedo in 0.02..1.
    """
    u = np.asarray(u, float).ravel()
    v = np.asarray(v, float).ravel()
    footprint = np.asarray(footprint_m, float).ravel()
    if not u.size == v.size == footprint.size:
        raise ValueError(f"u, v and footprint_m must have the same size, got {u.size}, {v.size}, {footprint.size}")
    if u.size > _CHUNK:
        # batches keep temporaries small and in cache; each pixel is computed on its own
        return np.concatenate([albedo(texture, u[s:s + _CHUNK], v[s:s + _CHUNK], footprint[s:s + _CHUNK])
                               for s in range(0, u.size, _CHUNK)])
    n = u.size
    waves = texture.wavelengths
    params = _octave_params(texture.seed, len(waves))
    tile = _padded_tile(texture.seed)
    width = min(_MAP_WIDTH, max(n, 1))
    maps = np.zeros((-(-n // width) * width, 2), np.float32)   # one interleaved (x, y) map
    total = np.zeros(n, np.float32)
    # Octaves from coarsest to finest: the gain exp(-3 (footprint / wavelength)**2) of
    # each finer octave (half the wavelength) is the fourth power of the previous one.
    # Pixels where an octave's gain is negligible are dropped from it and every finer one.
    active = None                     # indices into the pixels (None: all of them)
    uu, vv = u, v
    gain = np.exp(-_PREFILTER * (footprint / waves[-1]) ** 2)
    for k in range(len(waves) - 1, -1, -1):
        if k < len(waves) - 1:
            gain *= gain
            gain *= gain
        keep = gain >= _MIN_GAIN
        m = np.count_nonzero(keep)
        if m == 0:
            break
        if m < keep.size:
            sel = np.flatnonzero(keep)
            active = sel if active is None else active[sel]
            gain, uu, vv = gain[sel], uu[sel], vv[sel]
        c, s, ox, oy = params[k]
        scale = TEXELS_PER_WAVELENGTH / waves[k]
        _texel_coordinate(uu, vv, c * scale, -s * scale, ox, maps[:m, 0])
        _texel_coordinate(uu, vv, s * scale, c * scale, oy, maps[:m, 1])
        rows = -(-m // width)
        sample = cv2.remap(tile, maps[:rows * width].reshape(rows, width, 2), None, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_WRAP).reshape(-1)[:m]
        sample *= gain.astype(np.float32)
        if active is None:
            total += sample
        else:
            total[active] += sample
    a = texture.mean * (1.0 + (texture.contrast / np.sqrt(len(waves))) * total)
    return np.clip(a, 0.02, 1.0).astype(np.float32)
