"""Analytic scenes: textured primitives, ray casting, and validated scene files.

The world side of the project (docs/architecture.md): a scene is a list of analytic primitives
(bounded plane, axis-aligned box, vertical cylinder), each carrying a
:class:`~vsrlib.world.texture.Texture` in its own surface coordinates, lit by one distant
light plus ambient light (Lambertian). Ray casting gives, per ray, the nearest hit
distance, point, object id, surface normal, surface coordinates and radiance.

Scene files (``scenes/*.toml``) are data, validated on load; every error names the
file, the key, the value and what is allowed, and no scene is built from a file with
any error in it. Coordinates are metres in the home frame (x right, y down, z forward).

New primitives subclass :class:`Primitive` (``_hit_rays``, ``_surface`` and
``from_table``, optionally ``_bounding_box``) and are registered in :data:`PRIMITIVES`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vsrlib.world.texture import Texture, albedo

_EPS_T = 1e-9
_CHUNK = 16000
"""Rays per batch. Temporaries of 16000 float64 stay below glibc's 128 KiB mmap
threshold, so malloc recycles them instead of page-faulting fresh memory in for each
(three times faster here), and they stay in cache."""


class SceneError(ValueError):
    """A scene file or scene description that cannot be used; the message says where."""


# ----------------------------------------------------------------------------- hits
@dataclass
class RayHits:
    """Nearest hits of N rays. Misses have ``object_id == -1`` and ``t == inf``.

    Attributes
    ----------
    t : (N,) float64, m
        Distance along the (unit) ray direction.
    object_id : (N,) int16
        Index into ``Scene.objects``, -1 for no hit.
    face : (N,) int8
        Face index within the object (box faces, cylinder side and caps).
    u, v : (N,) float64, m
        Surface coordinates on the hit face.
    normal : (N, 3) float64
        Unit surface normal at the hit, facing the ray's origin.
    """

    t: np.ndarray
    object_id: np.ndarray
    face: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray

    @classmethod
    def empty(cls, n: int) -> "RayHits":
        return cls(np.full(n, np.inf), np.full(n, -1, np.int16), np.zeros(n, np.int8),
                   np.zeros(n), np.zeros(n), np.zeros((n, 3)))

    def take(self, mask: np.ndarray, other: "RayHits", object_id: int) -> None:
        """Replace rows where ``mask`` by ``other``'s, tagging them ``object_id``."""
        self.t[mask] = other.t[mask]
        self.object_id[mask] = object_id
        self.face[mask] = other.face[mask]
        self.u[mask] = other.u[mask]
        self.v[mask] = other.v[mask]
        self.normal[mask] = other.normal[mask]


# ----------------------------------------------------------------------- validation
class _Reader:
    """Reads one TOML table, recording precise errors instead of raising at once."""

    def __init__(self, source: str, where: str, table, errors: list):
        self.source, self.where, self.table, self.errors = source, where, table, errors
        if not isinstance(table, dict):
            self.fail("", table, "a table")
            self.table = {}

    def fail(self, key: str, value, allowed: str) -> None:
        keypart = f"key '{key}'" if key else "value"
        self.errors.append(f"{self.source}: {self.where}: {keypart} = {value!r}: expected {allowed}")

    def check_keys(self, allowed: set[str], required: set[str]) -> None:
        for key in self.table:
            if key not in allowed:
                self.errors.append(f"{self.source}: {self.where}: unknown key '{key}' = {self.table[key]!r} "
                                   f"(allowed: {', '.join(sorted(allowed))})")
        for key in sorted(required - set(self.table)):
            self.errors.append(f"{self.source}: {self.where}: missing required key '{key}'")

    def number(self, key, default=None, *, lo=-math.inf, hi=math.inf, lo_open=False, what="a number"):
        if key not in self.table:
            return default
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            self.fail(key, value, what)
            return default
        if value < lo or value > hi or (lo_open and value == lo):
            self.fail(key, value, what)
            return default
        return float(value)

    def integer(self, key, default=None, *, lo=0, hi=2**31 - 1, what="an integer"):
        if key not in self.table:
            return default
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            self.fail(key, value, what)
            return default
        return int(value)

    def string(self, key, default=None, *, choices=None):
        if key not in self.table:
            return default
        value = self.table[key]
        if not isinstance(value, str) or not value or (choices and value not in choices):
            self.fail(key, value, f"one of {sorted(choices)}" if choices else "a non-empty string")
            return default
        return value

    def vector(self, key, default=None, *, n=3, what="a list of 3 numbers (m)"):
        if key not in self.table:
            return default
        value = self.table[key]
        ok = (isinstance(value, list) and len(value) == n and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in value))
        if not ok:
            self.fail(key, value, what)
            return default
        return np.array(value, dtype=float)

    def sub(self, key) -> "_Reader | None":
        if key not in self.table:
            return None
        return _Reader(self.source, f"{self.where}.{key}", self.table[key], self.errors)


_TEXTURE_KEYS = {"seed", "mean", "contrast", "wavelength_min", "wavelength_max"}


def _read_texture(r: _Reader | None, default_seed: int) -> Texture:
    if r is None:
        return Texture(seed=default_seed)
    r.check_keys(_TEXTURE_KEYS, set())
    t = Texture(
        seed=r.integer("seed", default_seed, what="an integer seed 0..2**31-1"),
        mean=r.number("mean", 0.5, lo=0.02, hi=1.0, what="an albedo 0.02..1"),
        contrast=r.number("contrast", 0.3, lo=0.0, hi=1.0, what="a relative contrast 0..1"),
        wavelength_min_m=r.number("wavelength_min", 0.5e-3, lo=1e-5, hi=10.0, lo_open=True,
                                  what="a wavelength in metres, 1e-5..10"),
        wavelength_max_m=r.number("wavelength_max", 0.25, lo=1e-5, hi=10.0, lo_open=True,
                                  what="a wavelength in metres, 1e-5..10"),
    )
    if t.wavelength_max_m < t.wavelength_min_m:
        r.fail("wavelength_max", t.wavelength_max_m, f"at least wavelength_min ({t.wavelength_min_m})")
    return t


# ----------------------------------------------------------------------- ray batches
_UNSET = object()


class _Rays:
    """A batch of rays from one origin, stored as per-axis 1-D arrays.

    Per-axis contiguous arrays are much cheaper than (N, 3) temporaries and fancy
    indexing; every quantity below is computed ray by ray with the same formula, so
    a ray's result never depends on which other rays are cast with it (a window of
    a frame equals the crop of the full frame).
    """

    __slots__ = ("origin", "dx", "dy", "dz", "_dd", "_bounds")

    def __init__(self, origin, dx, dy, dz, dd=None):
        self.origin = origin
        self.dx, self.dy, self.dz = dx, dy, dz
        self._dd = dd
        self._bounds = _UNSET

    @classmethod
    def from_directions(cls, origin, directions) -> "_Rays":
        origin = np.asarray(origin, float).reshape(3)
        D = np.asarray(directions, float).reshape(-1, 3)
        return cls(origin, np.ascontiguousarray(D[:, 0]), np.ascontiguousarray(D[:, 1]),
                   np.ascontiguousarray(D[:, 2]))

    def __len__(self) -> int:
        return self.dx.size

    @property
    def dd(self) -> np.ndarray:
        """Squared length of each direction."""
        if self._dd is None:
            self._dd = self.dx * self.dx + self.dy * self.dy + self.dz * self.dz
        return self._dd

    def direction_bounds(self):
        """Per-axis (min, max) of the direction components, or None if any is not finite."""
        if self._bounds is _UNSET:
            self._bounds = None
            if len(self):
                lo = [float(d.min()) for d in (self.dx, self.dy, self.dz)]
                hi = [float(d.max()) for d in (self.dx, self.dy, self.dz)]
                if all(math.isfinite(x) for x in lo + hi):
                    self._bounds = (lo, hi)
        return self._bounds

    def subset(self, idx) -> "_Rays":
        return _Rays(self.origin, self.dx[idx], self.dy[idx], self.dz[idx],
                     None if self._dd is None else self._dd[idx])


def _dot(vec, x, y, z) -> np.ndarray:
    """``vec . (x, y, z)`` per ray for a constant 3-vector, skipping its zero components
    (exact: a zero term adds nothing)."""
    out = None
    for c, a in zip(np.asarray(vec, float), (x, y, z)):
        c = float(c)
        if c == 0.0:
            continue
        if out is None:
            out = a.copy() if c == 1.0 else a * c
        elif c == 1.0:
            out += a
        elif c == -1.0:
            out -= a
        else:
            out += a * c
    return np.zeros_like(x) if out is None else out


def _bundle_may_hit(rays: _Rays, lo, hi) -> bool:
    """False if no ray of the batch can meet the box ``lo..hi`` ahead of the origin.

    Interval arithmetic on the batch's per-axis direction bounds (Python scalars, so
    almost free): a conservative test that lets a whole batch skip an object. It only
    decides which rays get the exact test, never the result of one."""
    bounds = rays.direction_bounds()
    if bounds is None:
        return True
    dmin, dmax = bounds
    o = [float(x) for x in rays.origin]
    t0, t1 = 0.0, math.inf
    inside = []
    for k in range(3):
        a, b = dmin[k], dmax[k]
        if o[k] < lo[k]:
            if b <= 0.0:
                return False
            t0 = max(t0, (lo[k] - o[k]) / b)
            if a > 0.0:
                t1 = min(t1, (hi[k] - o[k]) / a)
        elif o[k] > hi[k]:
            if a >= 0.0:
                return False
            t0 = max(t0, (hi[k] - o[k]) / a)
            if b < 0.0:
                t1 = min(t1, (lo[k] - o[k]) / b)
        else:
            inside.append(k)
    if t0 > t1 * (1.0 + 1e-12):
        return False
    for k in inside:
        # the coordinates reachable on the axis for t0 <= t <= t1
        a, b = dmin[k], dmax[k]
        reach_lo = o[k] + (a * t1 if a < 0.0 else a * t0)
        reach_hi = o[k] + (b * t1 if b > 0.0 else b * t0)
        if reach_hi < lo[k] or reach_lo > hi[k]:
            return False
    return True


def _slab_hits(rays: _Rays, lo, hi, *, inside_ok: bool = False):
    """Rays against the axis-aligned box ``lo..hi`` (slab method).

    The axes are taken one at a time and rays that already miss are dropped, so the
    later axes cost little; dropping a ray never changes the arithmetic of another.

    Returns
    -------
    idx : (M,) int ndarray
        Indices of the rays that enter the box ahead of the origin (with
        ``inside_ok``: that meet the box ahead of the origin, also from inside it).
    tnear : (M,) float64 ndarray
        Entry distance.
    axis : (M,) int8 ndarray
        Axis of the entry face (the slab entered last; the first such axis on ties).
    """
    o = rays.origin
    dirs = (rays.dx, rays.dy, rays.dz)
    idx = None                                 # None: every ray still in play
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            d = dirs[k] if idx is None else dirs[k][idx]
            inv = 1.0 / d
            t1 = (lo[k] - o[k]) * inv
            t2 = (hi[k] - o[k]) * inv
            # fmin/fmax ignore a NaN (origin on a slab plane with a zero direction component)
            lo_k, hi_k = np.fmin(t1, t2), np.fmax(t1, t2)
            if k == 0:
                tnear, tfar, axis = lo_k, hi_k, np.zeros(d.size, np.int8)
            else:
                later = lo_k > tnear
                tnear = np.where(later, lo_k, tnear)
                axis[later] = k
                tfar = np.minimum(tfar, hi_k)
            if k < 2 or inside_ok:
                # tnear only grows and tfar only shrinks with more axes: these rays are lost
                alive = (tnear <= tfar) & (tfar > _EPS_T)
                if k < 2 and np.count_nonzero(alive) > 0.6 * alive.size:
                    continue
            else:
                alive = (tnear <= tfar) & (tnear > _EPS_T) & (tnear < np.inf)
            keep = np.flatnonzero(alive)
            idx = keep if idx is None else idx[keep]
            tnear, tfar, axis = tnear[keep], tfar[keep], axis[keep]
    return idx, tnear, axis


def _padded(bounds):
    """A bounding box grown by a hair, so that culling with it is conservative."""
    lo, hi = (np.asarray(b, float) for b in bounds)
    pad = 1e-9 * (1.0 + np.abs(lo) + np.abs(hi))
    return lo - pad, hi + pad


_NO_HITS = (np.zeros(0, np.intp), np.zeros(0), np.zeros(0, np.int8))


# ----------------------------------------------------------------------- primitives
@dataclass
class Primitive:
    """Base class of scene primitives.

    Subclasses implement ``_hit_rays`` (nearest hit distance and face of the rays
    that hit), ``_surface`` (surface coordinates and normal at given hits),
    ``describe`` and ``from_table``, and may give a ``_bounding_box`` so that
    rays that miss it are skipped cheaply.
    """

    name: str
    texture: Texture

    type_name = "primitive"

    def intersect(self, origin: np.ndarray, directions: np.ndarray) -> RayHits:
        """Hits of rays from ``origin`` (3,) along unit ``directions`` (N, 3), m."""
        rays = _Rays.from_directions(origin, directions)
        hits = RayHits.empty(len(rays))
        idx, t, face = self._hit(rays)
        if idx.size:
            u, v, nx, ny, nz = self._surface(rays.subset(idx), t, face)
            hits.t[idx] = t
            hits.object_id[idx] = 0
            hits.face[idx] = face
            hits.u[idx] = u
            hits.v[idx] = v
            hits.normal[idx, 0] = nx
            hits.normal[idx, 1] = ny
            hits.normal[idx, 2] = nz
        return hits

    def describe(self) -> dict:
        raise NotImplementedError

    # --- ray casting internals (per-ray arithmetic only, see _Rays)
    _cull_each_ray = True
    """Test each ray against the bounding box before the exact test (worth it when
    the exact test costs more than the box's)."""

    def _bounding_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(lo (3,), hi (3,)) corners of an axis-aligned box enclosing the primitive, or
        None (no culling)."""
        return None

    def _hit(self, rays: _Rays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices of the rays that hit, their hit distances t (m) and face indices."""
        bounds = self._bounding_box()
        if bounds is None:
            return self._hit_rays(rays)
        # only rays entering the (slightly grown) bounding box go to the exact test
        lo, hi = _padded(bounds)
        if not _bundle_may_hit(rays, lo, hi):
            return _NO_HITS
        if not self._cull_each_ray:
            return self._hit_rays(rays)
        cand, _, _ = _slab_hits(rays, lo, hi, inside_ok=True)
        idx, t, face = self._hit_rays(rays.subset(cand))
        return cand[idx], t, face

    def _hit_rays(self, rays: _Rays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _surface(self, rays: _Rays, t: np.ndarray, face: np.ndarray) -> tuple:
        """(u, v, nx, ny, nz) at hits at distance ``t`` on ``face`` of each ray."""
        raise NotImplementedError


@dataclass
class Plane(Primitive):
    """A bounded plane: the parallelogram ``corner + a * edge_u + b * edge_v``, a, b in 0..1.

    Surface coordinates: u along ``edge_u``, v along ``edge_v`` (m, from the corner).
    """

    corner: np.ndarray = field(default_factory=lambda: np.zeros(3))
    edge_u: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0]))
    edge_v: np.ndarray = field(default_factory=lambda: np.array([0, 1.0, 0]))

    type_name = "plane"

    @property
    def normal(self) -> np.ndarray:
        return self._frame()[0].copy()

    def _frame(self):
        """(unit normal, dual vectors du and dv, |edge_u|, |edge_v|), cached per geometry.

        ``(P - corner) . du`` and ``(P - corner) . dv`` are the edge coefficients a, b
        of a point P on the plane (the dual basis handles oblique edges)."""
        corner, eu, ev = (np.asarray(x, float) for x in (self.corner, self.edge_u, self.edge_v))
        key = (corner.tobytes(), eu.tobytes(), ev.tobytes())
        cached = self.__dict__.get("_frame_cache")
        if cached is None or cached[0] != key:
            n = np.cross(eu, ev)
            n = n / np.linalg.norm(n)
            Gi = np.linalg.inv(np.array([[eu @ eu, eu @ ev], [eu @ ev, ev @ ev]]))
            du, dv = Gi[0, 0] * eu + Gi[0, 1] * ev, Gi[1, 0] * eu + Gi[1, 1] * ev
            cached = (key, (n, du, dv, float(np.linalg.norm(eu)), float(np.linalg.norm(ev))))
            self.__dict__["_frame_cache"] = cached
        return cached[1]

    _cull_each_ray = False      # the exact test is about as cheap as the box's

    def _bounding_box(self):
        corners = np.asarray(self.corner, float) + np.array([[0, 0], [1, 0], [0, 1], [1, 1]]) @ np.array(
            [np.asarray(self.edge_u, float), np.asarray(self.edge_v, float)])
        return corners.min(axis=0), corners.max(axis=0)

    def _coefficients(self, rays, t):
        """Edge coefficients (a, b) of the points at distance t along the rays."""
        _, du, dv, _, _ = self._frame()
        rel0 = rays.origin - np.asarray(self.corner, float)
        a = _dot(du, rays.dx, rays.dy, rays.dz)
        a *= t
        a += float(rel0 @ du)
        b = _dot(dv, rays.dx, rays.dy, rays.dz)
        b *= t
        b += float(rel0 @ dv)
        return a, b

    def _hit_rays(self, rays):
        n = self._frame()[0]
        denom = _dot(n, rays.dx, rays.dy, rays.dz)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = float((np.asarray(self.corner, float) - rays.origin) @ n) / denom
            a, b = self._coefficients(rays, t)
            ok = (t > _EPS_T) & (t < np.inf) & (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        idx = np.flatnonzero(ok)
        return idx, t[idx], np.zeros(idx.size, np.int8)

    def _surface(self, rays, t, face):
        a, b = self._coefficients(rays, t)
        n, _, _, len_u, len_v = self._frame()
        # the normal facing the ray's origin
        sign = np.where(_dot(n, rays.dx, rays.dy, rays.dz) < 0, 1.0, -1.0)
        a *= len_u
        b *= len_v
        return a, b, sign * n[0], sign * n[1], sign * n[2]

    def describe(self):
        return {"type": "plane", "corner": self.corner.tolist(), "edge_u": self.edge_u.tolist(),
                "edge_v": self.edge_v.tolist()}

    @classmethod
    def from_table(cls, r: _Reader, name: str, texture: Texture) -> "Plane | None":
        r.check_keys({"name", "type", "texture", "corner", "edge_u", "edge_v"}, {"corner", "edge_u", "edge_v"})
        corner, eu, ev = r.vector("corner"), r.vector("edge_u"), r.vector("edge_v")
        if corner is None or eu is None or ev is None:
            return None
        if np.linalg.norm(np.cross(eu, ev)) < 1e-9:
            r.fail("edge_v", ev.tolist(), f"an edge not parallel to edge_u {eu.tolist()} (both non-zero)")
            return None
        return cls(name, texture, corner, eu, ev)


@dataclass
class Box(Primitive):
    """An axis-aligned box ``min..max`` (m). Faces 0..5: -x, +x, -y, +y, -z, +z.

    Surface coordinates on each face: the two other axes' coordinates, from ``min``.
    """

    min: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max: np.ndarray = field(default_factory=lambda: np.ones(3))

    type_name = "box"

    def _hit(self, rays):
        if not _bundle_may_hit(rays, *_padded((self.min, self.max))):
            return _NO_HITS
        idx, t, axis = _slab_hits(rays, np.asarray(self.min, float), np.asarray(self.max, float))
        d_axis = np.choose(axis, (rays.dx[idx], rays.dy[idx], rays.dz[idx]))
        face = (2 * axis + (d_axis < 0)).astype(np.int8)  # a ray going -axis enters the max face
        return idx, t, face

    _hit_rays = _hit

    def _surface(self, rays, t, face):
        o, lo = rays.origin, np.asarray(self.min, float)
        axis = face // 2
        sign = np.where(face % 2 == 1, 1.0, -1.0)
        rx = (o[0] + rays.dx * t) - lo[0]
        ry = (o[1] + rays.dy * t) - lo[1]
        rz = (o[2] + rays.dz * t) - lo[2]
        u = np.where(axis == 0, ry, rx)
        v = np.where(axis == 2, ry, rz)
        return (u, v, np.where(axis == 0, sign, 0.0), np.where(axis == 1, sign, 0.0),
                np.where(axis == 2, sign, 0.0))

    def describe(self):
        return {"type": "box", "min": self.min.tolist(), "max": self.max.tolist()}

    @classmethod
    def from_table(cls, r, name, texture):
        r.check_keys({"name", "type", "texture", "min", "max"}, {"min", "max"})
        lo, hi = r.vector("min"), r.vector("max")
        if lo is None or hi is None:
            return None
        if np.any(hi <= lo):
            r.fail("max", hi.tolist(), f"every component greater than min {lo.tolist()}")
            return None
        return cls(name, texture, lo, hi)


@dataclass
class Cylinder(Primitive):
    """A closed vertical cylinder (axis parallel to y), m.

    Faces: 0 the side, 1 the top cap (y = y_min, facing -y), 2 the bottom cap.
    Side coordinates: u = arc length from the side facing -z (towards the platform),
    positive towards +x; v = y. Cap coordinates: x and z relative to the axis.
    """

    center_x: float = 0.0
    center_z: float = 0.0
    radius: float = 0.1
    y_min: float = 0.0
    y_max: float = 1.0

    type_name = "cylinder"

    def _bounding_box(self):
        r = self.radius
        return (np.array([self.center_x - r, self.y_min, self.center_z - r]),
                np.array([self.center_x + r, self.y_max, self.center_z + r]))

    def _hit_rays(self, rays):
        # the ray is inside the infinite cylinder for t_in..t_out and inside the slab
        # y_min..y_max for ty_in..ty_out; it meets the closed cylinder where both overlap
        o = rays.origin
        dx, dy, dz = rays.dx, rays.dy, rays.dz
        ox, oz = o[0] - self.center_x, o[2] - self.center_z
        c = ox * ox + oz * oz - self.radius ** 2
        a = dx * dx
        a += dz * dz
        b = dx * (2.0 * ox)
        b += dz * (2.0 * oz)
        with np.errstate(invalid="ignore", divide="ignore"):
            disc = b * b
            disc -= a * (4.0 * c)
            q = np.sqrt(disc)                  # NaN where the line misses the circle
            np.copysign(q, b, out=q)
            q += b
            q *= -0.5                          # numerically stable roots q / a and c / q
            r1 = q / a
            r2 = c / q
            t_in, t_out = np.fmin(r1, r2), np.fmax(r1, r2)
            vertical = a == 0.0
            if vertical.any():                 # parallel to the axis: inside the circle or not
                t_in[vertical] = -np.inf if c <= 0.0 else np.nan
                t_out[vertical] = np.inf if c <= 0.0 else np.nan
            ty1 = (self.y_min - o[1]) / dy
            ty2 = (self.y_max - o[1]) / dy
            ty_in, ty_out = np.fmin(ty1, ty2), np.fmax(ty1, ty2)
            level = dy == 0.0
            if level.any():                    # horizontal: inside the slab or not
                inside = self.y_min <= o[1] <= self.y_max
                ty_in[level] = -np.inf if inside else np.nan
                ty_out[level] = np.inf if inside else np.nan
            tnear = np.maximum(t_in, ty_in)
            tfar = np.minimum(t_out, ty_out)
            hit = (tnear <= tfar) & (tnear > _EPS_T)
            idx = np.flatnonzero(hit)
            t = tnear[idx]
            # entering through the side if it was reached after the slab, else a cap
            # (moving +y enters through y_min, the top cap, face 1)
            face = np.where(t_in[idx] >= ty_in[idx], 0, np.where(dy[idx] > 0, 1, 2)).astype(np.int8)
            if c <= 0.0 and self.y_min <= o[1] <= self.y_max:
                # the origin is inside: the surface ahead is where the ray leaves
                out = np.flatnonzero((tnear <= _EPS_T) & (tfar > _EPS_T) & (tnear <= tfar))
                face_out = np.where(t_out[out] <= ty_out[out], 0, np.where(dy[out] > 0, 2, 1)).astype(np.int8)
                order = np.argsort(np.concatenate([idx, out]), kind="stable")
                idx = np.concatenate([idx, out])[order]
                t = np.concatenate([t, tfar[out]])[order]
                face = np.concatenate([face, face_out])[order]
        return idx, t, face

    def _surface(self, rays, t, face):
        o = rays.origin
        px = (o[0] - self.center_x) + rays.dx * t
        py = o[1] + rays.dy * t
        pz = (o[2] - self.center_z) + rays.dz * t
        side = face == 0
        phi = np.arctan2(px, -pz)
        u = np.where(side, self.radius * phi, px)
        v = np.where(side, py, pz)
        nx = np.where(side, px / self.radius, 0.0)
        nz = np.where(side, pz / self.radius, 0.0)
        ny = np.where(face == 1, -1.0, np.where(face == 2, 1.0, 0.0))
        return u, v, nx, ny, nz

    def describe(self):
        return {"type": "cylinder", "center_x": self.center_x, "center_z": self.center_z,
                "radius": self.radius, "y_min": self.y_min, "y_max": self.y_max}

    @classmethod
    def from_table(cls, r, name, texture):
        r.check_keys({"name", "type", "texture", "center_x", "center_z", "radius", "y_min", "y_max"},
                     {"center_x", "center_z", "radius", "y_min", "y_max"})
        cx, cz = r.number("center_x"), r.number("center_z")
        radius = r.number("radius", lo=0.0, lo_open=True, what="a positive radius in metres")
        y0, y1 = r.number("y_min"), r.number("y_max")
        if None in (cx, cz, radius, y0, y1):
            return None
        if y1 <= y0:
            r.fail("y_max", y1, f"a value greater than y_min ({y0})")
            return None
        return cls(name, texture, cx, cz, radius, y0, y1)


PRIMITIVES: dict[str, type[Primitive]] = {"plane": Plane, "box": Box, "cylinder": Cylinder}


# ---------------------------------------------------------------------------- scene
@dataclass
class Lighting:
    """One distant light plus ambient; ``direction`` points towards the light (home frame).

    Image grey level = 255 * exposure * albedo * (ambient + (1 - ambient) * max(0, n . l)).
    The exposure is fixed: the cameras' automatic gain compensates for the aperture,
    so brightness does not change with the f-number.
    """

    direction: np.ndarray = field(default_factory=lambda: np.array([-0.3, -1.0, -0.6]))
    ambient: float = 0.35
    exposure: float = 1.2

    @property
    def unit_direction(self) -> np.ndarray:
        return self.direction / np.linalg.norm(self.direction)


@dataclass
class Scene:
    """A scene: named primitives and lighting, in the home frame (m)."""

    name: str
    objects: list[Primitive]
    lighting: Lighting = field(default_factory=Lighting)
    description: str = ""
    source: str = "<memory>"

    def __post_init__(self):
        names = [o.name for o in self.objects]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SceneError(f"{self.source}: object names must be unique, repeated: {dup}")
        if not self.objects:
            raise SceneError(f"{self.source}: a scene needs at least one object")

    @property
    def object_names(self) -> list[str]:
        return [o.name for o in self.objects]

    def object_index(self, name: str) -> int:
        try:
            return self.object_names.index(name)
        except ValueError:
            raise KeyError(f"no object named {name!r} in scene {self.name!r}; objects: {self.object_names}") from None

    def raycast(self, origin, directions) -> RayHits:
        """Nearest hits of rays from ``origin`` (3,) along unit ``directions`` (N, 3).

        Each ray's result depends on that ray alone, not on the others cast with it.
        """
        origin = np.asarray(origin, float).reshape(3)
        D = np.asarray(directions, float).reshape(-1, 3)
        n = len(D)
        hits = RayHits(np.full(n, np.inf), np.full(n, -1, np.int16), np.zeros(n, np.int8),
                       np.zeros(n), np.zeros(n), np.zeros((n, 3)))
        for s in range(0, n, _CHUNK):
            e = min(s + _CHUNK, n)
            rays = _Rays(origin, D[s:e, 0].copy(), D[s:e, 1].copy(), D[s:e, 2].copy())
            self._raycast_chunk(rays, hits.t[s:e], hits.object_id[s:e], hits.face[s:e],
                                hits.u[s:e], hits.v[s:e], hits.normal[s:e])
        return hits

    def _raycast_chunk(self, rays, t, object_id, face, u, v, normal) -> None:
        """Fill the given output views for one batch of rays."""
        n = len(rays)
        # pass 1: nearest distance per ray (a tie keeps the earlier object)
        for i, obj in enumerate(self.objects):
            idx, t_i, face_i = obj._hit(rays)
            if idx.size == 0:
                continue
            if idx.size == n and np.all(t_i < t):     # every ray (the common case of a backdrop)
                t[:], object_id[:], face[:] = t_i, i, face_i
                continue
            closer = t_i < t[idx]
            if not closer.all():
                idx, t_i, face_i = idx[closer], t_i[closer], face_i[closer]
            t[idx] = t_i
            object_id[idx] = i
            face[idx] = face_i
        # pass 2: surface coordinates and normals of the visible hits only
        for i, obj in enumerate(self.objects):
            sel = np.flatnonzero(object_id == i)
            if sel.size == 0:
                continue
            if sel.size == n:
                su, sv, nx, ny, nz = obj._surface(rays, t, face)
                u[:], v[:] = su, sv
                normal[:, 0], normal[:, 1], normal[:, 2] = nx, ny, nz
                break
            su, sv, nx, ny, nz = obj._surface(rays.subset(sel), t[sel], face[sel])
            u[sel] = su
            v[sel] = sv
            normal[sel, 0] = nx
            normal[sel, 1] = ny
            normal[sel, 2] = nz

    def radiance(self, hits: RayHits, footprint_m) -> np.ndarray:
        """Grey-level radiance (N,) float32 of the hits (0 for misses), before noise.

        ``footprint_m`` (N,) is each pixel's footprint on the surface (m), used to
        pre-filter the texture.
        """
        out = np.zeros(len(hits.t), np.float32)
        footprint_m = np.asarray(footprint_m, float).ravel()
        ambient = self.lighting.ambient
        light = self.lighting.unit_direction
        gain = np.float32(255.0 * self.lighting.exposure)
        for i, obj in enumerate(self.objects):
            sel_all = np.flatnonzero(hits.object_id == i)
            for s in range(0, sel_all.size, _CHUNK):
                sel = sel_all[s:s + _CHUNK]
                cos_light = _dot(light, *(hits.normal[:, k][sel] for k in range(3)))
                shade = (ambient + (1 - ambient) * np.maximum(cos_light, 0.0)).astype(np.float32)
                # decorrelate the faces of one object by shifting their coordinates
                shift = hits.face[sel] * 17.0
                a = albedo(obj.texture, hits.u[sel] + shift, hits.v[sel] - shift, footprint_m[sel])
                out[sel] = gain * a * shade
        return out


def scene_from_dict(data: dict, *, source: str = "<dict>") -> Scene:
    """Build a scene from the table structure of a scene file (see ``scenes/lab.toml``).

    Raises
    ------
    SceneError
        Listing every problem found, each naming the source, the key, the value and
        what is allowed.
    """
    errors: list[str] = []
    top = _Reader(source, "top level", data, errors)
    top.check_keys({"scene", "lighting", "objects"}, {"scene", "objects"})
    head = top.sub("scene")
    name, description = "unnamed", ""
    if head is not None:
        head.check_keys({"name", "description", "units"}, {"name"})
        name = head.string("name", "unnamed")
        description = head.table.get("description", "") if isinstance(head.table.get("description", ""), str) else ""
        if "description" in head.table and not isinstance(head.table["description"], str):
            head.fail("description", head.table["description"], "a string")
        head.string("units", "m", choices={"m"})
    lighting = Lighting()
    lt = top.sub("lighting")
    if lt is not None:
        lt.check_keys({"direction", "ambient", "exposure"}, set())
        direction = lt.vector("direction", lighting.direction, what="a non-zero list of 3 numbers")
        if np.linalg.norm(direction) == 0:
            lt.fail("direction", direction.tolist(), "a non-zero vector")
            direction = lighting.direction
        lighting = Lighting(direction, lt.number("ambient", 0.35, lo=0, hi=1, what="a fraction 0..1"),
                            lt.number("exposure", 1.2, lo=0, hi=10, lo_open=True, what="a positive gain up to 10"))
    objects: list[Primitive] = []
    raw = data.get("objects") if isinstance(data, dict) else None
    if "objects" in (data if isinstance(data, dict) else {}):
        if not isinstance(raw, list) or not raw:
            top.fail("objects", raw, "a non-empty array of tables ([[objects]])")
            raw = []
        for k, table in enumerate(raw):
            label = table.get("name", "?") if isinstance(table, dict) else "?"
            r = _Reader(source, f"objects[{k}] ({label})", table, errors)
            obj_name = r.string("name")
            kind = r.string("type", choices=set(PRIMITIVES))
            if "type" not in r.table:
                errors.append(f"{source}: objects[{k}] ({label}): missing required key 'type' "
                              f"(one of {sorted(PRIMITIVES)})")
            if "name" not in r.table:
                errors.append(f"{source}: objects[{k}]: missing required key 'name'")
            texture = _read_texture(r.sub("texture"), default_seed=k + 1)
            if obj_name is None or kind is None:
                continue
            obj = PRIMITIVES[kind].from_table(r, obj_name, texture)
            if obj is not None:
                objects.append(obj)
    if errors:
        raise SceneError(f"{len(errors)} problem(s) in scene {source}:\n  " + "\n  ".join(errors))
    return Scene(name=name, objects=objects, lighting=lighting, description=description, source=source)


def load_scene(path) -> Scene:
    """Load and validate a scene file (TOML).

    Parameters
    ----------
    path : str or Path
        A ``.toml`` scene file, e.g. ``scenes/lab.toml``.

    Raises
    ------
    SceneError
        The file is missing, is not valid TOML, or describes an invalid scene; the
        message names the file, the key, the value and what is allowed.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise SceneError(f"{path}: cannot read scene file: {e.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{path}: not valid TOML: {e}") from None
    return scene_from_dict(data, source=str(path))
