"""Figure of the map as the home origin sees it (notebook 08): each seed's run with and without.

:func:`plot_visibility` draws :func:`vsrlib.evaluate.visibility.visibility_rows`: per scene, each
seed's coverage and gross-error share without (``visibility = "none"``) and with the home
visibility filter (``"home"``), a grey line joining the two runs of one seed, so that a change
that holds on most seeds reads as most lines slanting the same way.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Section 5 (step 3.3).
"""

from __future__ import annotations

from vsrlib.figures.variant_pairs import plot_paired

__all__ = ["plot_visibility"]


def plot_visibility(rows, *, gross_bound: float = 0.001, title: str = ""):
    """Coverage and gross errors per scene and seed, without and with the home visibility filter.

    Parameters
    ----------
    rows : pandas.DataFrame
        From :func:`vsrlib.evaluate.visibility.visibility_rows`.
    gross_bound : float
        The gross-error bound drawn as a dashed line (a fraction, 0.001 = 0.1 %).
    title : str

    Returns
    -------
    fig : matplotlib Figure
        :func:`vsrlib.figures.variant_pairs.plot_paired` of ``visibility`` none and home.
    """
    return plot_paired(rows, parameter="visibility", values=("none", "home"), gross_bound=gross_bound, title=title)
