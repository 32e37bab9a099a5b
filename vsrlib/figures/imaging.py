"""Figures of the imaging notebook (01): Figures 1, 4 and 5 of the paper, and the defocus check.

All drawings are top views x (right) against z (forward) of the home frame, as in the
paper's Figures 1, 2 and 4; lengths in metres, angles shown in degrees.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2.1, 6.1 and 6.3.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Arc, Circle, Polygon, Rectangle  # noqa: E402

from vsrlib.common.head import HeadState, camera2home, head2home  # noqa: E402
from vsrlib.common.optics import PIXEL_PITCH_M, SENSOR_PX, blur_diameter_px  # noqa: E402
from vsrlib.common.transforms import transform_points  # noqa: E402

__all__ = [
    "vergence_geometry",
    "plot_vergence_geometry",
    "plot_top_view",
    "visibility_marks",
    "plot_stereo_pair",
    "plot_defocus_check",
]

_LEFT_COLOUR = "tab:blue"
_RIGHT_COLOUR = "tab:red"


def _xz(P) -> np.ndarray:
    """Top-view coordinates (x, z) of home points (..., 3)."""
    P = np.asarray(P, float)
    return P[..., [0, 2]]


def vergence_geometry(state: HeadState) -> dict:
    """Figure 1 quantities of a head state, from the head kinematics.

    Angles ``a`` and ``b`` are measured, in the plane of the optical axes, between
    the baseline and the left and right optical axes (inside the triangle the axes
    make with the baseline); the vergence angle is ``v = pi - a - b``, and the
    vergence point, where the axes cross, lies B sin(b) / sin(v) along the left
    axis (law of sines), B the baseline.

    Returns
    -------
    dict
        ``O_left_home``, ``O_right_home`` ((3,), m), ``axis_left_home``,
        ``axis_right_home`` (unit (3,)), ``baseline_m``, ``a_rad``, ``b_rad``,
        ``v_rad``, ``vergence_point_home`` ((3,), m, NaN if the axes do not cross
        in front), ``vergence_distance_m`` (from the platform centre).
    """
    if not isinstance(state, HeadState):
        raise TypeError(f"state must be a HeadState, got {type(state).__name__}")
    left2home, right2home = camera2home(state, "left"), camera2home(state, "right")
    O_l, O_r = left2home[:3, 3], right2home[:3, 3]
    d_l, d_r = left2home[:3, 2], right2home[:3, 2]
    base = O_r - O_l
    baseline = float(np.linalg.norm(base))
    e = base / baseline
    a = math.acos(float(np.clip(np.dot(e, d_l), -1, 1)))
    b = math.acos(float(np.clip(np.dot(-e, d_r), -1, 1)))
    v = math.pi - a - b
    # Figure 1's triangle: by the law of sines the left optic point is B sin(b) / sin(v)
    # from the vergence point along its axis (the axes are coplanar with the baseline)
    point = np.full(3, np.nan)
    if v > 1e-9:
        point = O_l + baseline * math.sin(b) / math.sin(v) * d_l
    return {"O_left_home": O_l, "O_right_home": O_r, "axis_left_home": d_l, "axis_right_home": d_r,
            "baseline_m": baseline, "a_rad": a, "b_rad": b, "v_rad": v, "vergence_point_home": point,
            "vergence_distance_m": float(np.linalg.norm(point)) if np.all(np.isfinite(point)) else math.inf}


def _angle_deg(vec_xz) -> float:
    return math.degrees(math.atan2(vec_xz[1], vec_xz[0]))


def _draw_angle(ax, centre, from_xz, to_xz, radius, label, colour):
    """Arc (and label) for the angle from direction ``from_xz`` to ``to_xz`` at ``centre``."""
    t1, t2 = _angle_deg(from_xz), _angle_deg(to_xz)
    lo, hi = (t1, t2) if (t2 - t1) % 360 <= 180 else (t2, t1)
    ax.add_patch(Arc(centre, 2 * radius, 2 * radius, theta1=lo, theta2=hi if hi >= lo else hi + 360,
                     color=colour, lw=1.2))
    mid = math.radians(lo + ((hi - lo) % 360) / 2)
    ax.annotate(label, (centre[0] + 1.35 * radius * math.cos(mid), centre[1] + 1.35 * radius * math.sin(mid)),
                color=colour, ha="center", va="center", fontsize=10)


def _draw_vergence(ax, g: dict, point_home, *, detail: bool):
    O_l, O_r = _xz(g["O_left_home"]), _xz(g["O_right_home"])
    d_l, d_r = _xz(g["axis_left_home"]), _xz(g["axis_right_home"])
    d_l, d_r = d_l / np.linalg.norm(d_l), d_r / np.linalg.norm(d_r)
    Pv = _xz(g["vergence_point_home"])
    crossed = bool(np.all(np.isfinite(Pv)))
    reach = float(np.linalg.norm(Pv - O_l)) * 1.08 if crossed else 3.0
    ax.plot(*np.stack([O_l, O_r]).T, color="k", lw=2, label=f"baseline {g['baseline_m']:.3f} m")
    for O, d, colour, name in ((O_l, d_l, _LEFT_COLOUR, "left"), (O_r, d_r, _RIGHT_COLOUR, "right")):
        ax.plot(*np.stack([O, O + reach * d]).T, color=colour, lw=1.2, label=f"{name} optical axis")
        ax.plot(*O, "s", color=colour, ms=7)
    ax.plot(0.0, 0.0, "k+", ms=10)
    if crossed:
        ax.plot(*Pv, "o", color="purple", ms=6, label="vergence point")
    if point_home is not None:
        ax.plot(*_xz(point_home), "x", color="green", ms=10, mew=2, label="target")
    e = (O_r - O_l) / np.linalg.norm(O_r - O_l)
    if detail:
        _draw_angle(ax, O_l, e, d_l, 0.06, f"a = {math.degrees(g['a_rad']):.2f}°", _LEFT_COLOUR)
        _draw_angle(ax, O_r, d_r, -e, 0.06, f"b = {math.degrees(g['b_rad']):.2f}°", _RIGHT_COLOUR)
    elif crossed:
        _draw_angle(ax, Pv, -d_r, -d_l, 0.6, f"v = {math.degrees(g['v_rad']):.2f}°", "purple")


def plot_vergence_geometry(state: HeadState, point_home=None, ax=None):
    """Figure 1: top view of the verged cameras of a head state.

    Draws the baseline between the optic points, both optical axes, the angles a and
    b of each axis from the baseline, the vergence angle v = 180° - a - b and the
    vergence point, all from :func:`vergence_geometry` (the head kinematics).

    Parameters
    ----------
    state : HeadState
    point_home : (3,) array_like, optional
        A target point (m, home) to mark, e.g. the point the head was aimed at.
    ax : matplotlib Axes, optional
        Draw into this axes only; by default a figure with the whole geometry to
        scale and a close-up of the cameras is made.

    Returns
    -------
    matplotlib.figure.Figure

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.2.1 and Figure 1.
    """
    g = vergence_geometry(state)
    if ax is None:
        fig, (ax_full, ax_zoom) = plt.subplots(1, 2, figsize=(11, 6.5), gridspec_kw={"width_ratios": [1, 1.4]})
    else:
        fig, ax_full, ax_zoom = ax.figure, ax, None
    _draw_vergence(ax_full, g, point_home, detail=False)
    ax_full.set_aspect("equal")
    Pv = g["vergence_point_home"]
    centre_x = float(Pv[0]) if np.all(np.isfinite(Pv)) else 0.0
    ax_full.set_xlim(centre_x - 0.6, centre_x + 0.6)
    ax_full.set_xlabel("x (m, right)")
    ax_full.set_ylabel("z (m, forward)")
    text = (f"baseline {g['baseline_m']:.3f} m\n"
            f"a = {math.degrees(g['a_rad']):.3f}°, b = {math.degrees(g['b_rad']):.3f}°\n"
            f"v = 180° - a - b = {math.degrees(g['v_rad']):.3f}°\n")
    if np.all(np.isfinite(Pv)):
        text += f"vergence point (x, z) = ({Pv[0]:.3f}, {Pv[2]:.3f}) m"
    else:
        text += "axes parallel: no vergence point"
    ax_full.set_title("Figure 1: verged cameras, top view to scale")
    if ax_zoom is not None:
        _draw_vergence(ax_zoom, g, point_home, detail=True)
        ax_zoom.set_aspect("equal")
        ax_zoom.set_xlim(-0.25, 0.25)
        ax_zoom.set_ylim(-0.24, 0.2)
        ax_zoom.set_xlabel("x (m)")
        ax_zoom.set_title("close-up of the platform: angles a and b")
        st = state.as_dict()
        text += (f"\nhead: pan {st['pan_deg']:.3f}°, tilt {st['tilt_deg']:.3f}°,\n"
                 f"vergence {st['vergence_left_deg']:.2f}° (left), {st['vergence_right_deg']:.2f}° (right)")
        ax_zoom.text(0.02, 0.02, text, transform=ax_zoom.transAxes, va="bottom", fontsize=8,
                     bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "0.7"})
        ax_zoom.legend(loc="lower right", fontsize=7)
    else:
        ax_full.text(0.02, 0.98, text, transform=ax_full.transAxes, va="top", fontsize=8)
        ax_full.legend(loc="lower right", fontsize=7)
    return fig


# ------------------------------------------------------------------------ Figure 4
_OBJECT_COLOURS = ("tab:brown", "tab:olive", "tab:green", "tab:orange", "tab:purple", "tab:cyan", "tab:pink")


def _draw_primitive(ax, obj, colour) -> np.ndarray | None:
    """Draw one scene primitive in top view; returns its (x, z) outline points."""
    kind = getattr(obj, "type_name", "")
    if kind == "plane":
        c, eu, ev = obj.corner, obj.edge_u, obj.edge_v
        pts = _xz(np.stack([c, c + eu, c + eu + ev, c + ev]))
        ax.add_patch(Polygon(pts, closed=True, fill=False, lw=3, color=colour))
        anchor, align = pts[np.argmax(pts[:, 0])], ("right", "bottom")
    elif kind == "box":
        (x0, z0), (x1, z1) = _xz(obj.min), _xz(obj.max)
        ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, fill=True, alpha=0.3, color=colour, lw=1.5))
        pts = np.array([[x0, z0], [x1, z1]])
        anchor, align = np.array([x1, z0]), ("right", "bottom")
    elif kind == "cylinder":
        ax.add_patch(Circle((obj.center_x, obj.center_z), obj.radius, alpha=0.55, color=colour))
        pts = np.array([[obj.center_x - obj.radius, obj.center_z - obj.radius],
                        [obj.center_x + obj.radius, obj.center_z + obj.radius]])
        anchor, align = np.array([obj.center_x + obj.radius, obj.center_z]), ("left", "center")
    else:
        return None
    ax.annotate(f" {obj.name} ", anchor, ha=align[0], va=align[1], fontsize=8, color="k")
    return pts


def plot_top_view(scene, state: HeadState, ax=None, *, visibility: dict | None = None,
                  field_of_view_range_m: float | None = None):
    """Figure 4: top view (x against z) of the scene, the platform and both fields of view.

    Parameters
    ----------
    scene : Scene
        Planes, boxes and cylinders are drawn by their outline in the x-z plane.
    state : HeadState
        Head state; the fields of view are those of the current zoom
        (half-angle atan(3.3 mm / f)).
    ax : matplotlib Axes, optional
    visibility : dict, optional
        The result of :func:`vsrlib.evaluate.left_centre_visibility`: the left
        centre's scene point and the right camera's line of sight to it are drawn.
    field_of_view_range_m : float, optional
        Length of the drawn field-of-view edges (m); default: just past the farthest
        scene outline.

    Returns
    -------
    matplotlib.figure.Figure

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.3 and Figure 4.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 8))
    else:
        fig = ax.figure
    outlines = [p for p in (_draw_primitive(ax, o, _OBJECT_COLOURS[i % len(_OBJECT_COLOURS)])
                            for i, o in enumerate(scene.objects)) if p is not None]
    allpts = np.concatenate(outlines + [np.zeros((1, 2))])
    reach = field_of_view_range_m or float(np.max(np.linalg.norm(allpts, axis=1))) * 1.05
    # platform: a 0.5 m x 0.12 m plate turned by the pan angle
    head = head2home(state.pan, state.tilt)
    plate = transform_points(head, np.array([[-0.25, 0, -0.06], [0.25, 0, -0.06], [0.25, 0, 0.06], [-0.25, 0, 0.06]]))
    ax.add_patch(Polygon(_xz(plate), closed=True, color="0.6", alpha=0.6, label="platform"))
    half_fov = math.atan((SENSOR_PX / 2.0) * PIXEL_PITCH_M / state.zoom)
    for side, colour in (("left", _LEFT_COLOUR), ("right", _RIGHT_COLOUR)):
        cam2home = camera2home(state, side)
        O = cam2home[:3, 3]
        edges = []
        for ang in (-half_fov, half_fov):
            d_cam = np.array([math.sin(ang), 0.0, math.cos(ang)])
            edges.append(_xz(O + reach * (cam2home[:3, :3] @ d_cam)))
        ax.add_patch(Polygon(np.stack([_xz(O), edges[0], edges[1]]), closed=True, color=colour, alpha=0.10))
        for edge in edges:
            ax.plot(*np.stack([_xz(O), edge]).T, color=colour, lw=0.8)
        ax.plot(*np.stack([_xz(O), _xz(O + reach * cam2home[:3, 2])]).T, "--", color=colour, lw=0.8,
                label=f"{side} camera: optical axis, field of view {2 * math.degrees(half_fov):.1f}°")
        ax.plot(*_xz(O), "s", color=colour, ms=6)
    if visibility is not None:
        P = _xz(visibility["P_home"])
        O_l, O_r = _xz(camera2home(state, "left")[:3, 3]), _xz(camera2home(state, "right")[:3, 3])
        ax.plot(*P, "*", color="k", ms=12, label=f"left centre's point P on {visibility['object']}")
        if visibility.get("blocked"):
            Q = _xz(visibility["blocking_point_home"])
            ax.plot(*np.stack([O_r, Q]).T, color=_RIGHT_COLOUR, lw=1.8)
            ax.plot(*np.stack([Q, P]).T, ":", color=_RIGHT_COLOUR, lw=1.8)
            ax.plot(*Q, "X", color=_RIGHT_COLOUR, ms=10,
                    label=f"right line of sight to P blocked by {visibility['blocking_object']} "
                          f"at {visibility['blocking_distance_m']:.2f} m")
        else:
            ax.plot(*np.stack([O_r, P]).T, color=_RIGHT_COLOUR, lw=1.8)
        ax.plot(*np.stack([O_l, P]).T, color=_LEFT_COLOUR, lw=1.8)
    ax.set_aspect("equal")
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    ax.set_xlim(min(lo[0], -1.0) - 0.2, max(hi[0], 1.0) + 0.2)
    ax.set_ylim(-0.4, hi[1] + 0.3)
    ax.set_xlabel("x (m, right)")
    ax.set_ylabel("z (m, forward)")
    ax.set_title(f"Figure 4: top view of the scene '{scene.name}' (home frame, to scale), "
                 f"zoom {state.zoom * 1e3:.1f} mm")
    ax.legend(loc="lower left", fontsize=7)
    ax.grid(alpha=0.3)
    return fig


# ------------------------------------------------------------------------ Figure 5
def visibility_marks(visibility: dict) -> dict:
    """Marks for :func:`plot_stereo_pair` from :func:`vsrlib.evaluate.left_centre_visibility`.

    The left image gets the centre; the right image gets where the left centre's
    scene point projects, marked hidden (with the reason) or visible.
    """
    lr, lc = visibility["left_pixel"]
    rr, rc = visibility["right_pixel"]
    if visibility["blocked"]:
        why = f"hidden: blocked by {visibility['blocking_object']} at {visibility['blocking_distance_m']:.2f} m"
    elif not visibility["in_right_field_of_view"]:
        why = "hidden: outside the right field of view"
    elif not visibility["faces_right"]:
        why = "hidden: surface faces away"
    else:
        why = "visible"
    return {
        "left": [{"row": lr, "col": lc, "label": f"centre: P on {visibility['object']} "
                  f"at {visibility['range_m']:.2f} m", "hidden": False}],
        "right": [{"row": rr, "col": rc, "label": f"P would project here; {why}",
                   "hidden": bool(visibility["hidden_from_right"])}],
    }


def plot_stereo_pair(left, right, *, marks: dict | None = None, titles=("left", "right"), note: str | None = None):
    """Figure 5: a stereo pair side by side, with marked pixels.

    Parameters
    ----------
    left, right : (H, W) uint8 ndarray
        Images, indexed (row, col).
    marks : dict, optional
        ``{"left": [...], "right": [...]}``, each a list of dicts with ``row``,
        ``col`` (px), ``label`` and ``hidden`` (a hidden point is drawn as a red
        cross in a dashed circle, a visible one as a green cross-hair); see
        :func:`visibility_marks`.
    titles : (str, str)
        Panel titles.
    note : str, optional
        A line of text under the figure.

    Returns
    -------
    matplotlib.figure.Figure

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.3 and Figure 5.
    """
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.4))
    for ax, img, title, side in zip(axes, (left, right), titles, ("left", "right")):
        img = np.asarray(img)
        ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        ax.set_title(title)
        ax.set_xlabel("col (px)")
        ax.set_ylabel("row (px)")
        for m in (marks or {}).get(side, []):
            r, c = m["row"], m["col"]
            if m.get("hidden"):
                ax.plot(c, r, "x", color="red", ms=14, mew=2.5)
                ax.add_patch(Circle((c, r), 18, fill=False, ls="--", color="red", lw=1.5))
                colour = "red"
            else:
                ax.plot(c, r, "+", color="lime", ms=18, mew=2)
                colour = "lime"
            ax.annotate(m.get("label", ""), (c, r), xytext=(0, 24), textcoords="offset points",
                        ha="center", fontsize=9, color="k",
                        bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": colour},
                        arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.2})
    if note:
        fig.text(0.5, 0.01, note, ha="center", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


# ------------------------------------------------------------------ defocus check
def plot_defocus_check(df, *, tolerance: float = 0.10):
    """Measured blur diameter against the formula c = D |s - v| / v.

    Parameters
    ----------
    df : pandas.DataFrame
        From :func:`vsrlib.evaluate.defocus_check` (``distance_m``, ``formula_px``,
        ``measured_px``, ``rel_error``; with ``sensor_distance_m``, ``zoom_m`` and
        ``f_number`` of one lens setting the formula is drawn as a curve).
    tolerance : float
        Relative error drawn as the acceptance line (fraction).

    Returns
    -------
    matplotlib.figure.Figure

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 2.3.
    """
    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.5))
    lo = max(min(df["formula_px"].min(), df["measured_px"].min()) * 0.7, 1e-2)
    hi = max(df["formula_px"].max(), df["measured_px"].max()) * 1.4
    ax1.loglog([lo, hi], [lo, hi], "k-", lw=0.8, label="measured = formula")
    ax1.fill_between([lo, hi], [lo * (1 - tolerance), hi * (1 - tolerance)],
                     [lo * (1 + tolerance), hi * (1 + tolerance)], color="0.85", label=f"±{tolerance:.0%}")
    ax1.loglog(df["formula_px"], df["measured_px"], "o", color="tab:blue")
    ax1.set_xlabel("formula c = D|s - v|/v (px)")
    ax1.set_ylabel("measured blur diameter (px)")
    ax1.legend(fontsize=8)
    ax1.set_title("blur diameter: measured against formula")
    order = np.argsort(df["distance_m"].to_numpy())
    d = df["distance_m"].to_numpy()[order]
    if {"sensor_distance_m", "zoom_m", "f_number"} <= set(df.columns) and df["sensor_distance_m"].nunique() == 1:
        u = np.linspace(d.min() - 0.02 * np.ptp(d), d.max() + 0.02 * np.ptp(d), 400)
        row = df.iloc[0]
        ax2.plot(u, blur_diameter_px(u, row["sensor_distance_m"], row["zoom_m"], row["f_number"]), "-",
                 color="k", lw=1, label="formula D|s - v|/v")
    else:
        ax2.plot(d, df["formula_px"].to_numpy()[order], "-", color="k", lw=1, label="formula")
    ax2.plot(d, df["measured_px"].to_numpy()[order], "o", color="tab:blue", label="measured")
    ax2.set_xlabel("plane distance (m)")
    ax2.set_ylabel("blur diameter (px)")
    ax2.legend(fontsize=8)
    ax2.set_title("blur against distance")
    ax3.plot(df["formula_px"], df["rel_error"], "o", color="tab:blue")
    ax3.axhline(tolerance, color="tab:red", ls="--", label=f"tolerance {tolerance:.0%}")
    ax3.set_xscale("log")
    ax3.set_xlabel("formula blur (px)")
    ax3.set_ylabel("relative error |measured - formula| / formula")
    ax3.set_ylim(0, max(tolerance * 1.3, float(df["rel_error"].max()) * 1.2))
    ax3.legend(fontsize=8)
    ax3.set_title(f"largest relative error {df['rel_error'].max():.3f}")
    fig.tight_layout()
    return fig
