"""Claims as distributions: summaries of a sweep's table over seeds, noise levels and scenes.

The table is the one ``python -m vsrlib sweep`` writes (``results/sweep/<name>/table.csv``,
:mod:`vsrlib.study.sweep_store`): one row per finished task, the task's parameters
``stage, scene, mode, fixations, seed, noise_sigma, quick`` (empty where a stage does not
take one), then its figures under the notebooks' ``metrics.json`` names (nested names
joined by dots). The figures were scored against ground truth by the sweep's stages; the
functions here only group, count and compare them:

* :func:`seed_summary`: per scene and mode, the distribution over seeds of the map's
  coverage, errors and fixations (median, worst and which seed);
* :func:`noise_values` and :func:`noise_series`: the focus search and the map against
  sensor noise;
* :func:`stage_failures`: which stage fails where (first fixation, first patch, stop
  reasons, failed tasks);
* :func:`claim_k_of_n`: on how many seeds a claim of ``notebooks/reproduce.toml`` holds.

Scenes are named by their file's stem (``scenes/lab.toml`` -> ``lab``), whatever path
the sweep file wrote. Rows of quick tasks (``quick = true``: fewer focus distances, two
fixations) measure less; every function keeps the full rows (default), the quick ones
(``quick=True``) or, for a test's small sweep, both (``quick=None``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["COMPARISONS", "NOISE_LEVELS", "SWEEP_HINT", "ABLATION_SCAN_DEFAULT", "KOfN", "read_sweep_table", "read_sweep_failures",
           "tidy_table", "select_rows", "SEED_COLUMNS", "seed_rows", "seed_summary", "noise_values", "noise_series", "stage_failures",
           "stop_category", "claim_k_of_n", "table_overview", "robustness_metrics"]

COMPARISONS = {
    "==": lambda a, b: a == b, "!=": lambda a, b: a != b,
    "<=": lambda a, b: a <= b, "<": lambda a, b: a < b,
    ">=": lambda a, b: a >= b, ">": lambda a, b: a > b,
}
"""The comparisons a claim may use (``comparison`` in ``notebooks/reproduce.toml``)."""

NOISE_LEVELS = (0.0, 1.0, 2.0, 4.0, 8.0)
"""The sensor noise series of the study (grey levels of read noise)."""

SWEEP_HINT = "run `make sweep` (python -m vsrlib sweep sweeps/gallery.toml) to make it"
"""What to do when the sweep's table is missing."""

MODES = ("paper", "full_grid")
PAPER_FIXATIONS = 6
"""The paper's six fixations (Section 6.3): the reconstruct stage's default budget (the sweep's
``vsrlib.study.sweep_config.STAGE_PARAMETERS``; ``tests/test_sweep.py`` checks that they agree)."""
_PARAMETERS = ("stage", "scene", "mode", "fixations", "seed", "noise_sigma", "quick")
"""The parameter columns every sweep table has (the variants came later: :func:`tidy_table` fills them)."""
VARIANT_DEFAULTS = {"stereo": "reset", "targets": "geometry", "estimation": "two_step", "fusion": "confidence",
                    "continuation": "none", "after_failure": "leave", "visibility": "none", "monocular": 0,
                    "monocular_zoom": 105.0, "near": "none"}
"""The reconstruct stage's variant parameters, added to the sweep after its first rows, and
their paper values: a table without one of them ran the paper's version. (The sweep's own
defaults, ``vsrlib.study.sweep_config.STAGE_PARAMETERS``, are the same: evaluation may not
import the drivers, and ``tests/test_sweep.py`` checks that the two agree.)"""
ABLATION_SCAN_DEFAULT = "paper"
"""The ablation stage's ``scan`` of the rows made before it existed: the paper-mode run's head
states (``vsrlib.observer.ablation.SCANS``)."""
_TIDY = "vsrlib.sweep_summary.tidy"
_NOISE_FIGURES = (("focus", "median_abs_rel_depth_error_105mm_held_out"), ("focus", "found_fraction_105mm_held_out"),
                  ("reconstruct", "field_mean_abs_rel_error"), ("reconstruct", "coverage"))


# ------------------------------------------------------------------------ reading
def _bool_like(column: pd.Series) -> pd.Series:
    """A column of True/False (as text or bools) and blanks as Python bools and NaN (object)."""
    text = column.dropna().astype(str)
    if len(text) and text.isin(["True", "False"]).all():
        return column.map(lambda v: v if not isinstance(v, str) else v == "True")
    return column


def tidy_table(table: pd.DataFrame) -> pd.DataFrame:
    """The sweep's table with one column per name, scene names and bool figures.

    Added: ``scene_name`` (the scene file's stem) and, where the table has the reconstruct
    stage's figures, ``fixations_requested`` (the task's ``fixations``; 2 for a quick task,
    as the stage runs it) and ``all_fixations_succeeded`` (``successful_fixations ==
    fixations_requested``: the run made every fixation it was asked for, and each succeeded;
    blank where either is). True/False text becomes bools. (A table of the first engine,
    whose figures ``fixations`` and ``mode`` repeated the parameters' names, keeps one copy.)

    Parameters
    ----------
    table : pandas.DataFrame
        As :func:`vsrlib.study.sweep_store.table_frame` makes it, or read from ``table.csv``.

    Returns
    -------
    pandas.DataFrame
        A copy, marked tidy (``attrs``); a table already marked is returned as it is.

    Raises
    ------
    ValueError
        A parameter column is missing (not a sweep table).
    """
    if not isinstance(table, pd.DataFrame):
        raise TypeError(f"table must be a pandas DataFrame (a sweep's table), got {type(table).__name__}")
    if table.attrs.get(_TIDY):
        return table
    frame = table.loc[:, ~table.columns.duplicated()].copy()
    frame = frame.drop(columns=[c for c in ("scene_name", "all_fixations_succeeded", "fixations_requested")
                                if c in frame.columns])
    mangled = [c for c in frame.columns if c.endswith(".1") and c[:-2] in _PARAMETERS]
    frame = frame.drop(columns=mangled)
    missing = [c for c in _PARAMETERS if c not in frame.columns]
    if missing:
        raise ValueError(f"table lacks the sweep's parameter column(s) {missing}: not a sweep table "
                         f"(columns: {list(frame.columns)[:10]} ...)")
    for column in frame.columns:
        if frame[column].dtype == object or str(frame[column].dtype) in ("str", "string"):
            frame[column] = _bool_like(frame[column])
    frame["scene_name"] = [Path(str(s)).stem if isinstance(s, str) and s else "" for s in frame["scene"]]
    frame["quick"] = frame["quick"].map(lambda v: bool(v) if not pd.isna(v) else False)
    # the variants came later: the reconstruct rows without one ran the paper's version, and the
    # ablation rows without a scan ran on the paper-mode scan
    for stage, defaults in (("reconstruct", VARIANT_DEFAULTS), ("ablation", {"scan": ABLATION_SCAN_DEFAULT})):
        for name, paper in defaults.items():
            values = frame[name] if name in frame.columns else pd.Series(math.nan, index=frame.index, dtype=object)
            frame[name] = values.where(values.notna() | (frame["stage"] != stage), paper)
    if "successful_fixations" in frame.columns:
        asked = _numbers(frame, "fixations")
        frame["fixations_requested"] = np.where(frame["quick"].to_numpy(bool), np.minimum(asked, 2), asked)
        done, asked = _numbers(frame, "successful_fixations"), frame["fixations_requested"].to_numpy(float)
        frame["all_fixations_succeeded"] = [bool(d == t) if np.isfinite(d) and np.isfinite(t) else math.nan
                                            for d, t in zip(done, asked)]
    frame.attrs[_TIDY] = True
    return frame


def read_sweep_table(path) -> pd.DataFrame:
    """Read a sweep's ``table.csv`` (tidied by :func:`tidy_table`).

    Raises
    ------
    FileNotFoundError
        No file at ``path``: says how to make it (:data:`SWEEP_HINT`).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no sweep table {path}: {SWEEP_HINT}")
    return tidy_table(pd.read_csv(path, low_memory=False))


def read_sweep_failures(path) -> pd.DataFrame:
    """The failed tasks (``failures.csv`` beside the table), an empty frame when there is no such file.

    Parameters
    ----------
    path : path
        The ``failures.csv`` or the ``table.csv`` beside it.
    """
    path = Path(path)
    if path.name != "failures.csv":
        path = path.with_name("failures.csv")
    if not path.is_file():
        return pd.DataFrame(columns=[*_PARAMETERS, "error", "scene_name"])
    frame = pd.read_csv(path)
    frame["scene_name"] = [Path(str(s)).stem if isinstance(s, str) and s else "" for s in frame["scene"]]
    frame["quick"] = frame["quick"].map(lambda v: str(v) == "True")
    return frame


def _scene_name(scene) -> str:
    return Path(str(scene)).stem


def select_rows(table: pd.DataFrame, *, stage: str, scene=None, mode=None, noise_sigma=None, fixations=None,
                quick: bool | None = False, stereo: str | None = "reset", targets: str | None = "geometry",
                estimation: str | None = "two_step", fusion: str | None = "confidence",
                continuation: str | None = "none", after_failure: str | None = "leave",
                scan: str | None = ABLATION_SCAN_DEFAULT, visibility: str | None = "none",
                monocular: int | None = 0, monocular_zoom: float | None = 105.0,
                near: str | None = "none") -> pd.DataFrame:
    """The rows of one stage, optionally of one scene (by name or path), mode, noise and fixation count.

    Parameters
    ----------
    table : pandas.DataFrame
        Tidied (:func:`tidy_table`).
    stage : str
        ``focus``, ``fixation``, ``reconstruct`` or ``ablation``.
    scene : str, optional
        A scene name or path (matched by the file's stem); ignored for the focus stage,
        which takes no scene (it uses the calibration rig).
    mode, noise_sigma, fixations : optional
        Keep only rows with this value (noise in grey levels).
    quick : bool or None
        Keep the quick tasks' rows instead of the full ones; None keeps both (a test's
        small sweep of quick focus tasks beside short full reconstructions).
    stereo : {'reset', 'verged'} or None
        The reconstruct stage's stereo pair (default the paper's, so that the summaries
        and claims are of the paper's loop); None keeps both. Other stages ignore it.
    targets : {'geometry', 'image'} or None
        Its target criteria (default the paper's geometry only); None keeps both.
    estimation : {'two_step', 'joint'} or None
        Its fixation and estimation (default the paper's two steps); None keeps both.
    fusion : {'confidence', 'inverse_variance'} or None
        Its map's fusion (default by confidence); None keeps both.
    continuation : {'none', 'planes'} or None
        Its stereo's surface continuation (default none, the paper's); None keeps both.
    after_failure : {'leave', 'retry', 'retry_registration'} or None
        What a failed fixation leaves untried (default its neighbourhood, the loop the
        first rows ran); None keeps all.
    visibility : {'none', 'home'} or None
        Which points its map merged: all the merge filter kept (default, the paper's) or
        only those the home origin sees; None keeps both.
    monocular : int or None
        Its views of the map's holes by monocular focus after the fixations (default 0,
        none: the loop of every row before); None keeps all.
    monocular_zoom : float or None
        The focal length of those views, mm (default 105, the rows' before it was a
        parameter); None keeps all.
    near : {'none', 'stereo'} or None
        How a fixation target nearer than the lenses focus is fixated: not (default, the
        paper's fixation) or by stereo and vergence; None keeps both.
    scan : {'paper', 'full'} or None
        The ablation stage's scan (default the paper-mode run's head states); None keeps
        both. Other stages ignore it.
    """
    rows = table[table["stage"] == stage]
    if quick is not None:
        rows = rows[rows["quick"] == bool(quick)]
    if scene is not None and stage != "focus":
        rows = rows[rows["scene_name"] == _scene_name(scene)]
    if mode is not None:
        rows = rows[rows["mode"] == mode]
    if noise_sigma is not None:
        rows = rows[np.isclose(rows["noise_sigma"].astype(float), float(noise_sigma))]
    if fixations is not None:
        rows = rows[rows["fixations"] == fixations]
    if stage == "reconstruct":
        for name, value in (("stereo", stereo), ("targets", targets), ("estimation", estimation),
                            ("fusion", fusion), ("continuation", continuation), ("after_failure", after_failure),
                            ("visibility", visibility), ("monocular", monocular),
                            ("monocular_zoom", monocular_zoom), ("near", near)):
            if value is not None and name in rows.columns:
                rows = rows[rows[name] == value]
    if stage == "ablation" and scan is not None and "scan" in rows.columns:
        rows = rows[rows["scan"] == scan]
    return rows


def _groups(rows: pd.DataFrame) -> list:
    """(scene name, mode) pairs in the table's scene order, paper mode before full grid.

    Raises ValueError when a group has several rows for one seed (e.g. quick and full
    rows of the same task, or two fixation counts): its seeds would be counted twice.
    """
    scenes = list(dict.fromkeys(rows["scene_name"]))
    modes = [m for m in MODES if m in set(rows["mode"])] + sorted(set(rows["mode"].dropna()) - set(MODES))
    groups = [(s, m) for s in scenes for m in modes if ((rows["scene_name"] == s) & (rows["mode"] == m)).any()]
    for s, m in groups:
        seeds = rows.loc[(rows["scene_name"] == s) & (rows["mode"] == m), "seed"]
        if seeds.duplicated().any():
            raise ValueError(f"the sweep's table has several rows for seed(s) "
                             f"{sorted(set(seeds[seeds.duplicated()].astype(int)))} of scene {s!r}, mode {m!r} "
                             "(quick and full rows, or several fixation counts): select one (quick=..., or a "
                             "table of one sweep)")
    return groups


def _number(value) -> float:
    """A figure as a float (NaN when blank or not a number; a bool counts 0/1)."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        return math.nan
    return out


def _numbers(rows: pd.DataFrame, column: str) -> np.ndarray:
    if column not in rows.columns:
        return np.full(len(rows), np.nan)
    return np.array([_number(v) for v in rows[column]], float)


# -------------------------------------------------------------------- summaries
def _median(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else math.nan


def _worst(values: np.ndarray, seeds: np.ndarray, *, high_is_bad: bool) -> tuple:
    """(worst value, its seed) over the finite values; (NaN, None) when there is none."""
    finite = np.isfinite(values)
    if not finite.any():
        return math.nan, None
    index = np.flatnonzero(finite)[np.argmax(values[finite]) if high_is_bad else np.argmin(values[finite])]
    return float(values[index]), int(seeds[index])


def _group_summary(rows: pd.DataFrame) -> dict:
    seeds = rows["seed"].to_numpy(int)
    out = {"seeds": int(len(rows))}
    for column, high_is_bad in (("coverage", False), ("field_mean_abs_rel_error", True)):
        values = _numbers(rows, column)
        worst, seed = _worst(values, seeds, high_is_bad=high_is_bad)
        out.update({f"{column}_median": _median(values), f"{column}_worst": worst, f"{column}_worst_seed": seed})
    out["no_map_seeds"] = int(np.sum(~np.isfinite(_numbers(rows, "field_mean_abs_rel_error"))))
    for column in ("field_gross_error_fraction", "mapped_fraction", "successful_fixations", "fixations_run"):
        out[f"{column}_median"] = _median(_numbers(rows, column))
    done, asked = _numbers(rows, "successful_fixations"), _numbers(rows, "fixations_requested")
    out["all_fixations_succeeded"] = float(np.mean(done == asked)) if len(rows) else math.nan
    return out


def seed_summary(table: pd.DataFrame, *, noise_sigma: float = 1.0, quick: bool | None = False) -> pd.DataFrame:
    """Per scene and mode, the reconstruct rows at one noise level summarised over seeds.

    Parameters
    ----------
    table : pandas.DataFrame
        Tidied (:func:`tidy_table`).
    noise_sigma : float
        Grey levels of sensor noise (the study's default 1).
    quick : bool or None
        Summarise the quick tasks instead of the full ones (None: both).

    Returns
    -------
    pandas.DataFrame
        One row per (scene, mode): ``scene``, ``mode``, ``seeds`` (N); for ``coverage``
        (share of the field within 1 % of the true range) and ``field_mean_abs_rel_error``
        (the map's mean |relative error| over its cells in the field) the ``_median``, the
        ``_worst`` (lowest coverage, highest error) and its ``_worst_seed``;
        ``no_map_seeds`` (seeds without a map cell in the field, left out of the error's
        median); the medians of ``field_gross_error_fraction``, ``mapped_fraction``,
        ``successful_fixations`` and ``fixations_run`` (fixations tried); and
        ``all_fixations_succeeded``, the share of seeds that made every fixation asked for,
        each successful.
    """
    rows = select_rows(tidy_table(table), stage="reconstruct", noise_sigma=noise_sigma, quick=quick)
    records = []
    for scene, mode in _groups(rows):
        group = rows[(rows["scene_name"] == scene) & (rows["mode"] == mode)].sort_values("seed")
        records.append({"scene": scene, "mode": mode, **_group_summary(group)})
    columns = ["scene", "mode", "seeds"]
    if not records:
        return pd.DataFrame(columns=columns)
    frame = pd.DataFrame(records)
    frame = frame.astype({c: "Int64" for c in frame.columns if c.endswith("_worst_seed")})
    return frame[columns + [c for c in frame.columns if c not in columns]]


SEED_COLUMNS = ("coverage", "field_mean_abs_rel_error", "field_gross_error_fraction", "mapped_fraction",
                "successful_fixations", "fixations_run", "stop_reason")
"""The per-seed figures of :func:`seed_rows`."""


def seed_rows(table: pd.DataFrame, *, noise_sigma: float = 1.0, quick: bool | None = False) -> pd.DataFrame:
    """The reconstruct rows at one noise level, one per run, with the figures the summaries use.

    Returns
    -------
    pandas.DataFrame
        Columns ``scene`` (name), ``mode``, ``seed``, then :data:`SEED_COLUMNS` (blank
        where the run did not produce one); grouped by scene (table order) and mode
        (paper first), sorted by seed.
    """
    rows = select_rows(tidy_table(table), stage="reconstruct", noise_sigma=noise_sigma, quick=quick)
    parts = [rows[(rows["scene_name"] == s) & (rows["mode"] == m)].sort_values("seed") for s, m in _groups(rows)]
    out = pd.concat(parts) if parts else rows.iloc[:0]
    frame = pd.DataFrame({"scene": out["scene_name"], "mode": out["mode"], "seed": out["seed"].astype(int)})
    for column in SEED_COLUMNS:
        frame[column] = out[column] if column in out.columns else np.nan
    return frame.reset_index(drop=True)


def noise_values(table: pd.DataFrame, *, scene="lab", mode: str = "paper", quick: bool | None = False) -> pd.DataFrame:
    """The per-seed figures of the noise series, one row per (figure, noise level, seed).

    Figures: the focus stage's ``median_abs_rel_depth_error_105mm_held_out`` and
    ``found_fraction_105mm_held_out`` (the 105 mm search at the distances the calibration
    was not fitted on), and the map's ``field_mean_abs_rel_error`` and ``coverage`` on
    ``scene`` in ``mode``.

    Returns
    -------
    pandas.DataFrame
        Columns ``stage``, ``figure``, ``noise_sigma`` (grey levels), ``seed``, ``value``;
        sorted by figure, noise and seed.
    """
    tidy = tidy_table(table)
    records = []
    for stage, figure in _NOISE_FIGURES:
        rows = select_rows(tidy, stage=stage, scene=scene, mode=mode if stage == "reconstruct" else None, quick=quick)
        for noise, seed, value in zip(rows["noise_sigma"].astype(float), rows["seed"], _numbers(rows, figure)):
            records.append({"stage": stage, "figure": figure, "noise_sigma": noise, "seed": int(seed), "value": value})
    frame = pd.DataFrame(records, columns=["stage", "figure", "noise_sigma", "seed", "value"])
    order = {f: k for k, (_, f) in enumerate(_NOISE_FIGURES)}
    return frame.sort_values(["figure", "noise_sigma", "seed"], key=lambda c: c.map(order) if c.name == "figure"
                             else c).reset_index(drop=True)


def noise_series(table: pd.DataFrame, *, scene="lab", mode: str = "paper", quick: bool | None = False) -> pd.DataFrame:
    """The noise series summarised over seeds: per figure and noise level, the median and spread.

    Returns
    -------
    pandas.DataFrame
        Columns ``stage``, ``figure``, ``noise_sigma``, ``seeds`` (with a value), ``median``,
        ``q25``, ``q75``, ``min``, ``max`` (of the per-seed values of :func:`noise_values`).
    """
    values = noise_values(table, scene=scene, mode=mode, quick=quick)
    records = []
    for (stage, figure, noise), group in values.groupby(["stage", "figure", "noise_sigma"], sort=False):
        v = group["value"].to_numpy(float)
        v = v[np.isfinite(v)]
        stats = (np.percentile(v, [50, 25, 75]).tolist() + [v.min(), v.max()]) if v.size else [math.nan] * 5
        records.append({"stage": stage, "figure": figure, "noise_sigma": float(noise), "seeds": int(v.size),
                        **dict(zip(("median", "q25", "q75", "min", "max"), map(float, stats)))})
    return pd.DataFrame(records, columns=["stage", "figure", "noise_sigma", "seeds", "median", "q25", "q75", "min",
                                          "max"])


def stop_category(reason) -> str:
    """A stop reason without its details: the text before the first ':' (``no target left: ...``)."""
    if not isinstance(reason, str) or not reason:
        return "none"
    return reason.split(":", 1)[0].strip()


def _failure_row(rows: pd.DataFrame, failed: int) -> dict:
    success = rows["first_fixation.success"] if "first_fixation.success" in rows else pd.Series(dtype=object)
    patch = _numbers(rows, "first_patch.patch_valid_fraction")
    stops = pd.Series([stop_category(r) for r in rows.get("stop_reason", [])], dtype=object).value_counts()
    n = len(rows)
    return {"runs": n, "failed_tasks": failed,
            "first_fixation_failed": float(np.mean([v is not True for v in success])) if n else math.nan,
            "first_patch_empty": float(np.mean(~(patch > 0))) if n else math.nan,
            "all_fixations_succeeded": float(np.mean(_numbers(rows, "successful_fixations")
                                                     == _numbers(rows, "fixations_requested"))) if n else math.nan,
            "stop_reasons": "; ".join(f"{k}: {v}" for k, v in sorted(stops.items(), key=lambda kv: (-kv[1], kv[0])))}


def stage_failures(table: pd.DataFrame, failures: pd.DataFrame | None = None, *, noise_sigma: float = 1.0,
                   quick: bool | None = False) -> pd.DataFrame:
    """Which stage fails where: per scene and mode, the shares of runs that failed at each stage.

    Parameters
    ----------
    table : pandas.DataFrame
        The sweep's table (tidied or not).
    failures : pandas.DataFrame, optional
        The failed tasks (:func:`read_sweep_failures`); counted per group.
    noise_sigma : float
        Grey levels of sensor noise of the rows summarised.
    quick : bool or None
        The quick tasks instead of the full ones (None: both).

    Returns
    -------
    pandas.DataFrame
        One row per (scene, mode) of the reconstruct stage, then one for the focus stage
        (scene ``calibration rig``): ``runs`` (finished tasks), ``failed_tasks`` (tasks
        that raised), ``first_fixation_failed`` (share of runs whose first fixation did
        not succeed), ``first_patch_empty`` (share whose first patch has no valid pixel),
        ``all_fixations_succeeded``, ``stop_reasons`` (counted, details left out: see
        :func:`stop_category`) and, for the focus stage, ``focus_searches_missed`` (mean
        share of the 105 mm held-out searches that found no peak).
    """
    tidy = tidy_table(table)
    failures = failures if failures is not None else pd.DataFrame(columns=[*_PARAMETERS, "scene_name"])
    failed = failures[np.isclose(failures["noise_sigma"].astype(float), noise_sigma)] if len(failures) else failures
    if quick is not None and len(failed):
        failed = failed[failed["quick"] == bool(quick)]
    rows = select_rows(tidy, stage="reconstruct", noise_sigma=noise_sigma, quick=quick)
    keys = list(dict.fromkeys(_groups(rows) + [(s, m) for s, m, st in zip(failed.get("scene_name", []),
                                                                           failed.get("mode", []),
                                                                           failed.get("stage", []))
                                               if st == "reconstruct"]))
    records = []
    for scene, mode in keys:
        group = rows[(rows["scene_name"] == scene) & (rows["mode"] == mode)]
        n_failed = int(((failed["stage"] == "reconstruct") & (failed["scene_name"] == scene)
                        & (failed["mode"] == mode)).sum()) if len(failed) else 0
        records.append({"stage": "reconstruct", "scene": scene, "mode": mode, **_failure_row(group, n_failed)})
    focus = select_rows(tidy, stage="focus", noise_sigma=noise_sigma, quick=quick)
    if len(focus) or (len(failed) and (failed["stage"] == "focus").any()):
        n_failed = int((failed["stage"] == "focus").sum()) if len(failed) else 0
        missed = 1.0 - _numbers(focus, "found_fraction_105mm_held_out")
        records.append({"stage": "focus", "scene": "calibration rig", "mode": "", "runs": len(focus),
                        "failed_tasks": n_failed, "focus_searches_missed": _median(missed) if len(focus) else math.nan})
    columns = ["stage", "scene", "mode", "runs", "failed_tasks", "first_fixation_failed", "first_patch_empty",
               "all_fixations_succeeded", "stop_reasons", "focus_searches_missed"]
    return pd.DataFrame(records, columns=columns)


# ---------------------------------------------------------------------- k of N
@dataclass(frozen=True)
class KOfN:
    """On how many seeds a claim holds, and how it fails on the others.

    Attributes
    ----------
    k, n : int
        Seeds on which the claim holds; seeds of the selection (finished and failed tasks).
    holding : tuple of int
        The seeds on which it holds.
    below_floor : tuple of int
        Seeds whose value meets the threshold but whose coverage is below the floor.
    missing : tuple of int
        Seeds whose task finished without the figure (e.g. no first patch): not holding.
    failed_tasks : tuple of int
        Seeds whose task raised: not holding.
    reference_holds : bool or None
        Whether it holds for the reference seed (seed 0, that of the single-run
        notebooks); None when that seed is not in the table.
    median, worst : float or None
        Of the numeric values over the seeds with one (worst: farthest on the failing side
        of the threshold); None for a claim on text or bools.
    worst_seed : int or None
    quick : bool
        Whether quick rows (held to the claim's quick criterion) were counted.
    reference_seed : int
        The seed :attr:`reference_holds` is about.
    """

    k: int
    n: int
    holding: tuple = ()
    below_floor: tuple = ()
    missing: tuple = ()
    failed_tasks: tuple = ()
    reference_holds: bool | None = None
    median: float | None = None
    worst: float | None = None
    worst_seed: int | None = None
    quick: bool = False
    reference_seed: int = 0

    @property
    def holds_for_reference_only(self) -> bool:
        """True when it holds for the reference seed but not for most seeds (k <= N / 2)."""
        return bool(self.reference_holds) and 2 * self.k <= self.n

    def describe(self) -> str:
        """``"17 of 20"``."""
        return f"{self.k} of {self.n}"


def _present(value) -> bool:
    if value is None:
        return False
    if isinstance(value, float) and math.isnan(value):
        return False
    return not (isinstance(value, str) and value == "")


def _compare(value, comparison: str, threshold) -> bool:
    if not _present(value):
        return False
    if isinstance(threshold, (int, float)) and not isinstance(threshold, bool) and not isinstance(value, bool):
        value = _number(value)
    try:
        return bool(COMPARISONS[comparison](value, threshold))
    except TypeError:
        return False


def _criterion(claim, quick: bool) -> tuple:
    source = dict(getattr(claim, "quick", None) or {}) if quick else {}
    return source.get("threshold", claim.threshold), source.get("coverage_min", getattr(claim, "coverage_min", None))


def _worst_of(values: np.ndarray, seeds: np.ndarray, comparison: str, threshold) -> tuple:
    """(median, worst, worst seed) of numeric values; worst is on the failing side of the threshold."""
    finite = np.isfinite(values)
    if not finite.any() or isinstance(threshold, (bool, str)):
        return None, None, None
    badness = {"<=": values, "<": values, ">=": -values, ">": -values}.get(comparison, np.abs(values - float(threshold)))
    index = np.flatnonzero(finite)[np.argmax(badness[finite])]
    return float(np.median(values[finite])), float(values[index]), int(seeds[index])


def _selection(claim, overrides: dict) -> dict:
    sweep = getattr(claim, "sweep", None)
    if not isinstance(sweep, dict) or "stage" not in sweep or "column" not in sweep:
        raise ValueError(f"claim {getattr(claim, 'metric', claim)!r} has no sweep selector "
                         "(a dict with at least 'stage' and 'column')")
    if getattr(claim, "coverage_min", None) is not None and not sweep.get("coverage_column"):
        raise ValueError(f"claim {claim.metric!r} has a coverage floor; its sweep selector needs coverage_column")
    return {**sweep, **{k: v for k, v in overrides.items() if v is not None}}


def claim_k_of_n(claim, table: pd.DataFrame, *, failures: pd.DataFrame | None = None, scene="lab", mode=None,
                 noise_sigma: float = 1.0, quick: bool | None = False, reference_seed: int = 0) -> KOfN:
    """Count the seeds on which a claim's criterion holds in a sweep's table.

    Each seed's row is held to the claim's threshold (``comparison``, ``threshold``)
    and, where the claim has one, to its coverage floor (``coverage_min`` on the
    selector's ``coverage_column``), as the report holds the single run to them. A seed
    whose row lacks the figure, or whose task failed, does not hold.

    Parameters
    ----------
    claim : object
        Claim-like (:class:`vsrlib.study.reproduce.Claim`): ``metric``, ``comparison``,
        ``threshold``, ``coverage_min`` (or None), ``quick`` (dict, the quick criterion)
        and ``sweep``, the selector: ``stage`` and ``column`` (the table's figure),
        optionally ``mode``, ``coverage_column``, ``fixations`` and ``scan`` (the ablation's).
    table : pandas.DataFrame
        The sweep's table.
    failures : pandas.DataFrame, optional
        The failed tasks (:func:`read_sweep_failures`).
    scene : str
        Scene name or path (ignored by the focus stage); default the lab scene.
    mode : str, optional
        Overrides the selector's mode (the report's per-scene table).
    noise_sigma : float
        Grey levels of sensor noise.
    quick : bool or None
        Use the quick tasks' rows instead of the full ones (None: both); a quick row is
        held to the claim's quick criterion where it has one.
    reference_seed : int
        The seed of the single-run notebooks (for :attr:`KOfN.reference_holds`).

    Raises
    ------
    ValueError
        No selector, a coverage floor without ``coverage_column``, a column not in the
        table, or more than one row for a seed (the selector must then name
        ``fixations``).
    """
    sel = _selection(claim, {"mode": mode})
    rows = select_rows(tidy_table(table), stage=sel["stage"], scene=scene, mode=sel.get("mode"),
                       noise_sigma=noise_sigma, fixations=sel.get("fixations"), quick=quick,
                       scan=sel.get("scan", ABLATION_SCAN_DEFAULT)).sort_values("seed")
    for column in (sel["column"], sel.get("coverage_column")):
        if column and len(rows) and column not in rows.columns:
            raise ValueError(f"claim {claim.metric!r}: the sweep's table has no column {column!r}")
    if rows["seed"].duplicated().any():
        raise ValueError(f"claim {claim.metric!r}: the table has several rows for one seed of stage "
                         f"{sel['stage']!r}, scene {scene!r}, mode {sel.get('mode')!r}, noise {noise_sigma}: "
                         "add fixations = N to the claim's sweep selector")
    held, below, missing = [], [], []
    for _, row in rows.iterrows():
        value, seed = row.get(sel["column"]), int(row["seed"])
        threshold, floor = _criterion(claim, bool(row["quick"]))   # a quick row: the claim's quick criterion
        if not _present(value):
            missing.append(seed)
            continue
        meets = _compare(value, claim.comparison, threshold)
        covered = floor is None or _compare(row.get(sel["coverage_column"]), ">=", floor)
        if meets and covered:
            held.append(seed)
        elif meets:
            below.append(seed)
    failed = _failed_seeds(failures, sel, scene, noise_sigma, quick, set(rows["seed"].astype(int)))
    seeds = rows["seed"].to_numpy(int)
    threshold = claim.threshold
    values = _numbers(rows, sel["column"]) if not isinstance(threshold, (bool, str)) else np.full(len(rows), np.nan)
    median, worst, worst_seed = _worst_of(values, seeds, claim.comparison, threshold)
    known = set(seeds.tolist()) | set(failed)
    return KOfN(k=len(held), n=len(known), holding=tuple(held), below_floor=tuple(below), missing=tuple(missing),
                failed_tasks=tuple(failed), reference_holds=(reference_seed in held) if reference_seed in known else None,
                median=median, worst=worst, worst_seed=worst_seed, quick=bool(rows["quick"].any()),
                reference_seed=reference_seed)


def _failed_seeds(failures, sel: dict, scene, noise_sigma: float, quick: bool, finished: set) -> list:
    """Seeds of the selection whose task failed (and has no finished row)."""
    if failures is None or not len(failures):
        return []
    f = failures[(failures["stage"] == sel["stage"])
                 & np.isclose(failures["noise_sigma"].astype(float), float(noise_sigma))]
    if quick is not None:
        f = f[f["quick"] == bool(quick)]
    if sel["stage"] != "focus":
        f = f[f["scene_name"] == _scene_name(scene)]
    if sel.get("mode") is not None:
        f = f[f["mode"] == sel["mode"]]
    return sorted({int(s) for s in f["seed"]} - finished)



# ----------------------------------------------------------- the notebook's figures
def table_overview(table: pd.DataFrame) -> pd.DataFrame:
    """What the table holds: rows and seeds per stage, scene, mode, noise level and quick flag.

    Returns
    -------
    pandas.DataFrame
        ``stage``, ``scene`` (name; blank for the focus stage), ``mode``, ``noise_sigma``,
        ``quick``, ``rows``, ``seeds`` (distinct), ``first_seed``, ``last_seed``.
    """
    tidy = tidy_table(table)
    keys = ["stage", "scene_name", "mode", "noise_sigma", "quick"]
    frame = tidy[keys + ["seed"]].astype({"mode": object}).fillna({"mode": ""})
    out = (frame.groupby(keys, sort=False, dropna=False)["seed"]
           .agg(rows="size", seeds="nunique", first_seed="min", last_seed="max").reset_index())
    return out.rename(columns={"scene_name": "scene"})


def _plain_number(value):
    if value is None or (isinstance(value, float) and math.isnan(value)) or value is pd.NA:
        return None
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    return float(value) if isinstance(value, (np.floating, float)) else value


def robustness_metrics(table: pd.DataFrame, failures: pd.DataFrame | None = None, *, noise_sigma: float = 1.0,
                       quick: bool | None = False) -> dict:
    """The figures of merit of the robustness notebook (``metrics.json``), from the summaries here.

    Returns
    -------
    dict
        ``rows_read`` (rows of the table), ``failed_tasks``, ``rows_by_stage``;
        ``by_scene[scene][mode]``: every column of :func:`seed_summary` and, from
        :func:`stage_failures`, ``first_fixation_failed``, ``first_patch_empty``,
        ``failed_tasks`` and ``stop_reasons``; ``noise_series[figure][noise]``: the
        median, min and max over seeds and the seeds (noise as ``"0"``, ``"1"``, ... grey
        levels). Missing values are None.
    """
    tidy = tidy_table(table)
    summary = seed_summary(tidy, noise_sigma=noise_sigma, quick=quick)
    stages = stage_failures(tidy, failures, noise_sigma=noise_sigma, quick=quick)
    by_scene: dict = {}
    for record in summary.to_dict("records"):
        entry = {k: _plain_number(v) for k, v in record.items() if k not in ("scene", "mode")}
        by_scene.setdefault(record["scene"], {})[record["mode"]] = entry
    for record in stages[stages["stage"] == "reconstruct"].to_dict("records"):
        entry = by_scene.setdefault(record["scene"], {}).setdefault(record["mode"], {})
        entry.update({k: _plain_number(record[k]) for k in ("first_fixation_failed", "first_patch_empty",
                                                             "failed_tasks")}, stop_reasons=record["stop_reasons"])
    series: dict = {}
    for record in noise_series(tidy, quick=quick).to_dict("records"):
        series.setdefault(record["figure"], {})[f"{record['noise_sigma']:g}"] = {
            k: _plain_number(record[k]) for k in ("median", "min", "max", "seeds")}
    return {"rows_read": int(len(tidy)), "failed_tasks": int(len(failures)) if failures is not None else 0,
            "rows_by_stage": {str(k): int(v) for k, v in tidy["stage"].value_counts().sort_index().items()},
            "by_scene": by_scene, "noise_series": series}
