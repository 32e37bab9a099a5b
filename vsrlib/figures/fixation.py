"""Figures of the fixation notebook: Figure 2 on the run's geometry, the NCC curve,
Figures 6 and 7 (fixated pairs).

Every figure is drawn from a :class:`vsrlib.observer.fixate.record.FixationRecord` (the run's
actual motor states, focus ranges and points); the scene is used only to draw the
objects' outlines.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Figures 2, 6 and 7; Section 6.3.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from vsrlib.common.head import BASELINE_M, HeadState
from vsrlib.observer.cues.vergence import optic_point, optical_axis
from vsrlib.observer.fixate.record import FixationRecord

__all__ = ["draw_scene_top", "plot_figure2", "plot_ncc_curve", "plot_pair", "plot_range_agreement"]


def draw_scene_top(ax, scene, *, y_level: float | None = 0.0, color="0.55"):
    """Draw a scene's objects in top view (x against z) on ``ax``.

    Planes are drawn as their outline's x-z extent, boxes as rectangles, cylinders as
    circles. With ``y_level`` given, only objects whose vertical extent contains that
    height (the cameras' plane at y = 0) are drawn solid; the others dashed.
    """
    from matplotlib.patches import Circle, Polygon, Rectangle

    for obj in scene.objects:
        kind = type(obj).__name__.lower()
        if kind == "plane":
            c, u, v = obj.corner, obj.edge_u, obj.edge_v
            pts = np.array([c, c + u, c + u + v, c + v])
            ys = pts[:, 1]
        elif kind == "box":
            ys = np.array([obj.min[1], obj.max[1]])
        elif kind == "cylinder":
            ys = np.array([obj.y_min, obj.y_max])
        else:
            continue
        at_level = y_level is None or (ys.min() <= y_level <= ys.max())
        style = dict(edgecolor=color, facecolor=(0.85, 0.85, 0.85, 0.5) if at_level else "none",
                     linestyle="-" if at_level else "--", linewidth=1.0)
        if kind == "plane":
            xz = pts[:, [0, 2]]
            if np.ptp(xz[:, 0]) < 1e-9 or np.ptp(xz[:, 1]) < 1e-9:
                ax.plot(xz[:, 0], xz[:, 1], color=color, lw=2.0, ls=style["linestyle"])
            else:
                ax.add_patch(Polygon(xz, closed=True, **style))
        elif kind == "box":
            ax.add_patch(Rectangle((obj.min[0], obj.min[2]), obj.max[0] - obj.min[0], obj.max[2] - obj.min[2],
                                   **style))
        else:
            ax.add_patch(Circle((obj.center_x, obj.center_z), obj.radius, **style))


def _camera(ax, state: HeadState, side: str, length: float, *, color, ls="-", label=None, end=None):
    o = optic_point(state, side)
    d = optical_axis(state, side)
    e = o + length * d if end is None else np.asarray(end, float)
    ax.plot([o[0], e[0]], [o[2], e[2]], color=color, ls=ls, lw=1.2, label=label)
    ax.plot(o[0], o[2], marker="^", color=color, ms=7)
    return e


def plot_figure2(record: FixationRecord, scene=None, *, xlim=(-0.45, 0.45), zlim=(-0.1, 3.9), axes=None):
    """Figure 2 on the actual geometry of a fixation run (top views).

    Panels: (a) the starting pose, the left camera's axis to the point P located by its
    focus; (b) the first attempt, both cameras aimed at P, the right axis stopping at Q,
    the nearer surface point its focus found (the occlusion); (c) the final fixation,
    both axes meeting at the registered fixation point. The x axis is stretched (the
    angles involved are 2 to 3 degrees), as the tick labels show.

    Parameters
    ----------
    record : FixationRecord
    scene : Scene, optional
        For the objects' outlines.
    xlim, zlim : (float, float), m
    axes : sequence of 3 Axes, optional

    Returns
    -------
    fig : matplotlib Figure
    """
    if axes is None:
        fig, axes = plt.subplots(1, 3, figsize=(12, 5.2), sharey=True)
    else:
        fig = axes[0].figure
    titles = ["(a) start: left axis to P", "(b) aim at P: right view blocked at Q",
              "(c) fixated" if record.success else "(c) end (not fixated)"]
    for ax, title in zip(axes, titles):
        if scene is not None:
            draw_scene_top(ax, scene)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(*xlim)
        ax.set_ylim(*zlim)
        ax.set_xlabel("x (m, stretched)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("z (m)")
    _figure2_start(axes[0], record, zlim[1])
    if record.attempts:
        _figure2_first_attempt(axes[1], record, zlim[1])
    if record.fixated_state is not None and record.fixation_point_home is not None:
        _figure2_fixated(axes[2], record)
    fig.suptitle("Figure 2 on the run's geometry: occlusion during fixation (top view, home frame)")
    fig.tight_layout()
    return fig


def _figure2_start(ax, record: FixationRecord, length: float) -> None:
    """Panel (a): the starting pose, the left axis to the point P its focus located."""
    initial = next((e for e in record.estimates if e.stage == "initial"), None)
    s0 = record.initial_state
    P = initial.point_home if initial is not None and initial.point_home is not None else record.initial_target_home
    _camera(ax, s0, "left", 0, color="C0", end=P if P is not None else optic_point(s0, "left") +
            length * optical_axis(s0, "left"), label="left axis")
    _camera(ax, s0, "right", length, color="C1", ls=":", label="right axis")
    if P is not None:
        ax.plot(P[0], P[2], "o", color="C3")
        ax.annotate("P", (P[0], P[2]), xytext=(6, -12), textcoords="offset points", color="C3")


def _figure2_first_attempt(ax, record: FixationRecord, length: float) -> None:
    """Panel (b): the first attempt, each axis to its focus range; Q where a view is blocked."""
    first = record.attempts[0]
    for side, color in (("left", "C0"), ("right", "C1")):
        Pf = first.focus_point(side)
        _camera(ax, first.state, side, 0, color=color, end=Pf if Pf is not None else
                optic_point(first.state, side) + length * optical_axis(first.state, side),
                label=f"{side} axis to its focus range")
    T = first.target_home
    ax.plot(T[0], T[2], "o", mfc="none", color="C3")
    ax.annotate("P", (T[0], T[2]), xytext=(6, 4), textcoords="offset points", color="C3")
    occ = record.occlusions[0] if record.occlusions else None
    if occ is not None:
        Q = occ.blocking_point_home
        ax.plot(Q[0], Q[2], "s", color="C2")
        ax.annotate(f"Q ({occ.blocked_side} blocked)", (Q[0], Q[2]), xytext=(8, -4),
                    textcoords="offset points", color="C2", fontsize=9)
        # the dashed remainder of the blocked camera's axis to P
        ax.plot([Q[0], T[0]], [Q[2], T[2]], color="C1", ls="--", lw=0.8)
    ax.legend(loc="lower right", fontsize=7)


def _figure2_fixated(ax, record: FixationRecord) -> None:
    """Panel (c): both axes meeting at the registered fixation point; the stored occluded points."""
    F = record.fixation_point_home
    for side, color in (("left", "C0"), ("right", "C1")):
        _camera(ax, record.fixated_state, side, 0, color=color, end=F)
    ax.plot(F[0], F[2], "*", color="C2", ms=12)
    ax.annotate(f"fixation\n{np.linalg.norm(F):.3f} m", (F[0], F[2]), xytext=(8, -18),
                textcoords="offset points", color="C2", fontsize=9)
    for o in record.occlusions:
        ax.plot(o.occluded_point_home[0], o.occluded_point_home[2], "o", mfc="none", color="C3")
        ax.annotate("stored P (occluded)", (o.occluded_point_home[0], o.occluded_point_home[2]),
                    xytext=(6, 4), textcoords="offset points", color="C3", fontsize=8)


def plot_ncc_curve(record_or_curve, *, ax=None, baseline_m: float = BASELINE_M):
    """NCC of the image centres against the vergence (Section 2.2.2, step 2.3).

    Marks the best whole step and the sub-step (parabola) vergence; the top axis gives
    the fixation distance ``(B / 2) / tan(v)`` each vergence implies.
    """
    curve = record_or_curve.ncc if isinstance(record_or_curve, FixationRecord) else record_or_curve
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
    else:
        fig = ax.figure
    if curve is None:
        ax.text(0.5, 0.5, "no registration (fixation did not settle)", ha="center", transform=ax.transAxes)
        return fig
    v_deg = np.degrees(curve.vergence_rad)
    ax.plot(v_deg, curve.score, "o-", ms=4, label="NCC of 48 x 48 centres")
    ax.axvline(math.degrees(curve.best_vergence_rad), color="C2", ls="--", lw=1,
               label=f"best step {math.degrees(curve.best_vergence_rad):.2f} deg")
    ax.axvline(math.degrees(curve.refined_vergence_rad), color="C3", ls=":", lw=1.2,
               label=f"sub-step {math.degrees(curve.refined_vergence_rad):.3f} deg")
    ax.set_xlabel("vergence per camera (deg)")
    ax.set_ylabel(f"NCC ({curve.method})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)

    def to_dist(v):
        v = np.radians(np.asarray(v, float))
        with np.errstate(divide="ignore"):
            return (baseline_m / 2.0) / np.tan(np.maximum(v, 1e-6))

    def to_v(d):
        d = np.asarray(d, float)
        return np.degrees(np.arctan2(baseline_m / 2.0, np.maximum(d, 1e-6)))

    top = ax.secondary_xaxis("top", functions=(to_dist, to_v))
    top.set_xlabel("implied fixation distance (m)")
    fig.tight_layout()
    return fig


def plot_pair(left, right, *, title: str = "", window_px: int = 48, axes=None):
    """A stereo pair side by side, with the centre window outlined (Figures 6 and 7)."""
    from matplotlib.patches import Rectangle

    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(10, 5.3))
    else:
        fig = axes[0].figure
    for ax, image, name in zip(axes, (left, right), ("left", "right")):
        ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest")
        h, w = image.shape
        r0 = (h - window_px) / 2.0 - 0.5
        ax.add_patch(Rectangle((r0, r0), window_px, window_px, edgecolor="yellow", facecolor="none", lw=0.8))
        ax.set_title(f"{name} ({h} x {w})", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_range_agreement(record: FixationRecord, *, ax=None):
    """Focus ranges and vergence ranges along each axis, per attempt."""
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
    else:
        fig = ax.figure
    idx = np.array([a.index for a in record.attempts])
    for side, color, dx in (("left", "C0", -0.08), ("right", "C1", 0.08)):
        f = [getattr(a, f"focus_range_{side}") for a in record.attempts]
        v = [getattr(a, f"vergence_range_{side}") for a in record.attempts]
        ax.plot(idx + dx, f, "o", color=color, label=f"focus, {side}")
        ax.plot(idx + dx, v, "x", color=color, ms=9, label=f"vergence, {side}")
    ax.set_xticks(idx)
    ax.set_xlabel("attempt")
    ax.set_ylabel("range along optical axis (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig
