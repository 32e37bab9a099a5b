"""Figures of the focus notebook (02): criterion curves, the search trace, the calibration
fit, depth error against distance and frames per estimate.

Every figure is drawn from numbers the notebook measured (sweeps, :class:`FocusResult`,
:class:`LensCalibration`, rows of :func:`vsrlib.evaluate.focus.focus_search_errors`).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 2.3, 6.1 and 6.3.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_criterion_curves", "plot_search_trace", "plot_calibration", "plot_calibration_out_of_sample",
           "plot_depth_errors", "plot_frames_per_estimate"]

_CRITERION_STYLE = {
    "tenengrad": dict(color="k", lw=2.0), "fft_high_frequency": dict(color="tab:purple"),
    "variance": dict(color="tab:blue"), "signal_power": dict(color="tab:cyan"),
    "threshold_count": dict(color="tab:olive"), "squared_gradient_1d": dict(color="tab:orange"),
    "laplacian_energy": dict(color="tab:red"),
}


def _style(name):
    return _CRITERION_STYLE.get(name, {})


def plot_criterion_curves(curves: dict, *, title: str = "Focus criteria against focus step (105 mm)"):
    """Normalised criterion curves, one panel per scene point.

    Parameters
    ----------
    curves : dict
        label -> {"steps": (n,) int, "values": {criterion: (n,)}, "true_step": float,
        "depth_m": float}.

    Returns
    -------
    matplotlib.figure.Figure
    """
    n = len(curves)
    fig, axes = plt.subplots(2, n, figsize=(6.0 * n, 7.0), squeeze=False)
    for j, (label, c) in enumerate(curves.items()):
        steps = np.asarray(c["steps"])
        for row, zoom_in in enumerate((False, True)):
            ax = axes[row, j]
            for name, v in c["values"].items():
                v = np.asarray(v, float)
                lo, hi = v.min(), v.max()
                ax.plot(steps, (v - lo) / (hi - lo) if hi > lo else v * 0, label=name, **_style(name))
            ax.axvline(c["true_step"], color="0.5", ls="--", lw=1)
            if zoom_in:
                ax.set_xlim(c["true_step"] - 40, c["true_step"] + 40)
                ax.set_xlabel("focus step")
            else:
                ax.set_title(f"{label}: true depth {c['depth_m']:.3f} m, true best step {c['true_step']:.1f}")
            ax.set_ylabel("criterion (min-max normalised)")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_search_trace(results: dict, *, title: str = "Coarse-to-fine focus search (Section 6.3)"):
    """Which steps each level sampled, and the criterion samples, for one or more searches.

    Parameters
    ----------
    results : dict
        label -> (FocusResult, true_step).
    """
    n = len(results)
    fig, axes = plt.subplots(2, n, figsize=(6.0 * n, 6.5), squeeze=False)
    for j, (label, (res, true_step)) in enumerate(results.items()):
        ax, bx = axes[0, j], axes[1, j]
        values = dict()
        k = 0
        for level, (steps, fn) in enumerate(zip(res.levels, res.f_numbers)):
            vals = [res.samples[k + i][1] for i in range(len(steps))]
            k += len(steps)
            ax.scatter(steps, [level] * len(steps), s=40, label=f"level {level}: f/{fn:.1f}, {len(steps)} frames")
            values.setdefault(round(fn, 2), []).extend(zip(steps, vals))
        ax.axvline(true_step, color="0.5", ls="--", lw=1, label=f"true best step {true_step:.2f}")
        if res.found:
            ax.axvline(res.step, color="k", lw=1, label=f"found {res.step:.2f} ({res.depth_m:.4f} m)")
        ax.set_xlim(-20, 1020)
        ax.set_yticks(range(len(res.levels)))
        ax.set_ylabel("level")
        ax.invert_yaxis()
        ax.set_title(f"{label}: {res.frames} frames, {res.criterion}")
        ax.legend(fontsize=7, loc="lower right")
        for fn, pts in values.items():
            pts = sorted(pts)
            s, v = np.array(pts).T
            bx.plot(s, v / v.max(), "o-", label=f"f/{fn:.2f}")
        bx.axvline(true_step, color="0.5", ls="--", lw=1)
        lo = min(min(lv) for lv in res.levels[1:]) if len(res.levels) > 1 else 0
        hi = max(max(lv) for lv in res.levels[1:]) if len(res.levels) > 1 else 1000
        bx.set_xlim(lo - 15, hi + 15)
        bx.set_xlabel("focus step (finer levels)")
        bx.set_ylabel("criterion / max at that aperture")
        bx.legend(fontsize=8)
        bx.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_calibration(calibration, errors: dict | None = None):
    """The lens-law fit (Section 6.1): measured best steps at known distances, the fitted
    model, and the residuals in steps and in relative depth, one column per zoom.

    Parameters
    ----------
    calibration : LensCalibration
    errors : dict, optional
        :func:`vsrlib.evaluate.focus.calibration_errors` output, to show the model's error
        against the hidden motor too.
    """
    zooms = calibration.zooms_m
    fig, axes = plt.subplots(3, len(zooms), figsize=(5.5 * len(zooms), 9.0), squeeze=False)
    for j, zoom in enumerate(zooms):
        cal = calibration.at(zoom)
        d = np.asarray(cal.distances_m)
        n = np.asarray(cal.steps)
        grid = np.linspace(d.min() * 0.9, d.max() * 1.1, 200)
        ax = axes[0, j]
        ax.plot(grid, cal.step_for(grid), "k-", lw=1, label="fitted lens-law model")
        ax.plot(d, n, "o", color="tab:red", label="measured best sub-step")
        ax.set_xlabel("target distance (m)")
        ax.set_ylabel("focus step")
        ax.set_title(f"{zoom * 1e3:.1f} mm, f/{cal.f_number:.1f}: offset {cal.offset_m * 1e3:.4f} mm, "
                     f"gain {cal.gain_m_per_step * 1e6:.4f} um/step", fontsize=9)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        bx = axes[1, j]
        bx.bar(d, cal.residual_steps, width=0.06, color="tab:red")
        bx.axhline(0, color="k", lw=0.8)
        bx.set_ylabel("fit residual (steps)")
        bx.set_xlabel("target distance (m)")
        bx.grid(alpha=0.3)
        cx = axes[2, j]
        cx.plot(d, cal.relative_residual * 100, "o-", color="tab:red", label="measured step vs model")
        if errors is not None and round(zoom * 1e3, 2) in errors:
            e = errors[round(zoom * 1e3, 2)]
            cx.plot(e["distances_m"], np.asarray(e["rel_depth_error"]) * 100, "s--", color="k",
                    label="model vs hidden motor")
        cx.axhline(0, color="k", lw=0.8)
        cx.set_ylabel("relative depth error (%)")
        cx.set_xlabel("target distance (m)")
        cx.legend(fontsize=8)
        cx.grid(alpha=0.3)
    fig.suptitle("Focus calibration: least-squares lens-law fit (Section 6.1)")
    fig.tight_layout()
    return fig


def plot_calibration_out_of_sample(series: dict, *, fitted_distances_m=(),
                                   title: str = "The fitted lens law at the distances it was fitted on and between them"):
    """Relative depth error of fitted lens laws against the hidden motor, in and out of sample.

    Parameters
    ----------
    series : dict of str -> (distances_m, rel_depth_error)
        Per label (e.g. "this lens, held out", "bowed lens, fitted distances"), the
        distances (m) and signed relative depth errors (fractions) of the model at the
        true best step (:func:`vsrlib.evaluate.focus.calibration_errors`). Labels
        containing "held out" are drawn with open markers.
    fitted_distances_m : sequence of float
        The calibration distances, marked as vertical lines.
    title : str

    Returns
    -------
    matplotlib.figure.Figure
        One axes: error (%) against distance (m).
    """
    if not isinstance(series, dict) or not series:
        raise ValueError("series must be a non-empty dict of label -> (distances_m, rel_depth_error)")
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for d in fitted_distances_m:
        ax.axvline(float(d), color="0.85", lw=1, zorder=0)
    for k, (label, (distances, errors)) in enumerate(series.items()):
        d = np.asarray(distances, float)
        e = 100 * np.asarray(errors, float)
        order = np.argsort(d)
        held_out = "held out" in label
        ax.plot(d[order], e[order], "o" + ("--" if held_out else "-"), color=f"C{k // 2}",
                mfc="none" if held_out else f"C{k // 2}", label=label)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("target distance (m); grey lines: the calibration distances")
    ax.set_ylabel("model depth error at the true best step (%)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_depth_errors(rows, *, reference: tuple | None = (0.025, "Krotkov 1987: 2.5 % at 1-3 m")):
    """|relative depth error| against true distance, per criterion; one panel per
    (zoom, f-number, noise). Not-found searches are drawn as crosses at the top.

    Parameters
    ----------
    rows : list of dict
        From :func:`vsrlib.evaluate.focus.focus_search_errors`.
    reference : (float, str) or None
        A reference error level drawn as a line.
    """
    keys = sorted({(r["zoom_mm"], r["f_number"], r["noise_sigma"]) for r in rows}, key=lambda k: (-k[0], k[1], k[2]))
    ncols = min(2, len(keys))
    nrows = -(-len(keys) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(6.0 * ncols, 4.2 * nrows), squeeze=False, sharey=True)
    floor, top = 1e-6, 0.3
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    for ax, key in zip(axes.ravel(), keys):
        sub = [r for r in rows if (r["zoom_mm"], r["f_number"], r["noise_sigma"]) == key]
        for crit in sorted({r["criterion"] for r in sub}):
            rs = sorted((r for r in sub if r["criterion"] == crit), key=lambda r: r["distance_m"])
            d = np.array([r["distance_m"] for r in rs])
            e = np.array([abs(r["rel_error"]) if r["found"] else np.nan for r in rs])
            ax.plot(d, np.clip(e, floor, top), "o-", ms=3, label=crit, **_style(crit))
            miss = ~np.isfinite(e)
            if miss.any():
                ax.plot(d[miss], np.full(miss.sum(), top), "x", color=_style(crit).get("color", "0.3"))
        if reference is not None:
            ax.axhline(reference[0], color="0.4", ls=":", lw=1.5, label=reference[1])
        ax.set_yscale("log")
        ax.set_ylim(floor, top * 1.5)
        ax.set_xlabel("true distance (m)")
        ax.set_title(f"{key[0]:.1f} mm f/{key[1]:.1f}, noise {key[2]:g} grey levels", fontsize=10)
        ax.grid(alpha=0.3, which="both")
    for ax in axes[:, 0]:
        ax.set_ylabel("|relative depth error| (x: no peak)")
    axes.ravel()[len(keys) - 1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Depth from focus search against true distance")
    fig.tight_layout()
    return fig


def plot_frames_per_estimate(rows):
    """Histogram of frames per focus estimate for each (zoom, f-number) of the rows."""
    keys = sorted({(r["zoom_mm"], r["f_number"]) for r in rows}, key=lambda k: (-k[0], k[1]))
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    bins = np.arange(0.5, max(r["frames"] for r in rows) + 1.5)
    for key in keys:
        f = [r["frames"] for r in rows if (r["zoom_mm"], r["f_number"]) == key]
        ax.hist(f, bins=bins, alpha=0.6, label=f"{key[0]:.1f} mm f/{key[1]:.1f}")
    ax.set_xlabel("frames grabbed per estimate")
    ax.set_ylabel("searches")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
