"""An interactive virtual head for JupyterLab: motor controls, live images, focus, fixation.

:class:`ExploreHead` builds an ipywidgets tree around the observer's
:class:`~vsrlib.world.render.HeadDevice`: sliders for pan, tilt, vergence (symmetric, as
the paper used it, or per camera), zoom, the two focus motors and the aperture, in
units for people (degrees, millimetres, motor steps, f-number) and converted to
radians and metres for :func:`vsrlib.common.head.command`; the live left and right images
(what :meth:`HeadDevice.grab` returns, with the 48 x 48 focus window outlined); the
focus criterion of that window in each camera (Section 6.3); a focus sweep of the
window against focus step; an autofocus (:func:`vsrlib.observer.cues.focus_search.search_focus`); and a
button that runs one exploratory fixation (:func:`vsrlib.observer.fixate.fixation.fixate`, Section 5
step 2) and one local surface (:func:`vsrlib.observer.estimate.stereo.estimate_local_surface`, step 3)
and shows the patch in 3-D.

**Live images, preview then full frame.** A full pair at a new pose takes over a second to
render (ray casting and defocus of two 512 x 512 frames), too slow for a slider that is
dragged. So while a slider moves, the explorer shows the device's low-resolution preview
(:meth:`HeadDevice.grab_preview`: 1/4 of the resolution by default, the same picture on a
coarser pixel grid, about 0.06 s for both cameras at a new pose) and, once the slider has been still
for ``refine_delay_s``, replaces it with the exact full frames; the label over each image
says which it is ("preview 1/4" or "full"). The focus criterion is computed on full frames
only. In a script or test, where no event loop runs, the full frames follow the preview at
once; in JupyterLab the kernel's event loop runs the refinement (and, while it renders, the
next slider message waits for it). ``benchmarks/bench_explore.py`` measures both latencies.

Every action is a method, so the whole tree can be driven without a browser (the
tests and the headless notebook do that): setting a slider's ``value`` commands the
motor exactly as dragging it does. The slider limits are the head's travel limits
(:mod:`vsrlib.common.head`), and ipywidgets clamps a value to its slider's range, so a
slider cannot command past a limit; a command refused for any other reason is shown
as one line in the messages area, not as a traceback.

This is observer code: it holds only the device (motors in, 8-bit images out) and
the observer's own focus calibration.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.2, 2.3, 5 and 6.
"""

from __future__ import annotations

import asyncio
import io
import math
from dataclasses import dataclass, field
from functools import partial

import cv2
import numpy as np

from vsrlib.common import head as headmod
from vsrlib.observer.cues.calibration import CalibrationError, LensCalibration
from vsrlib.observer.cues.focus_criteria import CRITERIA
from vsrlib.observer.cues.focus_peak import fit_peak
from vsrlib.observer.cues.focus_search import search_focus, sweep_criteria
from vsrlib.common.head import SIDES, HeadState, MotorLimitError
from vsrlib.common.optics import SENSOR_PX, centre_window, check_decimation
from vsrlib.figures.offscreen import render_png

__all__ = [
    "CONTROLS", "ControlSpec", "control_specs", "control_command", "controls_from_state", "FocusSweep",
    "focus_sweep", "image_png", "preview_png", "figure_png", "plot_focus_sweep", "plot_patch_3d",
    "plot_no_patch", "pyvista_patch_png",
    "ExploreHead",
]

FOCUS_WINDOW_PX = 48
"""Side of the centre window whose focus criterion is shown (px), as in Section 6.3."""


# ------------------------------------------------------------------- the controls
@dataclass(frozen=True)
class ControlSpec:
    """One motor control in units for people.

    Attributes
    ----------
    name : str
        The control (and, but for the unit, the :func:`vsrlib.common.head.command` keyword).
    description : str
        Slider label.
    minimum, maximum, step : float
        Slider range and step, in ``unit``: the head's travel limits and motor step.
    unit : str
        'deg', 'mm', 'steps' or 'f-number'.
    integer : bool
        An integer control (the focus motors).
    """

    name: str
    description: str
    minimum: float
    maximum: float
    step: float
    unit: str
    integer: bool = False


def control_specs() -> dict:
    """The motor controls, keyed by name, with limits and steps from :mod:`vsrlib.common.head`.

    Returns
    -------
    dict[str, ControlSpec]
        ``pan``, ``tilt`` (deg); ``vergence`` (symmetric), ``vergence_left``,
        ``vergence_right`` (deg, inward); ``zoom`` (mm); ``focus_left``,
        ``focus_right`` (steps); ``f_number``.
    """
    deg = math.degrees
    vergence = (0.0, deg(headmod.VERGENCE_LIMIT_RAD), deg(headmod.VERGENCE_STEP_RAD), "deg")
    specs = [
        ControlSpec("pan", "pan (deg)", -deg(headmod.PAN_LIMIT_RAD), deg(headmod.PAN_LIMIT_RAD),
                    deg(headmod.PAN_STEP_RAD), "deg"),
        ControlSpec("tilt", "tilt (deg)", -deg(headmod.TILT_LIMIT_RAD), deg(headmod.TILT_LIMIT_RAD),
                    deg(headmod.TILT_STEP_RAD), "deg"),
        ControlSpec("vergence", "vergence (deg)", *vergence),
        ControlSpec("vergence_left", "verge L (deg)", *vergence),
        ControlSpec("vergence_right", "verge R (deg)", *vergence),
        ControlSpec("zoom", "zoom (mm)", headmod.ZOOM_MIN_M * 1e3, headmod.ZOOM_MAX_M * 1e3,
                    headmod.ZOOM_STEP_M * 1e3, "mm"),
        ControlSpec("focus_left", "focus L (step)", 0, headmod.FOCUS_STEPS, 1, "steps", integer=True),
        ControlSpec("focus_right", "focus R (step)", 0, headmod.FOCUS_STEPS, 1, "steps", integer=True),
        ControlSpec("f_number", "aperture (f/)", headmod.F_NUMBER_MIN, headmod.F_NUMBER_MAX,
                    headmod.F_NUMBER_STEP, "f-number"),
    ]
    return {s.name: s for s in specs}


CONTROLS = tuple(control_specs())
"""Names of the motor controls, in display order."""


def control_command(name: str, value) -> dict:
    """The :func:`vsrlib.common.head.command` keywords (rad, m, steps) for one control's value.

    Parameters
    ----------
    name : str
        One of :data:`CONTROLS`.
    value : float
        In the control's unit for people (deg, mm, steps or f-number).

    Returns
    -------
    dict
        e.g. ``{'pan': 0.1745}`` for ``('pan', 10.0)``. The value is converted, not
        clipped: a value past a limit is refused by the head.

    Raises
    ------
    ValueError
        Unknown control.
    TypeError
        The value is not a number.
    """
    if name not in CONTROLS:
        raise ValueError(f"control must be one of {CONTROLS}, got {name!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"control {name} needs a number, got {type(value).__name__} {value!r}")
    unit = control_specs()[name].unit
    if unit == "deg":
        return {name: math.radians(float(value))}
    if unit == "mm":
        return {name: float(value) * 1e-3}
    if unit == "steps":
        return {name: int(round(float(value)))}
    return {name: float(value)}


def controls_from_state(state: HeadState) -> dict:
    """The control values (units for people) that show a head state.

    ``vergence`` (the symmetric control) shows the left camera's vergence.
    """
    if not isinstance(state, HeadState):
        raise TypeError(f"controls_from_state needs a HeadState, got {type(state).__name__}")
    return {
        "pan": math.degrees(state.pan), "tilt": math.degrees(state.tilt),
        "vergence": math.degrees(state.vergence_left),
        "vergence_left": math.degrees(state.vergence_left), "vergence_right": math.degrees(state.vergence_right),
        "zoom": state.zoom * 1e3, "focus_left": int(state.focus_left), "focus_right": int(state.focus_right),
        "f_number": state.f_number,
    }


# ------------------------------------------------------------------- focus sweeps
@dataclass
class FocusSweep:
    """The focus criterion of one window against focus step, in both cameras.

    Attributes
    ----------
    steps : (n,) int ndarray
        Focus steps sampled.
    values : dict[str, (n,) ndarray]
        Criterion value per side.
    criterion : str
    window : tuple
        (row, col, height, width).
    zoom_m : float, m
    f_number : float
    peak_step : dict[str, float]
        Sub-step peak per side (Lorentzian vertex through the largest sample and its
        neighbours; the largest sample itself when that fit fails).
    peak_depth_m : dict[str, float]
        In-focus distance of the peak through the observer's calibration (NaN when the
        calibration has no model at this zoom).
    frames : int
        Frames grabbed.
    """

    steps: np.ndarray
    values: dict
    criterion: str
    window: tuple
    zoom_m: float
    f_number: float
    peak_step: dict = field(default_factory=dict)
    peak_depth_m: dict = field(default_factory=dict)
    frames: int = 0

    @property
    def spacing(self) -> float:
        """Mean spacing of the sampled steps."""
        return float(np.mean(np.diff(self.steps))) if self.steps.size > 1 else math.nan


def _sweep_peak(steps: np.ndarray, values: np.ndarray) -> float:
    i = int(np.argmax(values))
    if 0 < i < steps.size - 1:
        fit = fit_peak(steps[i - 1:i + 2], values[i - 1:i + 2], model="lorentzian")
        if fit.ok and steps[i - 1] <= fit.step <= steps[i + 1]:
            return float(fit.step)
    return float(steps[i])


def focus_sweep(device, calibration: LensCalibration | None = None, *, steps=None, samples: int = 41,
                criterion: str = "tenengrad", window=None) -> FocusSweep:
    """Sweep both focus motors and record the criterion of a window (Section 2.3).

    Each camera grabs ``window`` at every step; the motors return to where they were.

    Parameters
    ----------
    device : HeadDevice
    calibration : LensCalibration, optional
        Turns each peak into a distance when it covers the current zoom.
    steps : (n,) sequence of int, optional
        Focus steps; default ``samples`` steps equally spaced over 0..FOCUS_STEPS.
    samples : int
        Number of steps when ``steps`` is not given (3..1001).
    criterion : str
        A name from :data:`vsrlib.observer.cues.focus_criteria.CRITERIA`.
    window : (row, col, height, width), optional
        Default: the centre 48 x 48 window.

    Returns
    -------
    FocusSweep

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 2.3 and 6.3 (the criterion of a 48 x 48
       centre window against focus setting).
    """
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {sorted(CRITERIA)}, got {criterion!r}")
    if steps is None:
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or not 3 <= samples <= 1001:
            raise ValueError(f"samples must be an integer 3..1001, got {samples!r}")
        steps = np.unique(np.round(np.linspace(0, headmod.FOCUS_STEPS, int(samples))).astype(np.int64))
    window = centre_window(FOCUS_WINDOW_PX) if window is None else window
    frames0 = device.frames_grabbed
    values = {side: sweep_criteria(device, side, steps, window=window, criteria=[criterion])[criterion]
              for side in SIDES}
    steps = np.asarray(steps, np.int64)
    state = device.state
    sweep = FocusSweep(steps, values, criterion, tuple(window), state.zoom, state.f_number,
                       frames=device.frames_grabbed - frames0)
    for side in SIDES:
        peak = _sweep_peak(steps, values[side])
        sweep.peak_step[side] = peak
        depth = math.nan
        if calibration is not None:
            try:
                depth = float(calibration.at(state.zoom).distance(peak))
            except (CalibrationError, ValueError):
                pass
        sweep.peak_depth_m[side] = depth
    return sweep


# ------------------------------------------------------------------ pictures
def image_png(image, *, window=None) -> bytes:
    """PNG bytes of an 8-bit grey image, with ``window`` (row, col, height, width) outlined."""
    image = np.asarray(image)
    if image.ndim != 2 or image.dtype != np.uint8:
        raise ValueError(f"image_png needs an 8-bit grey image (height, width), got {image.dtype} {image.shape}")
    out = image.copy()  # grey, one channel: a third of the bytes of a colour PNG
    if window is not None:
        r, c, h, w = window
        cv2.rectangle(out, (int(c) - 2, int(r) - 2), (int(c + w) + 1, int(r + h) + 1), 0, 1)
        cv2.rectangle(out, (int(c) - 1, int(r) - 1), (int(c + w), int(r + h)), 255, 1)
    ok, buf = cv2.imencode(".png", out)
    if not ok:  # pragma: no cover - OpenCV always encodes a valid array
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def preview_png(preview, *, window=None) -> bytes:
    """PNG bytes of a preview at its own size (8 bits), with a sensor ``window`` outlined.

    Parameters
    ----------
    preview : (512 // d, 512 // d) float array
        Grey levels, from :meth:`HeadDevice.grab_preview` (d one of
        :data:`vsrlib.common.optics.PREVIEW_DECIMATIONS`); rounded and clipped to 0..255.
    window : (row, col, height, width), optional
        In sensor pixels; outlined round the preview pixels it covers.
    """
    preview = np.asarray(preview, float)
    n = preview.shape[0] if preview.ndim == 2 and preview.shape[0] == preview.shape[1] else 0
    if n == 0 or SENSOR_PX % n:
        raise ValueError(f"preview_png needs a square preview whose side divides {SENSOR_PX}, "
                         f"got shape {preview.shape}")
    d = SENSOR_PX // n
    if window is not None:
        r, c, h, w = window
        r0, c0 = r // d, c // d
        window = (r0, c0, -(-(r + h) // d) - r0, -(-(c + w) // d) - c0)
    return image_png(np.clip(np.rint(preview), 0, 255).astype(np.uint8), window=window)


def figure_png(fig, *, dpi: int = 80) -> bytes:
    """PNG bytes of a matplotlib figure (no timestamp, so the bytes are reproducible)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight", metadata={"Software": None})
    return buf.getvalue()


def _new_axes(ax, figsize, **kw):
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    return fig, fig.add_subplot(**kw)


def plot_focus_sweep(sweep: FocusSweep, *, current_steps: dict | None = None, ax=None):
    """The criterion against focus step for both cameras, peaks marked (log scale)."""
    fig, ax = _new_axes(ax, (5.2, 2.8))
    for side, colour in zip(SIDES, ("tab:blue", "tab:red")):
        values = np.asarray(sweep.values[side], float)
        ax.semilogy(sweep.steps, np.maximum(values, 1e-12), ".-", color=colour, lw=1, ms=4, label=side)
        peak = sweep.peak_step.get(side, math.nan)
        if math.isfinite(peak):
            depth = sweep.peak_depth_m.get(side, math.nan)
            text = f"{side} peak {peak:.1f}" + (f" = {depth:.3f} m" if math.isfinite(depth) else "")
            ax.axvline(peak, color=colour, ls="--", lw=0.8, label=text)
        if current_steps and side in current_steps:
            ax.axvline(current_steps[side], color=colour, ls=":", lw=0.8)
    ax.set_xlabel("focus step")
    ax.set_ylabel(sweep.criterion)
    ax.set_title(f"{sweep.criterion} of the centre {sweep.window[2]} x {sweep.window[3]} window, "
                 f"{sweep.zoom_m * 1e3:.1f} mm f/{sweep.f_number:.2f}", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _patch_points(surface, max_points: int):
    P = np.asarray(surface.P_home, float).reshape(-1, 3)
    keep = np.asarray(surface.valid).reshape(-1) & np.all(np.isfinite(P), axis=1)
    P = P[keep]
    if len(P) > max_points:  # a fixed-seed subsample keeps the picture deterministic
        P = P[np.sort(np.random.default_rng(0).choice(len(P), max_points, replace=False))]
    return P


def plot_patch_3d(surface, *, fixation_point_home=None, max_points: int = 6000, axes=None):
    """A local surface patch in the home frame: a 3-D scatter and a top view.

    The 3-D axes show x (right), z (forward) and height -y (up), so that the view is
    upright; the top view plots x against z at equal scale (the patch's cross-section,
    as in the paper's Figure 8). Points are coloured by z; the fixation point is marked.

    Parameters
    ----------
    surface : LocalSurface
        From :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` (``P_home``, ``valid``).
    fixation_point_home : (3,) array_like, m, optional
    max_points : int
        At most this many points are drawn (a fixed-seed subsample).
    axes : (3-D axes, 2-D axes), optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    if axes is None:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(9.0, 4.2))
        axes = (fig.add_subplot(1, 2, 1, projection="3d"), fig.add_subplot(1, 2, 2))
    ax3, ax2 = axes
    fig = ax3.figure
    ax3.computed_zorder = False  # draw the fixation point over the patch, not sorted behind it
    P = _patch_points(surface, max_points)
    F = None if fixation_point_home is None else np.asarray(fixation_point_home, float)
    if len(P):
        ax3.scatter(P[:, 0], P[:, 2], -P[:, 1], c=P[:, 2], cmap="viridis", s=1.5, depthshade=False)
        sc = ax2.scatter(P[:, 0], P[:, 2], c=P[:, 2], cmap="viridis", s=1.0)
        fig.colorbar(sc, ax=ax2, shrink=0.8, label="z (m)")
        lo, hi = P.min(axis=0), P.max(axis=0)
        span = np.maximum(hi - lo, 1e-3)
        # not quite equal scale in 3-D: a thin patch would become a sliver
        ax3.set_box_aspect(tuple(np.maximum(span[[0, 2, 1]], 0.35 * span.max())))
    if F is not None:
        ax3.scatter([F[0]], [F[2]], [-F[1]], color="red", marker="*", s=120, label="fixation point",
                    depthshade=False, zorder=10)
        ax2.plot([F[0]], [F[2]], "r*", ms=12, label="fixation point")
        ax2.legend(fontsize=7)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("z (m)")
    ax3.set_zlabel("height -y (m)")
    ax3.view_init(elev=30, azim=-65)
    from matplotlib.ticker import MaxNLocator

    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(4))
    ax3.set_title(f"local surface, {len(P)} points shown", fontsize=9)
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("z (m), forward")
    ax2.grid(alpha=0.3)
    ax2.set_title(f"top view; valid {surface.valid_fraction:.1%} of the image", fontsize=9)
    return fig


def plot_no_patch(reason: str):
    """A figure saying that there is no local surface, and why (a failed or skipped fixation)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 1.6))
    ax = fig.add_subplot()
    ax.axis("off")
    ax.text(0.5, 0.5, f"no local surface:\n{reason}", ha="center", va="center", wrap=True, fontsize=10)
    return fig


def pyvista_patch_png(surface, *, fixation_point_home=None, max_points: int = 40000,
                      window_size=(480, 360)) -> tuple[bytes | None, str]:
    """An off-screen pyvista rendering of a patch, as PNG bytes, if pyvista can render here.

    Drawn in a child process (:func:`vsrlib.figures.offscreen.render_png`): a broken
    OpenGL stack that crashes or hangs VTK must not take the notebook's kernel down.

    Returns
    -------
    png : bytes or None
        None when pyvista is missing or cannot render (no OpenGL stack); the
        notebook then shows the matplotlib scatter alone.
    note : str
        What happened, for people.
    """
    P = _patch_points(surface, max_points)
    if not len(P):
        return None, "pyvista: no valid points to draw"
    shown = np.column_stack([P[:, 0], P[:, 2], -P[:, 1]])   # x, z, up: upright, like the scatter
    marker = None
    if fixation_point_home is not None:
        F = np.asarray(fixation_point_home, float)
        marker = (F[0], F[2], -F[1])
    # from in front of the patch, above and to the left, so that its curvature shows
    png, note = render_png(shown, P[:, 2], scalar_title="z (m)", marker=marker, view_vector=(-0.5, -1.0, 0.8),
                           view_up=(0.0, 0.0, 1.0), cmap="viridis", point_size=2.0, window_size=window_size)
    return png, (f"{note}: {len(P)} points" if png is not None else note)


# ----------------------------------------------------------------- the explorer
def _check_device(device, preview: bool = True):
    needed = ("move", "grab", "grab_pair", "set_state", "state", "frames_grabbed")
    needed += ("grab_preview",) if preview else ()
    missing = [name for name in needed if not hasattr(device, name)]
    if missing:
        raise TypeError(f"ExploreHead needs the observer's HeadDevice (e.g. VirtualHead(...).device), got "
                        f"{type(device).__name__} without {', '.join(missing)}")
    return device


def _check_explorer_options(calibration, criterion, sweep_samples, stereo_mode, preview_decimation,
                            refine_delay_s) -> None:
    from vsrlib.observer.estimate.stereo import MODES

    if preview_decimation is not None:
        check_decimation(preview_decimation)
    if isinstance(refine_delay_s, bool) or not isinstance(refine_delay_s, (int, float)) \
            or not 0 <= refine_delay_s <= 10:
        raise ValueError(f"refine_delay_s must be a number of seconds in 0..10, got {refine_delay_s!r}")

    if not isinstance(calibration, LensCalibration):
        raise TypeError(f"calibration must be a vsrlib.observer.cues.calibration.LensCalibration, "
                        f"got {type(calibration).__name__}")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {sorted(CRITERIA)}, got {criterion!r}")
    if isinstance(sweep_samples, bool) or not isinstance(sweep_samples, int) or not 3 <= sweep_samples <= 1001:
        raise ValueError(f"sweep_samples must be an integer 3..1001, got {sweep_samples!r}")
    if stereo_mode not in MODES:
        raise ValueError(f"stereo_mode must be one of {MODES}, got {stereo_mode!r}")


class ExploreHead:
    """The interactive head: a widget tree of controls, live images, focus and fixation.

    Parameters
    ----------
    device : HeadDevice
        The observer's head (``VirtualHead(...).device``), not the world.
    calibration : LensCalibration
        The observer's focus calibration (for autofocus, sweep depths and fixation).
    criterion : str
        Focus criterion shown for the centre window (a name of
        :data:`vsrlib.observer.cues.focus_criteria.CRITERIA`).
    sweep_samples : int
        Default number of steps of a focus sweep.
    stereo_mode : str
        Seeding of :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` (default "paper").
    use_pyvista : bool
        Also render the patch with pyvista off screen when it can.
    live : bool
        Grab a new pair after every control change.
    preview_decimation : int or None
        While a slider moves, show the device's preview at this decimation (one of
        :data:`vsrlib.common.optics.PREVIEW_DECIMATIONS`; default 4, a 128 x 128 picture),
        then the full frames. None: no preview, a full pair when the slider is released
        (the sliders then report only on release).
    refine_delay_s : float
        Seconds a slider must stay still before the full frames replace the preview
        (0..10; default 0.25). Without a running event loop (scripts, tests) they
        replace it at once.

    Attributes
    ----------
    widget : ipywidgets.VBox
        The root of the tree; ``display(explorer)`` shows it.
    controls : dict[str, ipywidgets widget]
        The motor sliders by name (:data:`CONTROLS`); set ``.value`` to command.
    images : dict[str, ipywidgets.Image]
        The live left and right images (PNG: 512 x 512, or a preview's 128 x 128, which
        the page draws at the same size).
    image_labels : dict[str, ipywidgets.HTML]
        The label over each image: the side and what is shown ("preview 1/4" or "full").
    shown : str
        What the images show now: "full" or "preview 1/d".
    last_preview : (left, right) float arrays or None
        The last previews (grey levels, (512 // d, 512 // d)).
    messages : ipywidgets.Output
        Refused commands and failed actions, one line each.
    last_pair : (left, right) uint8 arrays or None
    last_criteria : dict[str, float]
        Criterion of the centre window of the last pair, per side.
    last_sweep : FocusSweep or None
    last_record : FixationRecord or None
    last_surface : LocalSurface or None
    last_summary : dict
        Fixation point, attempts, occlusions, frames and patch valid fraction.
    sweep_figure, patch_figure : matplotlib Figure or None
    errors : list of str
        Every message shown, for scripts and tests.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 5 and 6 (the head, the focus window,
       exploratory fixation and the local surface).
    """

    def __init__(self, device, calibration: LensCalibration, *, criterion: str = "tenengrad",
                 sweep_samples: int = 41, stereo_mode: str = "paper", use_pyvista: bool = True,
                 live: bool = True, preview_decimation: int | None = 4, refine_delay_s: float = 0.25):
        import ipywidgets as widgets

        self.device = _check_device(device, preview=preview_decimation is not None)
        _check_explorer_options(calibration, criterion, sweep_samples, stereo_mode, preview_decimation,
                                refine_delay_s)
        self.preview_decimation = None if preview_decimation is None else int(preview_decimation)
        self.refine_delay_s = float(refine_delay_s)
        self._refine_handle = None
        self.shown = ""
        self.last_preview = None
        self.calibration = calibration
        self.stereo_mode = stereo_mode
        self.use_pyvista = bool(use_pyvista)
        self.window = centre_window(FOCUS_WINDOW_PX)
        self.initial_state = device.state
        self.last_pair = None
        self.last_criteria: dict = {}
        self.last_sweep: FocusSweep | None = None
        self.last_record = None
        self.last_surface = None
        self.last_summary: dict = {}
        self.sweep_figure = None
        self.patch_figure = None
        self.pyvista_note = ""
        self.errors: list = []
        self._syncing = False
        slider_layout = widgets.Layout(width="340px")
        style = {"description_width": "95px"}
        self._build_motor_controls(widgets, slider_layout, style, live)
        self._build_focus_widgets(widgets, slider_layout, style, criterion, sweep_samples)
        self._build_fixation_widgets(widgets)
        self.widget = self._layout(widgets)
        self.refresh()

    # ------------------------------------------------------------ the widget tree
    def _build_motor_controls(self, widgets, slider_layout, style, live: bool) -> None:
        """One slider per motor (:func:`control_specs`), the per-camera vergence switch and 'live images'."""
        self.controls = {}
        for name, spec in control_specs().items():
            cls = widgets.IntSlider if spec.integer else widgets.FloatSlider
            kw = {} if spec.integer else {"readout_format": ".3f" if spec.unit == "deg" and spec.step < 0.01
                                          else ".2f"}
            # with a preview, a drag reports as it goes (the preview answers); without, on release
            self.controls[name] = cls(min=spec.minimum, max=spec.maximum, step=spec.step,
                                      description=spec.description,
                                      continuous_update=self.preview_decimation is not None,
                                      layout=slider_layout, style=style, **kw)
        self.independent_vergence = widgets.Checkbox(description="vergence per camera", indent=False)
        self.live = widgets.Checkbox(value=bool(live), description="live images", indent=False)
        self.sync_controls()
        for name, slider in self.controls.items():
            slider.observe(partial(self._on_control_change, name), names="value")
        self.independent_vergence.observe(self._on_independent_change, names="value")

    def _build_focus_widgets(self, widgets, slider_layout, style, criterion: str, sweep_samples: int) -> None:
        """The live pair, the focus criterion of the centre window, the sweep and the autofocus."""
        self.images = {side: widgets.Image(format="png", width=300, height=300) for side in SIDES}
        self.image_labels = {side: widgets.HTML(f"<b>{side}</b>") for side in SIDES}
        self.criterion = widgets.Dropdown(options=sorted(CRITERIA), value=criterion, description="criterion",
                                          style={"description_width": "70px"}, layout=widgets.Layout(width="260px"))
        self.criterion.observe(lambda change: self._show_criteria(), names="value")
        self.criteria_html = widgets.HTML()
        self.status_html = widgets.HTML()
        self.sweep_range = widgets.IntRangeSlider(value=(0, headmod.FOCUS_STEPS), min=0, max=headmod.FOCUS_STEPS,
                                                  step=1, description="sweep steps", continuous_update=False,
                                                  layout=slider_layout, style=style)
        self.sweep_samples = widgets.BoundedIntText(value=sweep_samples, min=3, max=1001, description="samples",
                                                    layout=widgets.Layout(width="160px"),
                                                    style={"description_width": "60px"})
        self.sweep_button = widgets.Button(description="focus sweep", icon="line-chart")
        self.autofocus_button = widgets.Button(description="autofocus centre", icon="crosshairs")
        self.sweep_image = widgets.Image(format="png")
        self.sweep_html = widgets.HTML()
        self.sweep_button.on_click(self.on_sweep_clicked)
        self.autofocus_button.on_click(self.on_autofocus_clicked)

    def _build_fixation_widgets(self, widgets) -> None:
        """Fixation and the local surface, reset, grab, and the message area."""
        self.fixate_button = widgets.Button(description="fixate + local surface", button_style="primary",
                                            icon="eye", layout=widgets.Layout(width="210px"))
        self.reset_button = widgets.Button(description="reset head", icon="undo")
        self.refresh_button = widgets.Button(description="grab pair", icon="camera")
        self.fixate_button.on_click(self.on_fixate_clicked)
        self.reset_button.on_click(self.on_reset_clicked)
        self.refresh_button.on_click(lambda button: self.refresh())
        self.patch_image = widgets.Image(format="png")
        self.pyvista_image = widgets.Image(format="png")
        self.summary_html = widgets.HTML()
        self.messages = widgets.Output(layout=widgets.Layout(border="1px solid #ddd", min_height="24px"))

    def _layout(self, widgets):
        """The whole explorer as one VBox: motors beside the pair, then focus, then fixation."""
        c = self.controls
        motor_box = widgets.VBox([c["pan"], c["tilt"], c["vergence"], self.independent_vergence,
                                  c["vergence_left"], c["vergence_right"], c["zoom"], c["focus_left"],
                                  c["focus_right"], c["f_number"], self.live])
        image_box = widgets.VBox([
            widgets.HBox([widgets.VBox([self.image_labels[side], self.images[side]]) for side in SIDES]),
            widgets.HBox([self.criterion, self.criteria_html]), self.status_html])
        return widgets.VBox([
            widgets.HTML("<h3>Virtual stereo head</h3>"),
            widgets.HBox([motor_box, image_box]),
            widgets.HBox([self.sweep_range, self.sweep_samples, self.sweep_button, self.autofocus_button]),
            widgets.HBox([self.sweep_image, self.sweep_html]),
            widgets.HBox([self.fixate_button, self.reset_button, self.refresh_button]),
            widgets.HBox([self.patch_image, self.pyvista_image]),
            self.summary_html,
            widgets.HTML("<b>messages</b>"), self.messages,
        ])

    # ------------------------------------------------------------ display
    def _repr_mimebundle_(self, **kwargs):
        return self.widget._repr_mimebundle_(**kwargs)

    @property
    def widget_count(self) -> int:
        """Number of widgets in the tree (the root and every descendant)."""
        def count(w):
            return 1 + sum(count(child) for child in getattr(w, "children", ()))
        return count(self.widget)

    # ------------------------------------------------------------ messages
    def _say(self, text: str) -> None:
        self.errors.append(text)
        self.messages.outputs = self.messages.outputs + ({"output_type": "stream", "name": "stdout",
                                                          "text": text + "\n"},)

    def clear_messages(self) -> None:
        """Empty the messages area."""
        self.messages.outputs = ()

    # ------------------------------------------------------------ motors
    def command(self, **commands) -> HeadState | None:
        """Command the head (keywords of :func:`vsrlib.common.head.command`: rad, m, steps).

        Returns the new state, or None when the head refused the command (past a
        travel limit, or malformed); the refusal is shown in :attr:`messages` and
        nothing moves.
        """
        try:
            return self.device.move(**commands)
        except (MotorLimitError, ValueError, TypeError) as e:
            self._say(f"command refused: {e}")
            return None

    def sync_controls(self) -> None:
        """Show the device's motor positions on the sliders, without commanding anything."""
        values = controls_from_state(self.device.state)
        independent = self.device.state.vergence_left_steps != self.device.state.vergence_right_steps
        self._syncing = True
        try:
            for name, value in values.items():
                self.controls[name].value = value
            if independent:
                self.independent_vergence.value = True
            self._set_vergence_mode(self.independent_vergence.value)
        finally:
            self._syncing = False

    def _set_vergence_mode(self, independent: bool) -> None:
        self.controls["vergence"].disabled = independent
        self.controls["vergence_left"].disabled = not independent
        self.controls["vergence_right"].disabled = not independent

    def _on_control_change(self, name, change) -> None:
        if self._syncing:
            return
        if self.command(**control_command(name, change["new"])) is None:
            self.sync_controls()  # put the slider back where the motor is
            return
        if name == "vergence":  # the per-camera sliders follow the symmetric one
            self.sync_controls()
        self._after_move()

    def _on_independent_change(self, change) -> None:
        if self._syncing:
            return
        self._set_vergence_mode(change["new"])
        if not change["new"]:  # back to symmetric: both cameras take the symmetric value
            if self.command(**control_command("vergence", self.controls["vergence"].value)) is not None:
                self.sync_controls()
                self._after_move()

    def _after_move(self) -> None:
        if not self.live.value:
            self._show_status()
        elif self.preview_decimation is None:
            self.refresh()
        else:
            self.preview()
            self._schedule_refine()

    def _schedule_refine(self) -> None:
        """Full frames once the sliders have been still for ``refine_delay_s`` (at once
        without a running event loop); a later move postpones them."""
        self._cancel_refine()
        try:
            loop = asyncio.get_running_loop()
        except RuntimeError:
            loop = None
        if loop is None or self.refine_delay_s == 0:
            self.refresh()
        else:
            self._refine_handle = loop.call_later(self.refine_delay_s, self._refine)

    def _cancel_refine(self) -> None:
        if self._refine_handle is not None:
            self._refine_handle.cancel()
            self._refine_handle = None

    def _refine(self) -> None:
        self._refine_handle = None
        self._guarded("full frame", self.refresh)

    def reset(self) -> HeadState:
        """Drive the head back to the state it had when the explorer was built."""
        self.device.set_state(self.initial_state)
        self.sync_controls()
        self.refresh()
        return self.device.state

    def on_reset_clicked(self, button) -> None:
        self.reset()

    # ------------------------------------------------------------ images
    def refresh(self):
        """Grab a full left and right frame, show them and the centre window's criterion.

        Returns
        -------
        (left, right) : (512, 512) uint8 arrays
        """
        self._cancel_refine()   # these are the full frames a pending refinement would grab
        left, right = self.device.grab_pair()
        self.last_pair = (left, right)
        self._show_images([image_png(image, window=self.window) for image in (left, right)], "full")
        self._show_criteria()
        self._show_status()
        return left, right

    def preview(self):
        """Grab and show both cameras' previews (:meth:`HeadDevice.grab_preview`), for people.

        The device counts no frame for them and the noise of later grabs is unchanged; the
        centre window's criterion waits for the full frames (:meth:`refresh`).

        Returns
        -------
        (left, right) : (512 // d, 512 // d) float arrays, grey levels
        """
        d = self.preview_decimation or 4
        pair = tuple(self.device.grab_preview(side, decimation=d) for side in SIDES)
        self.last_preview = pair
        self._show_images([preview_png(p, window=self.window) for p in pair], f"preview 1/{d}")
        r, c, h, w = self.window
        self.criteria_html.value = f"centre {h} x {w}: <i>waiting for the full frames</i>"
        self._show_status()
        return pair

    def _show_images(self, pngs, shown: str) -> None:
        """Show the (left, right) PNGs, labelled with what they are ("full", "preview 1/d")."""
        self.shown = shown
        for side, png in zip(SIDES, pngs):
            self.image_labels[side].value = f"<b>{side}</b> <small>{shown}</small>"
            self.images[side].value = png

    def _show_criteria(self) -> None:
        if self.last_pair is None:
            return
        r, c, h, w = self.window
        fn = CRITERIA[self.criterion.value]
        self.last_criteria = {side: float(fn(image[r:r + h, c:c + w])) for side, image in zip(SIDES, self.last_pair)}
        self.criteria_html.value = (f"centre {h} x {w}: left <b>{self.last_criteria['left']:.4g}</b>, "
                                    f"right <b>{self.last_criteria['right']:.4g}</b>")

    def _show_status(self) -> None:
        s = self.device.state
        self.status_html.value = (
            f"<small>pan {math.degrees(s.pan):.3f} deg, tilt {math.degrees(s.tilt):.3f} deg, vergence "
            f"L {math.degrees(s.vergence_left):.2f} / R {math.degrees(s.vergence_right):.2f} deg, zoom "
            f"{s.zoom * 1e3:.2f} mm, f/{s.f_number:.2f}, focus L {s.focus_left} / R {s.focus_right}; "
            f"frames grabbed {self.device.frames_grabbed}</small>")

    # ------------------------------------------------------------ focus
    def focus_sweep(self) -> FocusSweep:
        """Sweep both focus motors over the sweep range; plot the criterion against step."""
        lo, hi = self.sweep_range.value
        steps = np.unique(np.round(np.linspace(lo, hi, int(self.sweep_samples.value))).astype(np.int64))
        current = {side: self.device.state.focus(side) for side in SIDES}
        sweep = focus_sweep(self.device, self.calibration, steps=steps, criterion=self.criterion.value,
                            window=self.window)
        self.last_sweep = sweep
        self.sweep_figure = plot_focus_sweep(sweep, current_steps=current)
        self.sweep_image.value = figure_png(self.sweep_figure)
        rows = []
        for side in SIDES:
            depth = sweep.peak_depth_m[side]
            rows.append(f"{side}: peak at step {sweep.peak_step[side]:.1f}"
                        + (f", in focus at {depth:.3f} m" if math.isfinite(depth) else
                           " (no calibration at this zoom)"))
        self.sweep_html.value = "<br>".join(rows) + f"<br><small>{sweep.frames} windows grabbed</small>"
        self._show_status()
        return sweep

    def on_sweep_clicked(self, button) -> None:
        self._guarded("focus sweep", self.focus_sweep)

    def autofocus(self) -> dict:
        """Coarse-to-fine focus search of the centre window in both cameras (Section 6.3).

        Returns
        -------
        dict[str, FocusResult]
            The focus motors are left at each camera's best step (see
            :func:`vsrlib.observer.cues.focus_search.search_focus`).
        """
        out = {side: search_focus(self.device, side, self.calibration, window=self.window) for side in SIDES}
        self.sync_controls()
        rows = [f"{side}: " + (f"step {r.step:.1f}, depth {r.depth_m:.3f} m, {r.frames} frames" if r.found
                               else f"no focus peak ({r.frames} frames)") for side, r in out.items()]
        self.sweep_html.value = "autofocus<br>" + "<br>".join(rows)
        self.refresh()
        return out

    def on_autofocus_clicked(self, button) -> None:
        self._guarded("autofocus", self.autofocus)

    # ------------------------------------------------------------ fixation
    def fixate(self):
        """One exploratory fixation from the current pose, then one local surface.

        Runs :func:`vsrlib.observer.fixate.fixation.fixate` (first target: the left image centre,
        located by focus) and, when it succeeds,
        :func:`vsrlib.observer.estimate.stereo.estimate_local_surface` about the fixation point; shows
        the patch in 3-D and a summary.

        Returns
        -------
        record : FixationRecord or None
            None when fixation refused to start (shown in :attr:`messages`).
        surface : LocalSurface or None
            None when fixation failed or the surface could not be estimated.
        """
        from vsrlib.observer.fixate.fixation import fixate
        from vsrlib.observer.estimate.stereo import estimate_local_surface

        self.last_record = self.last_surface = None
        self.last_summary = {}
        try:
            record = fixate(self.device, "left_centre", self.calibration)
        except (ValueError, TypeError) as e:  # MotorLimitError is a ValueError
            self._say(f"fixation refused: {e}")
            self.sync_controls()
            return None, None
        self.last_record = record
        surface = None
        if record.success:
            try:
                surface = estimate_local_surface(self.device, self.calibration,
                                                 fixation_point_home=record.fixation_point_home,
                                                 mode=self.stereo_mode)
            except (ValueError, TypeError) as e:
                self._say(f"local surface failed: {e}")
        else:
            self._say(f"fixation failed: {record.reason}")
        self.last_surface = surface
        self.last_summary = self.summary()
        self.sync_controls()
        self.refresh()
        self._show_patch()
        return record, surface

    def on_fixate_clicked(self, button) -> None:
        """The fixate button (also called headless: ``explorer.on_fixate_clicked(None)``)."""
        buttons = (self.fixate_button, self.sweep_button, self.autofocus_button, self.reset_button)
        for b in buttons:
            b.disabled = True
        try:
            self._guarded("fixation", self.fixate)
        finally:
            for b in buttons:
                b.disabled = False

    def summary(self) -> dict:
        """The last fixation and patch in numbers (observer values only).

        Keys: ``fixation_success``, ``reason``, ``fixation_point_home`` (m, list or
        None), ``fixation_distance_m``, ``attempts``, ``occlusions``, ``ncc_best``,
        ``fixation_frames``, ``patch_frames``, ``frames`` (their sum),
        ``patch_valid_fraction`` (NaN without a patch).
        """
        record, surface = self.last_record, self.last_surface
        if record is None:
            return {}
        F = record.fixation_point_home
        fixation_frames = int(record.frames)
        patch_frames = int(surface.frames) if surface is not None else 0
        return {
            "fixation_success": bool(record.success), "reason": record.reason,
            "fixation_point_home": None if F is None else [float(x) for x in F],
            "fixation_distance_m": record.fixation_distance,
            "attempts": len(record.attempts), "occlusions": len(record.occlusions),
            "ncc_best": record.ncc.best_score if record.ncc else math.nan,
            "fixation_frames": fixation_frames, "patch_frames": patch_frames,
            "frames": fixation_frames + patch_frames,
            "patch_valid_fraction": surface.valid_fraction if surface is not None else math.nan,
        }

    def _show_patch(self) -> None:
        s = self.last_summary
        if not s:
            self.summary_html.value = ""
            return
        F = s["fixation_point_home"]
        point = "none" if F is None else "(" + ", ".join(f"{x:.3f}" for x in F) + f") m, {s['fixation_distance_m']:.3f} m away"
        self.summary_html.value = (
            f"<b>{s['reason']}</b><br>fixation point (home): {point}<br>attempts {s['attempts']}, "
            f"occlusions {s['occlusions']}, NCC {s['ncc_best']:.3f}<br>frames: fixation {s['fixation_frames']}, "
            f"patch {s['patch_frames']}, total {s['frames']}<br>patch valid fraction "
            f"{s['patch_valid_fraction']:.3f}")
        surface = self.last_surface
        if surface is None:
            self.patch_image.value = b""
            self.pyvista_image.value = b""
            return
        self.patch_figure = plot_patch_3d(surface, fixation_point_home=self.last_record.fixation_point_home)
        self.patch_image.value = figure_png(self.patch_figure)
        png = None
        if self.use_pyvista:
            png, self.pyvista_note = pyvista_patch_png(surface, fixation_point_home=self.last_record.fixation_point_home)
        self.pyvista_image.value = png or b""
        if self.pyvista_note:
            self.summary_html.value += f"<br><small>{self.pyvista_note}</small>"

    def _guarded(self, what: str, action):
        """Run a button's action; an error becomes one line in the messages area."""
        try:
            return action()
        except Exception as e:  # a button must never leave a traceback in the page
            self._say(f"{what} failed: {type(e).__name__}: {e}")
            self.sync_controls()
            return None
