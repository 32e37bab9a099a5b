"""Where the map is empty beside what it knows: targets for monocular focus (issue 14, item 2).

After the loop's fixations the map still has holes inside the field of interest where
stereo found nothing: strips beside occluding edges that only one camera sees, and
textured surfaces where no match was reliable. Focus needs one camera only, so each such
hole is a target for the long lens. This module finds them on the map alone (observer
side: nothing but the map is read):

* the field's unmapped cells within ``ring_cells`` of mapped ones (a hole or a strip
  beside known surfaces; farther out there is no range to sweep about);
* cut into tiles the size of the 105 mm view, each tile with at least ``min_cells`` of
  them is one target: the mean direction of its unmapped cells, and the range span of
  the mapped cells around it, widened by ``range_margin``, which the focus sweep covers.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3 (depth from focus needs
   one camera), 4.1.2 (criterion 8: uncover the unknown part of the field) and 7 (the
   cues fill what the others cannot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from vsrlib.common.head import ZOOM_MAX_M
from vsrlib.common.optics import SENSOR_PX, focal_length_px
from vsrlib.common.validate import check_number
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, check_field, directions_from_angles
from vsrlib.observer.map.surface_map import SurfaceMap

__all__ = ["GapTarget", "gap_targets", "view_width_rad", "LONG_VIEW_RAD"]


def view_width_rad(zoom_m: float) -> float:
    """Width (rad) of the square view at focal length ``zoom_m`` (m): 3.6 deg at 105 mm, 10.7 at 35."""
    return 2.0 * math.atan(SENSOR_PX / 2.0 / focal_length_px(zoom_m))


LONG_VIEW_RAD = view_width_rad(ZOOM_MAX_M)
"""Width of the view at 105 mm (rad), about 3.6 deg."""


@dataclass(frozen=True)
class GapTarget:
    """One hole of the map to range by focus.

    Attributes
    ----------
    azimuth, elevation : float, rad
        Mean direction (from home) of the tile's unmapped cells.
    range_m : (float, float), m
        Span of ranges the sweep covers: the mapped cells around the tile, widened.
    unmapped_cells : int
        The tile's unmapped cells next to mapped ones.
    """

    azimuth: float
    elevation: float
    range_m: tuple
    unmapped_cells: int

    @property
    def point_home(self) -> np.ndarray:
        """(3,) ndarray, m: the direction at the middle of the range span (the point to aim at)."""
        return directions_from_angles(self.azimuth, self.elevation) * float(np.mean(self.range_m))


def _near(tried, azimuth: float, elevation: float, radius: float) -> bool:
    return any(math.hypot(azimuth - a, elevation - e) < radius for a, e in tried)


def _checked(surface_map, field, tile_rad, ring_cells, min_cells, range_margin):
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    return (check_field(field), check_number("tile_rad", tile_rad, lo=surface_map.resolution, hi=math.pi / 2),
            check_number("ring_cells", ring_cells, lo=1, hi=500, integer=True),
            check_number("min_cells", min_cells, lo=1, integer=True),
            check_number("range_margin", range_margin, lo=0.0, hi=0.9))


def gap_targets(surface_map: SurfaceMap, *, field=FIELD_OF_INTEREST_RAD, tile_rad: float = 0.8 * LONG_VIEW_RAD,
                ring_cells: int = 20, min_cells: int = 150, range_margin: float = 0.15,
                tried=()) -> list[GapTarget]:
    """Holes of the map, largest first, as targets for a view at 105 mm.

    Parameters
    ----------
    surface_map : SurfaceMap
    field : (az_min, az_max, el_min, el_max), rad
        Only cells whose centres lie inside count (default the field of interest).
    tile_rad : float, rad
        Side of a tile (default 0.8 of the 105 mm view, so a tile's cells lie inside
        the view round its target).
    ring_cells : int
        An unmapped cell counts when a mapped cell lies within this many cells.
    min_cells : int
        Fewest such cells for a tile to be a target.
    range_margin : float
        The mapped ranges round the tile, min and max, widened by this share each way.
    tried : sequence of (azimuth, elevation), rad
        Directions aimed at already: a tile within half a tile of one is left out.

    Returns
    -------
    list of GapTarget
        Largest ``unmapped_cells`` first.
    """
    field, tile_rad, ring, min_cells, margin = _checked(surface_map, field, tile_rad, ring_cells, min_cells,
                                                        range_margin)
    mapped = surface_map.mapped
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * ring + 1, 2 * ring + 1))
    near_mapped = cv2.dilate(mapped.astype(np.uint8), kernel).astype(bool)
    gap = ~mapped & near_mapped & surface_map.field_mask(field)
    ranges = surface_map.range_grid()
    side = max(int(round(tile_rad / surface_map.resolution)), 1)
    targets = []
    rows, cols = np.nonzero(gap)
    if rows.size == 0:
        return targets
    for tr in range(rows.min() // side, rows.max() // side + 1):
        for tc in range(cols.min() // side, cols.max() // side + 1):
            r0, c0 = tr * side, tc * side
            cells = np.argwhere(gap[r0:r0 + side, c0:c0 + side])
            if len(cells) < min_cells:
                continue
            around = ranges[max(r0 - ring, 0):r0 + side + ring, max(c0 - ring, 0):c0 + side + ring]
            around = around[np.isfinite(around)]
            mr, mc = cells.mean(axis=0) + (r0, c0)
            az = surface_map.azimuth_min + (mc + 0.5) * surface_map.resolution
            el = surface_map.elevation_max - (mr + 0.5) * surface_map.resolution
            if around.size == 0 or _near(tried, az, el, tile_rad / 2):
                continue
            span = (float(around.min()) * (1.0 - margin), float(around.max()) * (1.0 + margin))
            targets.append(GapTarget(azimuth=float(az), elevation=float(el), range_m=span,
                                     unmapped_cells=int(len(cells))))
    return sorted(targets, key=lambda t: -t.unmapped_cells)
