"""The integration ablation scored against ground truth (the abstract's claim).

:mod:`vsrlib.observer.ablation` builds one map per method on the observer's side; this module
runs it on fresh worlds of one scene and scores every map the same way
(:mod:`vsrlib.evaluate.mapping`):

* **coverage**: the share of the field of interest's directions (azimuth -30..30 deg,
  elevation -10..10 deg about the home origin) that meet a surface and hold an estimate
  within 1 % of the true range (:func:`vsrlib.evaluate.mapping.coverage`);
* **mean_abs_rel_error**: the mean of ``|estimate - true| / true`` over the map's cells
  inside the field (:func:`vsrlib.evaluate.mapping.depth_errors`);
* **gross_error_fraction**: the share of those cells off by more than 5 % (or with no
  surface behind them);
* **frames**, **seconds**: what the method's own device grabbed and how long it took;
* **points**: the 3-D points the method produced; **cells**: its mapped cells inside
  the field.

:func:`ablation_verdict` reads the table: does the integrated system beat every single
cue on coverage (higher) and on error (lower mean error, and no more gross errors), each
over its own cells? :func:`paired_errors` scores two maps on the cells both mapped, and
:func:`ablation_claim` states the whole claim for one integrated map: more coverage than
every single cue, and a mean error no worse than each cue's on the cells they share (at
least :data:`MIN_SHARED_CELLS`, :func:`shared_cell_verdict`). The sweep's ``ablation``
stage records it per scene and seed (:mod:`vsrlib.evaluate.ablation_sweep` counts it).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, the abstract ("the superior
   performance of the integrated system over that of each of its components"),
   Sections 3, 6.3 (Figure 11) and 7.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from vsrlib.observer.ablation import DEFAULT_METHODS, METHOD_DESCRIPTIONS, SINGLE_CUE_METHODS, Ablation, MethodRun, run_methods
from vsrlib.world.scene import Scene
from vsrlib.observer.map.field import FIELD_OF_INTEREST_RAD, check_field
from vsrlib.observer.map.surface_map import SurfaceMap
from vsrlib.evaluate.mapping import coverage, depth_errors, map_errors

__all__ = ["ABLATION_COLUMNS", "PAIRED_COLUMNS", "ACCURACY_CODES", "MIN_SHARED_CELLS", "ablation_table",
           "accuracy_grid", "paired_errors", "ablation_verdict", "shared_cell_verdict", "ablation_claim",
           "ablation_metrics", "ablation_summary", "run_ablation"]

ABLATION_COLUMNS = ("method", "cue", "coverage", "mean_abs_rel_error", "median_abs_rel_error",
                    "gross_error_fraction", "frames", "seconds", "points", "cells", "patches", "description")
"""Columns of :func:`ablation_table` (fractions, not percent)."""

PAIRED_COLUMNS = ("method", "reference", "common_cells", "mean_abs_rel_error", "reference_mean_abs_rel_error",
                  "gross_error_fraction", "reference_gross_error_fraction", "mean_patches", "reference_mean_patches")
"""Columns of :func:`paired_errors`."""

MIN_SHARED_CELLS = 1000
"""Cells a single cue must share with the integrated map for their errors to be compared
(:func:`shared_cell_verdict`): fewer (vergence's one point per fixation) say nothing."""

ACCURACY_CODES = {0: "no estimate", 1: "within 1 %", 2: "1 to 5 %", 3: "over 5 % (gross)"}
"""Codes of :func:`accuracy_grid`."""


def _truth(truth):
    if isinstance(truth, Scene) or isinstance(getattr(truth, "scene", None), Scene) or callable(truth):
        return truth
    raise TypeError("truth must be a vsrlib.world.scene.Scene, a GroundTruth (world.truth) or a function of directions, "
                    f"got {type(truth).__name__}")


def _runs(ablation) -> dict:
    if isinstance(ablation, Ablation):
        return ablation.runs
    if isinstance(ablation, dict) and all(isinstance(r, MethodRun) for r in ablation.values()):
        return ablation
    raise TypeError(f"ablation must be a vsrlib.observer.ablation.Ablation or a dict of MethodRun, got {type(ablation).__name__}")


def ablation_table(ablation, truth, *, field=FIELD_OF_INTEREST_RAD, tolerance: float = 0.01,
                   gross_threshold: float = 0.05) -> pd.DataFrame:
    """One row per method: coverage, depth errors, frames, seconds (columns :data:`ABLATION_COLUMNS`).

    Parameters
    ----------
    ablation : Ablation or dict of str -> MethodRun
    truth : Scene, GroundTruth or callable
        See :func:`vsrlib.evaluate.mapping.true_ranges`.
    field : (az_min, az_max, el_min, el_max), rad
        Field of interest for coverage and errors (default -30..30 by -10..10 deg).
    tolerance : float
        Relative range tolerance of coverage (1 %).
    gross_threshold : float
        A cell off by more than this is a gross error (5 %).

    Returns
    -------
    pandas.DataFrame
        Errors are NaN for a method without any cell in the field.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, the abstract and Section 7.
    """
    runs = _runs(ablation)
    truth = _truth(truth)
    bounds = check_field(field)
    rows = []
    for name, run in runs.items():
        err = depth_errors(run.surface_map, truth, field=bounds, gross_threshold=gross_threshold)
        rows.append({"method": name, "cue": run.cue,
                     "coverage": coverage(run.surface_map, truth, field=bounds, tolerance=tolerance),
                     "mean_abs_rel_error": err["mean_abs_rel_error"],
                     "median_abs_rel_error": err["median_abs_rel_error"],
                     "gross_error_fraction": err["gross_error_fraction"], "frames": int(run.frames),
                     "seconds": float(run.seconds), "points": int(run.points), "cells": int(err["n"]),
                     "patches": int(run.patches), "description": METHOD_DESCRIPTIONS[name]})
    return pd.DataFrame(rows, columns=list(ABLATION_COLUMNS))


def accuracy_grid(surface_map: SurfaceMap, truth, *, field=None) -> np.ndarray:
    """Each map cell's accuracy against truth, as :data:`ACCURACY_CODES` (for panoramas).

    Parameters
    ----------
    surface_map : SurfaceMap
    truth : Scene, GroundTruth or callable
    field : (az_min, az_max, el_min, el_max), rad, optional
        Only cells inside it are coded (others 0).

    Returns
    -------
    codes : (n_el, n_az) int8 ndarray
        0 no estimate, 1 within 1 %, 2 within 5 %, 3 beyond 5 % or no surface behind.
    """
    if not isinstance(surface_map, SurfaceMap):
        raise TypeError(f"surface_map must be a SurfaceMap, got {type(surface_map).__name__}")
    err = map_errors(surface_map, _truth(truth), field=field)
    a = np.abs(err["relative_error"])
    codes = np.zeros(surface_map.shape, np.int8)
    with np.errstate(invalid="ignore"):
        code = np.where(a <= 0.01, 1, np.where(a <= 0.05, 2, 3)).astype(np.int8)
    codes[err["rows"], err["cols"]] = code
    return codes


def _abs_error_grid(surface_map: SurfaceMap, truth, field) -> np.ndarray:
    """(n_el, n_az) |relative error| of each mapped cell in the field (inf: no surface behind), NaN unmapped."""
    err = map_errors(surface_map, truth, field=field)
    grid = np.full(surface_map.shape, np.nan)
    grid[err["rows"], err["cols"]] = np.where(np.isfinite(err["relative_error"]), np.abs(err["relative_error"]),
                                              np.inf)
    return grid


def paired_errors(ablation, truth, *, reference: str = "integrated", field=FIELD_OF_INTEREST_RAD,
                  gross_threshold: float = 0.05) -> pd.DataFrame:
    """Each method's depth error against the reference's, on the directions both mapped.

    The errors of :func:`ablation_table` are over each map's own cells, so a method that
    maps only where its one seed was right (stereo alone) is compared on easier ground
    than one that maps more. Here both are scored on the same cells: those of the field
    that both maps hold (all maps share one direction grid).

    Parameters
    ----------
    ablation : Ablation or dict of str -> MethodRun
    truth : Scene, GroundTruth or callable
    reference : str
        The method compared against (default 'integrated').
    field : (az_min, az_max, el_min, el_max), rad
    gross_threshold : float

    Returns
    -------
    pandas.DataFrame
        Columns :data:`PAIRED_COLUMNS`, one row per other method; errors NaN where the
        maps share no cell. Cells without a surface behind count as gross errors and are
        left out of the means. ``mean_patches`` and ``reference_mean_patches``: the mean
        number of patches each map merged into those cells (its own bookkeeping,
        :meth:`~vsrlib.observer.map.surface_map.SurfaceMap.count_grid`): a map that saw a
        surface from several head states averages their noise.
    """
    runs = _runs(ablation)
    truth = _truth(truth)
    if reference not in runs:
        raise ValueError(f"reference {reference!r} is not among the methods {list(runs)}")
    bounds = check_field(field)
    ref_grid = _abs_error_grid(runs[reference].surface_map, truth, bounds)
    ref_patches = runs[reference].surface_map.count_grid()
    rows = []
    for name, run in runs.items():
        if name == reference:
            continue
        if run.surface_map.shape != runs[reference].surface_map.shape:
            raise ValueError(f"the maps of {name!r} and {reference!r} have different direction grids")
        grid = _abs_error_grid(run.surface_map, truth, bounds)
        both = ~np.isnan(grid) & ~np.isnan(ref_grid)
        finite = both & np.isfinite(grid) & np.isfinite(ref_grid)
        n = int(np.count_nonzero(both))

        def mean(g):
            return float(g[finite].mean()) if finite.any() else math.nan

        def gross(g):
            return float(np.count_nonzero(g[both] > gross_threshold)) / n if n else math.nan

        rows.append({"method": name, "reference": reference, "common_cells": n, "mean_abs_rel_error": mean(grid),
                     "reference_mean_abs_rel_error": mean(ref_grid), "gross_error_fraction": gross(grid),
                     "reference_gross_error_fraction": gross(ref_grid),
                     "mean_patches": mean(run.surface_map.count_grid()), "reference_mean_patches": mean(ref_patches)})
    return pd.DataFrame(rows, columns=list(PAIRED_COLUMNS))


def _beats(table: pd.DataFrame, integrated: str, column: str, better) -> list:
    ref = table.set_index("method").loc[integrated, column]
    losers = []
    for _, row in table.iterrows():
        if row.method == integrated or row.method not in SINGLE_CUE_METHODS:
            continue
        value = row[column]
        if not (math.isfinite(ref) and (not math.isfinite(value) or better(ref, value))):
            losers.append(row.method)
    return losers


def ablation_verdict(table: pd.DataFrame, *, integrated: str = "integrated") -> dict:
    """Whether the integrated system beats every single cue, from an :func:`ablation_table`.

    On coverage it must be strictly higher. On error its mean absolute relative error
    must be strictly lower and its gross-error fraction no higher (a single cue
    without any estimate in the field has no error to compare and counts as beaten).

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`ablation_table`.
    integrated : str
        The row to compare ('integrated' or 'integrated_full_grid').

    Returns
    -------
    dict
        ``integrated_beats_every_single_cue_on_coverage``,
        ``integrated_beats_every_single_cue_on_error`` (bools),
        ``not_beaten_on_coverage``, ``not_beaten_on_error`` (lists of methods),
        ``single_cue_methods`` (the methods compared).
    """
    if not isinstance(table, pd.DataFrame) or not {"method", "coverage", "mean_abs_rel_error",
                                                    "gross_error_fraction"} <= set(table.columns):
        raise TypeError("table must be the DataFrame of ablation_table (columns method, coverage, "
                        "mean_abs_rel_error, gross_error_fraction)")
    if integrated not in set(table["method"]):
        raise ValueError(f"the table has no {integrated!r} row; its methods are {list(table['method'])}")
    singles = [m for m in table["method"] if m in SINGLE_CUE_METHODS]
    if not singles:
        raise ValueError(f"the table has no single-cue method to compare with; allowed: {SINGLE_CUE_METHODS}")
    on_coverage = _beats(table, integrated, "coverage", lambda ref, v: ref > v)
    on_mean = _beats(table, integrated, "mean_abs_rel_error", lambda ref, v: ref < v)
    on_gross = _beats(table, integrated, "gross_error_fraction", lambda ref, v: ref <= v)
    on_error = [m for m in singles if m in set(on_mean) | set(on_gross)]
    return {"integrated_beats_every_single_cue_on_coverage": not on_coverage,
            "integrated_beats_every_single_cue_on_error": not on_error,
            "not_beaten_on_coverage": on_coverage, "not_beaten_on_error": on_error,
            "single_cue_methods": singles}


def shared_cell_verdict(paired: pd.DataFrame, *, min_shared_cells: int = MIN_SHARED_CELLS) -> dict:
    """Is the integrated map no worse than each single cue on the cells they both mapped?

    A fused map should be no worse than its best input where both measured. Each single
    cue that shares at least ``min_shared_cells`` cells of the field with the reference
    map (the rows of :func:`paired_errors`) is compared there: the reference's mean
    absolute relative error must be at most the cue's.

    Parameters
    ----------
    paired : pandas.DataFrame
        From :func:`paired_errors` (one reference).
    min_shared_cells : int
        Fewest shared cells for a comparison (:data:`MIN_SHARED_CELLS`).

    Returns
    -------
    dict
        ``no_worse_on_shared_cells`` (bool; True when no cue was compared),
        ``worse_on_shared_cells`` (the cues whose error is lower there),
        ``compared_on_shared_cells`` (the cues with enough shared cells).
    """
    if not isinstance(paired, pd.DataFrame) or not set(PAIRED_COLUMNS) <= set(paired.columns):
        raise TypeError(f"paired must be the DataFrame of paired_errors (columns {', '.join(PAIRED_COLUMNS)})")
    if isinstance(min_shared_cells, bool) or not isinstance(min_shared_cells, (int, np.integer)) \
            or min_shared_cells < 1:
        raise ValueError(f"min_shared_cells must be a positive integer, got {min_shared_cells!r}")
    compared, worse = [], []
    for row in paired.itertuples():
        if row.method not in SINGLE_CUE_METHODS or row.common_cells < min_shared_cells:
            continue
        compared.append(row.method)
        if not row.reference_mean_abs_rel_error <= row.mean_abs_rel_error:   # NaN: not shown no worse
            worse.append(row.method)
    return {"no_worse_on_shared_cells": not worse, "worse_on_shared_cells": worse,
            "compared_on_shared_cells": compared}


def ablation_claim(table: pd.DataFrame, paired: pd.DataFrame, *, integrated: str = "integrated",
                   min_shared_cells: int = MIN_SHARED_CELLS) -> dict:
    """The abstract's claim for one integrated map, as one flat-able record.

    The claim holds when the map covers more of the field within 1 % than every single
    cue (:func:`ablation_verdict`) and, on the cells it shares with each cue (at least
    ``min_shared_cells``), its mean error is no worse (:func:`shared_cell_verdict`).

    Parameters
    ----------
    table : pandas.DataFrame
        From :func:`ablation_table`.
    paired : pandas.DataFrame
        From :func:`paired_errors` with ``reference=integrated``.
    integrated : str
        'integrated' (paper mode) or 'integrated_full_grid'.
    min_shared_cells : int

    Returns
    -------
    dict
        ``claim_holds``, ``beats_every_single_cue_on_coverage``, ``not_beaten_on_coverage``,
        ``beats_every_single_cue_on_error`` (each over its own cells), ``not_beaten_on_error``,
        ``best_single_cue`` and ``best_single_cue_coverage`` (the single cue of highest
        coverage), the keys of :func:`shared_cell_verdict`, and ``shared``: per single cue
        ``{common_cells, mean_abs_rel_error, integrated_mean_abs_rel_error}``.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, the abstract and Section 7.
    """
    references = set(paired["reference"]) if isinstance(paired, pd.DataFrame) and "reference" in paired else set()
    if references - {integrated}:
        raise ValueError(f"paired was computed against {sorted(references)}, not {integrated!r}")
    verdict = ablation_verdict(table, integrated=integrated)
    shared = shared_cell_verdict(paired, min_shared_cells=min_shared_cells)
    singles = table[table["method"].isin(SINGLE_CUE_METHODS)].set_index("method")["coverage"]
    best = str(singles.idxmax())
    return {"claim_holds": verdict["integrated_beats_every_single_cue_on_coverage"]
            and shared["no_worse_on_shared_cells"],
            "beats_every_single_cue_on_coverage": verdict["integrated_beats_every_single_cue_on_coverage"],
            "not_beaten_on_coverage": verdict["not_beaten_on_coverage"],
            "beats_every_single_cue_on_error": verdict["integrated_beats_every_single_cue_on_error"],
            "not_beaten_on_error": verdict["not_beaten_on_error"],
            "best_single_cue": best, "best_single_cue_coverage": float(singles[best]), **shared,
            "shared": {row.method: {"common_cells": int(row.common_cells),
                                    "mean_abs_rel_error": float(row.mean_abs_rel_error),
                                    "integrated_mean_abs_rel_error": float(row.reference_mean_abs_rel_error)}
                       for row in paired.itertuples() if row.method in SINGLE_CUE_METHODS}}


def ablation_metrics(table: pd.DataFrame) -> dict:
    """The ``ablation`` entry of metrics.json: ``{method: {coverage, mean_abs_rel_error,
    gross_error_fraction, frames}}`` (fractions; no seconds, so the file is deterministic)."""
    if not isinstance(table, pd.DataFrame) or "method" not in table.columns:
        raise TypeError("table must be the DataFrame of ablation_table")
    return {row.method: {"coverage": float(row.coverage), "mean_abs_rel_error": float(row.mean_abs_rel_error),
                         "gross_error_fraction": float(row.gross_error_fraction), "frames": int(row.frames),
                         "cells": int(row.cells), "points": int(row.points)}
            for row in table.itertuples()}


def ablation_summary(table: pd.DataFrame, *, integrated: str = "integrated", per_method: bool = True) -> str:
    """Markdown text stating what the table shows (computed, not typed).

    With ``per_method``, one bullet per method (coverage, errors, frames, seconds); then
    the verdict of :func:`ablation_verdict` for ``integrated``, one paragraph each for
    coverage and error.
    """
    verdict = ablation_verdict(table, integrated=integrated)
    blocks = []
    if per_method:
        lines = []
        for row in table.itertuples():
            err = (f"mean error {100 * row.mean_abs_rel_error:.3g} %, gross {100 * row.gross_error_fraction:.2g} %"
                   if math.isfinite(row.mean_abs_rel_error) else "no estimate in the field")
            seconds = f", {row.seconds:.1f} s" if "seconds" in table.columns else ""
            lines.append(f"- {row.method}: coverage {100 * row.coverage:.3g} % of the field within 1 %, {err}, "
                         f"{row.frames} frames{seconds}")
        blocks.append("\n".join(lines))
    for what in ("coverage", "error"):
        losers = verdict[f"not_beaten_on_{what}"]
        if losers:
            blocks.append(f"**{integrated}** does **not** beat every single cue on {what}: "
                          f"not beaten by {', '.join(losers)}.")
        else:
            blocks.append(f"**{integrated}** beats every single cue on {what} "
                          f"({', '.join(verdict['single_cue_methods'])}).")
    return "\n\n".join(blocks)


def run_ablation(scene: Scene, calibration, *, seed: int = 0, noise_sigma: float = 1.0, fixations: int = 6,
                 methods=DEFAULT_METHODS, field=FIELD_OF_INTEREST_RAD, return_ablation: bool = False,
                 **options):
    """The whole ablation on one scene: fresh worlds, the methods, the table.

    Every method gets its own :class:`~vsrlib.world.render.VirtualHead` of ``scene`` with
    ``seed`` and ``noise_sigma`` and sees only its device
    (:func:`vsrlib.observer.ablation.run_methods`); the maps are then scored against the scene
    (:func:`ablation_table`).

    Parameters
    ----------
    scene : Scene
    calibration : LensCalibration
        The observer's focus calibration (105 mm and 17.5 mm).
    seed : int
        Seed of every world (image noise).
    noise_sigma : float
        Read noise, grey levels.
    fixations : int
        Fixations of the integrated run.
    methods : sequence of str
        From :data:`vsrlib.observer.ablation.METHODS`.
    field : (az_min, az_max, el_min, el_max), rad
        Field of interest of the scores.
    return_ablation : bool
        Also return the :class:`~vsrlib.observer.ablation.Ablation` (maps, scan, reconstruction).
    **options
        Further options of :func:`vsrlib.observer.ablation.run_methods` (``fine_grid``,
        ``focus_f_number``, ``frontal_depth_m``, ``uniform_disparity_px``,
        ``reconstruct_options``, ``progress``).

    Returns
    -------
    table : pandas.DataFrame
        :func:`ablation_table`.
    ablation : Ablation
        Only with ``return_ablation``.

    References
    ----------
    .. [1] A. L. Abbott and N. Ahuja, ICCV 1988, the abstract and Sections 3, 6.3, 7.
    """
    from vsrlib.world.render import VirtualHead

    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a vsrlib.world.scene.Scene (see vsrlib.world.scene.load_scene), got {type(scene).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")

    def new_device(method):
        return VirtualHead(scene, seed=int(seed), noise_sigma=noise_sigma).device

    ablation = run_methods(new_device, calibration, fixations=fixations, methods=methods, **options)
    table = ablation_table(ablation, scene, field=field)
    return (table, ablation) if return_ablation else table
