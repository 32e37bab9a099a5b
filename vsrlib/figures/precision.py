"""The precision-coverage curve: depth error against the fraction kept, as the filter is relaxed.

Draws the tables of :mod:`vsrlib.evaluate.precision` (it reads no truth itself): for each
curve (a patch, a map), the mean relative depth error and the gross-error share of what
was kept against the fraction kept, one point per strictness of the merge filter, the
default filter marked. An accuracy figure quoted without its coverage is one point of
such a curve; the curve shows what keeping less would have bought.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 step 3.3.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

__all__ = ["plot_precision_coverage"]

_COLUMNS = ("strictness", "kept_fraction", "mean_abs_rel_error", "gross_error_fraction")


def _check_curves(curves) -> dict:
    if not isinstance(curves, dict) or not curves:
        raise ValueError("curves must be a non-empty dict of label -> precision-coverage table")
    for label, table in curves.items():
        missing = [c for c in _COLUMNS if c not in getattr(table, "columns", ())]
        if missing:
            raise ValueError(f"curve {label!r} lacks the column(s) {missing} "
                             "(a table of vsrlib.evaluate.precision)")
    return curves


def plot_precision_coverage(curves: dict, *, default_strictness: float = 1.0, xlabels: dict | None = None,
                            title: str = "Precision against coverage as the merge filter is relaxed"):
    """Mean |relative depth error| and gross errors against the fraction kept, one line per curve.

    Parameters
    ----------
    curves : dict of str -> pandas.DataFrame
        Label -> a table with columns ``strictness``, ``kept_fraction`` (0..1),
        ``mean_abs_rel_error`` and ``gross_error_fraction`` (fractions).
    default_strictness : float
        The strictness of the filter in use, circled on every curve.
    xlabels : dict of str -> str, optional
        Per label, what ``kept_fraction`` is a fraction of (shown in the legend).
    title : str

    Returns
    -------
    matplotlib.figure.Figure
        Two axes: error (%) against kept (%), and gross errors (%) against kept (%).
    """
    curves = _check_curves(curves)
    xlabels = dict(xlabels or {})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for k, (label, t) in enumerate(curves.items()):
        colour = f"C{k}"
        order = np.argsort(np.asarray(t["kept_fraction"], float))
        kept = 100 * np.asarray(t["kept_fraction"], float)[order]
        name = f"{label} ({xlabels[label]})" if label in xlabels else label
        for ax, column in zip(axes, ("mean_abs_rel_error", "gross_error_fraction")):
            ax.plot(kept, 100 * np.asarray(t[column], float)[order], "o-", color=colour, ms=4, label=name)
            at = np.isclose(np.asarray(t["strictness"], float), default_strictness)
            if at.any():
                ax.plot(100 * np.asarray(t["kept_fraction"], float)[at], 100 * np.asarray(t[column], float)[at],
                        "o", ms=11, mfc="none", mec=colour)
    axes[0].set_ylabel("mean |relative depth error| of what was kept (%)")
    axes[1].set_ylabel("gross errors (> 5 %) of what was kept (%)")
    for ax in axes:
        ax.set_xlabel("kept (%): stricter filter to the left, no filter at the right")
        ax.set_xlim(left=0)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, title=f"circle: the filter in use (strictness {default_strictness:g})",
                   title_fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
