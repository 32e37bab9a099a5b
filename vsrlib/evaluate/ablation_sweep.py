"""The abstract's claim on every scene: the sweep's ablation rows, per scene and integrated map.

The sweep's ``ablation`` stage (``vsrlib.study.sweep_stages``) runs notebook 07's ablation on
one scene and seed and records, for each integrated map (:data:`MAP_SCANS`: ``integrated``,
paper mode, and ``integrated_full_grid`` on the paper-mode scan, the task's ``scan =
"paper"``; ``integrated_full``, the full mode, on its own scan, ``scan = "full"``), the
record of :func:`vsrlib.evaluate.ablation.ablation_claim`,
scored against ground truth: its columns are ``<map>.claim_holds``,
``<map>.beats_every_single_cue_on_coverage``, ``<map>.no_worse_on_shared_cells``,
``<map>.worse_on_shared_cells`` (JSON list), ``<map>.compared_on_shared_cells`` (JSON
list), ``<map>.shared.<cue>.{common_cells, mean_abs_rel_error,
integrated_mean_abs_rel_error}``, and ``ablation.<method>.coverage`` for every method of
the row's scan (a map is compared with the single cues of its own rows). The functions
here only count and take medians over seeds:

* :func:`claim_table`: per scene and map, on how many seeds the claim holds, on coverage,
  on the shared cells, and both; the map's and the best single cue's median coverage;
* :func:`shared_cell_table`: per scene, map and single cue, the errors on the cells both
  mapped (median over the seeds where they share at least
  :data:`~vsrlib.evaluate.ablation.MIN_SHARED_CELLS`);
* :func:`gallery_claim_metrics`: the claim table as the ``gallery`` entry of notebook 07's
  ``metrics.json``; :func:`gallery_claim_text` says per scene whether the claim holds (the
  notebook and the report print it).

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, the abstract ("the superior
   performance of the integrated system over that of each of its components") and
   Section 7.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd

from vsrlib.evaluate.sweep_summary import select_rows, tidy_table
from vsrlib.observer.ablation import SCAN_METHODS, SINGLE_CUE_METHODS

__all__ = ["INTEGRATED_MAPS", "MAP_SCANS", "CLAIM_COLUMNS", "SHARED_COLUMNS", "ablation_rows", "claim_table",
           "shared_cell_table", "gallery_claim_metrics", "gallery_claim_text"]

MAP_SCANS = {name: scan for scan, names in SCAN_METHODS.items() for name in names}
"""Each integrated map the ablation stage checks and the scan its rows ran on: paper mode and
the full-grid map on the paper-mode scan, the integrated full mode on its own."""
INTEGRATED_MAPS = tuple(MAP_SCANS)
"""The integrated maps the ablation stage checks (paper mode, full-grid mode, the full mode)."""

CLAIM_COLUMNS = ("scene", "integrated", "seeds", "claim_holds", "coverage_holds", "shared_holds",
                 "coverage_median", "best_single_cue", "best_single_cue_coverage_median", "worse_on_shared_cells")
"""Columns of :func:`claim_table` (counts of seeds; coverage as fractions of the field)."""

SHARED_COLUMNS = ("scene", "integrated", "cue", "seeds_compared", "no_worse", "common_cells_median",
                  "cue_error_median", "integrated_error_median", "error_ratio_median")
"""Columns of :func:`shared_cell_table` (errors: mean absolute relative error, fractions)."""


def ablation_rows(table: pd.DataFrame, *, noise_sigma: float = 1.0, quick: bool | None = False,
                  scan: str = "paper") -> pd.DataFrame:
    """The ablation stage's rows of one scan at one noise level (tidied), in the table's order.

    Raises
    ------
    ValueError
        Several rows for one scene and seed (quick and full ones: choose ``quick``).
    """
    rows = select_rows(tidy_table(table), stage="ablation", noise_sigma=noise_sigma, quick=quick, scan=scan)
    twice = rows.duplicated(["scene_name", "seed"])
    if twice.any():
        first = rows[twice].iloc[0]
        raise ValueError(f"the sweep's table has several ablation rows for scene {first['scene_name']!r}, seed "
                         f"{int(first['seed'])} (quick and full rows?): select one with quick=True or quick=False")
    return rows


def _truth_count(values: pd.Series) -> int:
    return int(sum(v is True or v == "True" for v in values))


def _names(cell) -> list:
    """A JSON list of method names (a table cell), [] when blank."""
    if isinstance(cell, (list, tuple)):
        return list(cell)
    if not isinstance(cell, str) or not cell:
        return []
    return list(json.loads(cell))


def _median(values) -> float:
    values = np.asarray(pd.to_numeric(pd.Series(values), errors="coerce"), dtype=float)
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else math.nan


def _need(rows: pd.DataFrame, columns: list) -> None:
    missing = [c for c in columns if c not in rows.columns]
    if missing:
        raise ValueError(f"the sweep's ablation rows lack the column(s) {missing}: rows of an older ablation "
                         "stage? rerun them (python -m vsrlib sweep sweeps/gallery.toml --fresh)")


def _map_rows(table: pd.DataFrame, noise_sigma: float, quick) -> list:
    """(scene, integrated map, its rows) for every scene (table order) and map with rows on its scan."""
    by_scan = {scan: ablation_rows(table, noise_sigma=noise_sigma, quick=quick, scan=scan)
               for scan in dict.fromkeys(MAP_SCANS.values())}
    scenes = dict.fromkeys(name for rows in by_scan.values() for name in rows["scene_name"])
    out = []
    for scene in scenes:
        for integrated, scan in MAP_SCANS.items():
            part = by_scan[scan][by_scan[scan]["scene_name"] == scene]
            if len(part):
                out.append((scene, integrated, part))
    return out


def claim_table(table: pd.DataFrame, *, noise_sigma: float = 1.0, quick: bool | None = False) -> pd.DataFrame:
    """Per scene and integrated map, on how many seeds the abstract's claim holds.

    Parameters
    ----------
    table : pandas.DataFrame
        A sweep's table (:func:`vsrlib.evaluate.sweep_summary.read_sweep_table`).
    noise_sigma : float
        Grey levels of sensor noise of the rows.
    quick : bool or None
        The quick tasks' rows instead of the full ones (None: both).

    Returns
    -------
    pandas.DataFrame
        Columns :data:`CLAIM_COLUMNS`, one row per scene (table order) and map:
        ``seeds`` (rows), ``claim_holds`` (seeds where both parts hold),
        ``coverage_holds`` (coverage above every single cue), ``shared_holds`` (no worse
        than each cue on the cells they share), ``coverage_median`` (the map's),
        ``best_single_cue`` (the single cue of highest median coverage) and its
        ``best_single_cue_coverage_median``, ``worse_on_shared_cells`` (the cues it is
        worse than on shared cells, with their seed counts, e.g. ``stereo_uniform 9/10``).
        Empty when the table has no ablation rows.
    """
    records = []
    for scene, integrated, part in _map_rows(table, noise_sigma, quick):
        cue_cov = {cue: _median(part[f"ablation.{cue}.coverage"]) for cue in SINGLE_CUE_METHODS
                   if f"ablation.{cue}.coverage" in part.columns}
        best = max(cue_cov, key=lambda c: -math.inf if math.isnan(cue_cov[c]) else cue_cov[c]) if cue_cov else ""
        columns = [f"{integrated}.{c}" for c in ("claim_holds", "beats_every_single_cue_on_coverage",
                                                  "no_worse_on_shared_cells", "worse_on_shared_cells")]
        _need(part, columns + [f"ablation.{integrated}.coverage"])
        worse = {}
        for cell in part[f"{integrated}.worse_on_shared_cells"]:
            for cue in _names(cell):
                worse[cue] = worse.get(cue, 0) + 1
        records.append({
            "scene": scene, "integrated": integrated, "seeds": len(part),
            "claim_holds": _truth_count(part[f"{integrated}.claim_holds"]),
            "coverage_holds": _truth_count(part[f"{integrated}.beats_every_single_cue_on_coverage"]),
            "shared_holds": _truth_count(part[f"{integrated}.no_worse_on_shared_cells"]),
            "coverage_median": _median(part[f"ablation.{integrated}.coverage"]),
            "best_single_cue": best, "best_single_cue_coverage_median": cue_cov.get(best, math.nan),
            "worse_on_shared_cells": ", ".join(f"{c} {n}/{len(part)}" for c, n in worse.items())})
    return pd.DataFrame(records, columns=list(CLAIM_COLUMNS))


def shared_cell_table(table: pd.DataFrame, *, noise_sigma: float = 1.0, quick: bool | None = False) -> pd.DataFrame:
    """Per scene, integrated map and single cue: the errors on the cells both mapped.

    Only the seeds where the stage compared them (``<map>.compared_on_shared_cells``: at
    least :data:`~vsrlib.evaluate.ablation.MIN_SHARED_CELLS` shared cells) count.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`SHARED_COLUMNS`: ``seeds_compared``, ``no_worse`` (seeds where the
        map's mean error was at most the cue's), the medians over those seeds of the
        shared cells, of the cue's and of the map's mean absolute relative error, and of
        their ratio (map / cue: below 1 the map is better). Rows only for cues compared
        on at least one seed.
    """
    records = []
    for scene, integrated, part in _map_rows(table, noise_sigma, quick):
        _need(part, [f"{integrated}.compared_on_shared_cells"])
        compared = [set(_names(cell)) for cell in part[f"{integrated}.compared_on_shared_cells"]]
        for cue in SINGLE_CUE_METHODS:
            chosen = part[[cue in c for c in compared]]
            if chosen.empty:
                continue
            prefix = f"{integrated}.shared.{cue}."
            cue_err = pd.to_numeric(chosen[prefix + "mean_abs_rel_error"], errors="coerce").to_numpy(float)
            own_err = pd.to_numeric(chosen[prefix + "integrated_mean_abs_rel_error"],
                                    errors="coerce").to_numpy(float)
            records.append({"scene": scene, "integrated": integrated, "cue": cue, "seeds_compared": len(chosen),
                            "no_worse": int(np.count_nonzero(own_err <= cue_err)),
                            "common_cells_median": _median(chosen[prefix + "common_cells"]),
                            "cue_error_median": _median(cue_err), "integrated_error_median": _median(own_err),
                            "error_ratio_median": _median(own_err / cue_err)})
    return pd.DataFrame(records, columns=list(SHARED_COLUMNS))


def gallery_claim_metrics(claims: pd.DataFrame) -> dict:
    """The ``gallery`` entry of notebook 07's metrics: ``{scene: {map: {...}}}`` from :func:`claim_table`."""
    if not isinstance(claims, pd.DataFrame) or not set(CLAIM_COLUMNS) <= set(claims.columns):
        raise TypeError(f"claims must be the DataFrame of claim_table (columns {', '.join(CLAIM_COLUMNS)})")
    out = {}
    for row in claims.itertuples():
        out.setdefault(row.scene, {})[row.integrated] = {
            "seeds": int(row.seeds), "claim_holds": int(row.claim_holds), "coverage_holds": int(row.coverage_holds),
            "shared_holds": int(row.shared_holds), "coverage_median": float(row.coverage_median),
            "best_single_cue": row.best_single_cue,
            "best_single_cue_coverage_median": float(row.best_single_cue_coverage_median),
            "worse_on_shared_cells": row.worse_on_shared_cells}
    return out


_MAP_NAMES = {"integrated": "paper mode", "integrated_full_grid": "full-grid mode",
              "integrated_full": "the full mode on its own scan"}


def _map_order(name: str) -> int:
    return INTEGRATED_MAPS.index(name) if name in INTEGRATED_MAPS else len(INTEGRATED_MAPS)


def gallery_claim_text(gallery: dict) -> str:
    """Markdown, one bullet per scene: on how many seeds the abstract's claim holds, per map, and why not.

    Parameters
    ----------
    gallery : dict
        From :func:`gallery_claim_metrics` (notebook 07's ``gallery`` entry).
    """
    if not isinstance(gallery, dict):
        raise TypeError(f"gallery must be the dict of gallery_claim_metrics, got {type(gallery).__name__}")
    lines = []
    for scene, maps in gallery.items():
        parts = []
        # the maps in the claim table's order (metrics.json sorts its keys)
        for integrated, m in sorted(maps.items(), key=lambda item: _map_order(item[0])):
            n, k = m["seeds"], m["claim_holds"]
            verdict = (f"holds on every seed ({n})" if k == n else "holds on none" if k == 0
                       else f"holds on {k} of {n} seeds")
            why = []
            if m["coverage_holds"] < n:
                why.append(f"coverage above every single cue on {m['coverage_holds']}, median {m['coverage_median']:.3f} "
                           f"against {m['best_single_cue_coverage_median']:.3f} for {m['best_single_cue']}")
            if m["shared_holds"] < n:
                why.append(f"no worse on shared cells on {m['shared_holds']}"
                           + (f"; worse than {m['worse_on_shared_cells']}" if m["worse_on_shared_cells"] else ""))
            parts.append(f"{_MAP_NAMES.get(integrated, integrated)} {verdict}" + (f" ({'; '.join(why)})" if why else ""))
        lines.append(f"- **{scene}**: " + "; ".join(parts) + ".")
    return "\n".join(lines) if lines else "No ablation rows in the sweep's table."
