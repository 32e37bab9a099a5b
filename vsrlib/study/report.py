"""The report ``results/README.md``: the paper's claims beside what the notebooks measured.

:func:`write_report` (called by :func:`vsrlib.study.reproduce.reproduce` after the
notebooks ran, or on its own from the committed ``metrics.json`` files) writes, from the
reproduction config (:func:`vsrlib.study.reproduce.load_config`) and each notebook's
``results/<notebook>/metrics.json``:

* the measured claims, each checked by :func:`evaluate_claim` (its threshold and, for a
  claim with a coverage, the floor on the fraction it was measured over; a quick run
  uses the claim's quick criterion, :func:`claim_criterion`);
* beside each claim with a sweep selector, on how many seeds of the lab scene its
  criterion holds in the sweep's table (:func:`sweep_claim_counts`), and a second table
  with the claims that make sense on any scene, per scene and mode of the sweep
  (:func:`gallery_claim_counts`); when the table is missing the report says so;
* per scene of the sweep, whether the abstract's claim holds, from the ablation
  notebook's ``gallery`` entry (:func:`vsrlib.evaluate.ablation_sweep.gallery_claim_text`);
* the set-up facts, in their own table (true by construction, not evidence);
* per notebook, its parameters, figures and every metric.

Nothing in it is typed by hand except the paper's statements and section numbers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING

from vsrlib.common.files import atomic_write_text
from vsrlib.evaluate import sweep_summary
from vsrlib.evaluate.ablation_sweep import gallery_claim_text
from vsrlib.evaluate.sweep_summary import COMPARISONS

if TYPE_CHECKING:   # the config's classes, for annotations only (reproduce imports this module)
    from vsrlib.study.reproduce import Claim, Config, Fact, NotebookSpec

__all__ = ["COMPARISONS", "FIXATIONS_CLAIM", "claim_criterion", "evaluate_claim", "load_sweep",
           "sweep_claim_counts", "gallery_claim_counts", "gallery_limits", "write_report"]

FIXATIONS_CLAIM = SimpleNamespace(
    statement="the run made every fixation it was asked for, each successful", metric="all_fixations_succeeded", comparison="==",
    threshold=True, coverage_min=None, quick={},
    sweep={"stage": "reconstruct", "column": "all_fixations_succeeded", "gallery_modes": ["paper", "full_grid"]})
"""The any-scene check that is not a claim of the config: ``successful_fixations == fixations_requested``."""


def _lookup(metrics: dict, key: str):
    value = metrics
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            raise KeyError(key)
        value = value[part]
    return value


def _measured(metrics: dict | None, key: str):
    """The value of a (dotted) metric, None when absent or null."""
    if metrics is None or not key:
        return None
    try:
        return _lookup(metrics, key)
    except KeyError:
        return None


def _compare(value, comparison: str, threshold):
    """True/False, or None when the two cannot be compared."""
    if value is None:
        return None
    try:
        return bool(COMPARISONS[comparison](value, threshold))
    except TypeError:
        return None


def claim_criterion(claim: Claim, metrics: dict | None) -> tuple[object, object, bool]:
    """(threshold, coverage floor, quick) that apply to a claim given a notebook's metrics.

    A quick run (``metrics["quick"]`` true) uses the claim's ``quick`` criterion where it
    has one; the floor is None for a claim without a coverage.
    """
    quick = bool(metrics and metrics.get("quick") is True and claim.quick)
    source = claim.quick if quick else {}
    return (source.get("threshold", claim.threshold), source.get("coverage_min", claim.coverage_min), quick)


def evaluate_claim(claim: Claim, metrics: dict | None):
    """(measured value, holds) of a claim; holds is None when it cannot be decided.

    A claim with a coverage holds only when its value meets the threshold *and* the
    fraction it was measured over (``coverage_metric``) meets its floor, so that an
    error cannot look better by keeping less.
    """
    value = _measured(metrics, claim.metric)
    threshold, floor, _ = claim_criterion(claim, metrics)
    holds = _compare(value, claim.comparison, threshold)
    if holds is None or not claim.coverage_metric:
        return value, holds
    coverage = _measured(metrics, claim.coverage_metric)
    covered = _compare(coverage, ">=", floor)
    if covered is None:
        return value, None
    return value, holds and covered


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g}"
    if value is None:
        return "—"
    if isinstance(value, (list, dict)):
        text = json.dumps(value)
        return text if len(text) <= 60 else text[:57] + "..."
    return str(value)


def _flatten(d: dict, prefix: str = "") -> list:
    out = []
    for k in sorted(d):
        v = d[k]
        if isinstance(v, dict) and v:
            out.extend(_flatten(v, f"{prefix}{k}."))
        else:
            out.append((f"{prefix}{k}", v))
    return out


def _cell(text) -> str:
    """Text safe inside a markdown table cell."""
    return str(text).replace("|", "\\|").replace("\n", " ")


PARAMETERS_FILE = "parameters.json"
"""Written by the runner beside ``metrics.json``: the parameters papermill gave the notebook."""


def _parameters_used(folder: Path) -> dict | None:
    """The parameters a notebook was run with (``parameters.json``), None when it has none.

    The runner writes that file and it is committed, so the report says the same on a
    fresh checkout as where the notebooks ran (the executed ``.ipynb`` is not committed).
    """
    try:
        params = json.loads((folder / PARAMETERS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return params if isinstance(params, dict) else None


def _read_metrics(folder: Path):
    try:
        return json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None


def _figure_link(results: Path, notebook: str, figure: str) -> str:
    if not figure:
        return ""
    return f"[{figure}]({notebook}/{figure})" if (results / notebook / figure).is_file() else f"{figure} (missing)"


def _claim_row(claim: Claim, metrics: dict | None, results: Path, swept: str) -> tuple[str, bool | None]:
    """One markdown row of the claims table, and whether the claim holds (``swept``: its k of N cell)."""
    value, holds = evaluate_claim(claim, metrics)
    status = {True: "yes", False: "**no**", None: "not measured"}[holds]
    if holds is None and value is not None:
        status = "undecidable"
    threshold, floor, quick = claim_criterion(claim, metrics)
    measured = f"`{claim.metric}` = {_fmt(value)}" if value is not None else f"`{claim.metric}`: —"
    over = claim.measured_over
    criterion = f"{claim.comparison} {_fmt(threshold)}"
    if claim.coverage_metric:
        over += f"; `{claim.coverage_metric}` = {_fmt(_measured(metrics, claim.coverage_metric))}"
        criterion += f", coverage >= {_fmt(floor)}"
    if quick:
        criterion += " (quick run)"
    cells = (claim.section, claim.statement, claim.kind, measured, over, criterion, status, swept,
             _figure_link(results, claim.notebook, claim.figure))
    return "| " + " | ".join(_cell(x) for x in cells) + " |", holds


def _fact_row(fact: Fact, metrics: dict | None, results: Path) -> str:
    """One markdown row of the set-up facts table."""
    values = [(key, _measured(metrics, key)) for key in fact.metrics]
    value = ", ".join(f"`{key}` = {_fmt(v)}" for key, v in values)
    if fact.comparison:
        state = {True: "as described", False: "**not as described**", None: "not measured"}[
            _compare(values[0][1], fact.comparison, fact.threshold)]
        value += f" ({fact.comparison} {_fmt(fact.threshold)}: {state})"
    cells = (fact.section, fact.statement, value, fact.set_by, _figure_link(results, fact.notebook, fact.figure))
    return "| " + " | ".join(_cell(x) for x in cells) + " |"


def _claims_section(config: Config, metrics: dict, results: Path, counts: list) -> list:
    rows = [_claim_row(c, metrics.get(c.notebook), results, cell) for c, cell in zip(config.claims, counts)]
    held = sum(1 for _, holds in rows if holds)
    failed = sum(1 for _, holds in rows if holds is False)
    lines = [
        f"## Measured claims ({len(rows)}: {held} hold, {failed} do not, {len(rows) - held - failed} not decided)",
        "",
        "Each claim is checked against ground truth by evaluation code (`vsrlib.evaluate`), never by the "
        "observer's own flags. An accuracy claim names the fraction it was measured over and holds only "
        "when that fraction meets its floor too. A quick run (the tests' mode) is checked against the "
        "claim's quick criterion where it has one. \"holds in k of N\" counts the seeds of the lab scene in "
        "the sweep's table on which the same criterion holds (the single run above is seed "
        f"{config.sweep.reference_seed if config.sweep else 0}).",
        "",
        "| paper (section) | statement | kind | measured | measured over | criterion | holds | "
        "holds in k of N (lab seeds) | figure |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [row for row, _ in rows]
    return lines + [""]


def _facts_section(config: Config, metrics: dict, results: Path) -> list:
    if not config.facts:
        return []
    lines = [
        f"## Set-up facts ({len(config.facts)}; not claims)",
        "",
        "How the scene and the head were built, and figures fixed by the set-up (a search's cap): true by "
        "construction, so they are shown with their values but are not evidence for the paper.",
        "",
        "| paper (section) | set-up fact | value | set by | figure |",
        "|---|---|---|---|---|",
    ]
    lines += [_fact_row(f, metrics.get(f.notebook), results) for f in config.facts]
    return lines + [""]


# -------------------------------------------------------------- the sweep's counts
def load_sweep(config: Config):
    """(table, failures, why missing) of the config's sweep; the frames are None when it is missing.

    The reason is ``"no [sweep] table in <config>"`` or ``"no sweep table: run make sweep
    (<path> is missing)"``.
    """
    if config.sweep is None:
        return None, None, f"no [sweep] table in {config.source.name}"
    path = config.sweep.table
    if not path.is_file():
        return None, None, f"no sweep table: run `make sweep` ({_display_path(path)} is missing)"
    return sweep_summary.read_sweep_table(path), sweep_summary.read_sweep_failures(path), ""


def _display_path(path: Path) -> str:
    from vsrlib.study.reproduce import REPO_ROOT

    path = Path(path)
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)


def _count(claim, table, failures, spec, *, scene=None, mode=None, quick=False):
    """A claim's KOfN on the sweep, or the text of why it cannot be counted."""
    try:
        return sweep_summary.claim_k_of_n(claim, table, failures=failures, scene=scene or spec.scene, mode=mode,
                                          noise_sigma=spec.noise_sigma, quick=quick,
                                          reference_seed=spec.reference_seed)
    except ValueError as e:
        return f"undecidable: {e}"


def _lab_counts(config: Config, table, failures, quick=False) -> list:
    """Per claim: a KOfN, or the text of the report's cell (not swept, no table)."""
    out = []
    for claim in config.claims:
        if not claim.sweep:
            out.append("not swept" + (f": {claim.not_swept}" if claim.not_swept else ""))
        elif table is None:
            out.append("no sweep table" if config.sweep is not None else "no [sweep] in the config")
        else:
            out.append(_count(claim, table, failures, config.sweep, quick=quick))
    return out


def _count_cell(count, *, with_values: bool = False) -> str:
    """``17 of 20`` with what failed where; ``**7 of 20: holds for seed 0, not for most seeds**``."""
    if isinstance(count, str):
        return count
    if count.n == 0:
        return "no rows in the sweep yet"
    text = count.describe()
    notes = [f"{len(seeds)} {what}" for seeds, what in ((count.below_floor, "below the coverage floor"),
                                                        (count.missing, "without the figure"),
                                                        (count.failed_tasks, "failed task(s)")) if seeds]
    if notes:
        text += f" ({', '.join(notes)})"
    if count.holds_for_reference_only:
        text = f"**{text}: holds for seed {count.reference_seed}, not for most seeds**"
    if with_values and count.median is not None:
        text += f"; median {_fmt(count.median)}, worst {_fmt(count.worst)} (seed {count.worst_seed})"
    return text


def sweep_claim_counts(config: Config, table, failures=None, *, quick: bool | None = False):
    """The claims counted on the lab scene's seeds: one row per claim of the config.

    ``quick`` selects the sweep's rows as :func:`vsrlib.evaluate.sweep_summary.claim_k_of_n`
    does (the report counts the full rows).

    Returns
    -------
    pandas.DataFrame
        ``section``, ``notebook``, ``metric``, ``column`` (the sweep's), ``k``, ``n``,
        ``holds_for_seed_0`` (the reference seed), ``median``, ``worst``, ``worst_seed``
        and ``note`` (why not counted, or what failed where).
    """
    import pandas as pd

    records = []
    for claim, count in zip(config.claims, _lab_counts(config, table, failures, quick)):
        row = {"section": claim.section, "notebook": claim.notebook, "metric": claim.metric,
               "column": claim.sweep.get("column", ""), "k": None, "n": None, "holds_for_seed_0": None,
               "median": None, "worst": None, "worst_seed": None, "note": _count_cell(count)}
        if not isinstance(count, str):
            row.update(k=count.k, n=count.n, holds_for_seed_0=count.reference_holds, median=count.median,
                       worst=count.worst, worst_seed=count.worst_seed)
        records.append(row)
    return pd.DataFrame(records).astype({"k": "Int64", "n": "Int64", "worst_seed": "Int64"})


def _gallery_claims(config: Config) -> list:
    return [c for c in config.claims if c.sweep.get("gallery_modes")] + [FIXATIONS_CLAIM]


def _criterion_text(claim) -> str:
    text = f"`{claim.sweep['column']}` {claim.comparison} {_fmt(claim.threshold)}"
    if claim.coverage_min is not None:
        text += f", `{claim.sweep['coverage_column']}` >= {_fmt(claim.coverage_min)}"
    return text


def _gallery_counts(config: Config, table, failures, quick=False) -> list:
    """[(scene, mode, {criterion text: KOfN or text})] for every scene and mode of the reconstruct rows."""
    rows = sweep_summary.seed_rows(table, noise_sigma=config.sweep.noise_sigma, quick=quick)
    groups = list(dict.fromkeys(zip(rows["scene"], rows["mode"])))
    out = []
    for scene, mode in groups:
        cells = {}
        for claim in _gallery_claims(config):
            cells[_criterion_text(claim)] = (_count(claim, table, failures, config.sweep, scene=scene, mode=mode,
                                                    quick=quick)
                                             if mode in claim.sweep["gallery_modes"] else "—")
        out.append((scene, mode, cells))
    return out


def gallery_claim_counts(config: Config, table, failures=None, *, quick: bool | None = False):
    """The claims that make sense on any scene, counted per scene and mode of the sweep.

    The claims with ``gallery_modes`` in their selector, and :data:`FIXATIONS_CLAIM`;
    ``quick`` as in :func:`sweep_claim_counts`.

    Returns
    -------
    pandas.DataFrame
        ``scene``, ``mode``, ``criterion``, ``k``, ``n``, ``holds_for_seed_0``,
        ``median``, ``worst``, ``worst_seed`` (None where the claim is not checked in
        that mode).
    """
    import pandas as pd

    records = []
    for scene, mode, cells in _gallery_counts(config, table, failures, quick) if config.sweep else []:
        for criterion, count in cells.items():
            c = count if not isinstance(count, str) else None
            records.append({"scene": scene, "mode": mode, "criterion": criterion, "k": c and c.k, "n": c and c.n,
                            "holds_for_seed_0": c and c.reference_holds, "median": c and c.median,
                            "worst": c and c.worst, "worst_seed": c and c.worst_seed})
    return pd.DataFrame(records, columns=["scene", "mode", "criterion", "k", "n", "holds_for_seed_0", "median",
                                          "worst", "worst_seed"]).astype({"k": "Int64", "n": "Int64",
                                                                          "worst_seed": "Int64"})


def gallery_limits(config: Config) -> dict:
    """``{sweep column: threshold}`` of the any-scene claims (reference lines for the figures)."""
    return {c.sweep["column"]: c.threshold for c in _gallery_claims(config)
            if not isinstance(c.threshold, bool)}


def _sweep_notes(config: Config, counts: list, missing: str) -> list:
    """A plain sentence on the claims that hold for seed 0 but not for most seeds."""
    if missing:
        return [f"Holds in k of N: {missing}.", ""] if config.sweep is not None else []
    only = [(c, n) for c, n in zip(config.claims, counts) if not isinstance(n, str) and n.holds_for_reference_only]
    if not only:
        return ["No claim counted on the sweep holds for seed 0 but not for most seeds.", ""]
    lines = ["**Claims that hold for seed 0 (the single run above) but not for most seeds of the lab scene:**", ""]
    lines += [f"- {c.section}: `{c.metric}` {c.comparison} {_fmt(c.threshold)}: holds on {n.describe()} seeds"
              + (f" (median {_fmt(n.median)}, worst {_fmt(n.worst)} at seed {n.worst_seed})"
                 if n.median is not None else "") for c, n in only]
    return lines + [""]


def _gallery_section(config: Config, table, failures, missing: str) -> list:
    if config.sweep is None:
        return []
    lines = ["## The claims on every scene of the sweep", ""]
    if missing:
        return lines + [f"{missing[0].upper()}{missing[1:]}.", ""]
    counts = _gallery_counts(config, table, failures)
    if not counts:
        return lines + ["The sweep's table has no reconstruct rows yet.", ""]
    criteria = list(counts[0][2])
    lines += [f"Per scene and mode, at noise {_fmt(config.sweep.noise_sigma)}: on how many seeds each criterion "
              "holds, the median and the worst seed's value. The criteria are the claims' own (with their "
              "coverage floors); \"—\": not checked in that mode.", "",
              "| scene | mode | " + " | ".join(_cell(c) for c in criteria) + " |",
              "|---|---|" + "---|" * len(criteria)]
    flagged = []
    for scene, mode, cells in counts:
        lines.append(f"| {scene} | {mode} | " + " | ".join(_cell(_count_cell(cells[c], with_values=True))
                                                        for c in criteria) + " |")
        flagged += [f"{scene} / {mode}: {c} ({cells[c].describe()})" for c in criteria
                    if not isinstance(cells[c], str) and cells[c].holds_for_reference_only]
    lines.append("")
    if flagged:
        lines += ["**Holds for seed 0 but not for most seeds:** " + "; ".join(flagged) + ".", ""]
    return lines


_FUTURE_FIGURES = (("coverage", "coverage", "pct"), ("field_mean_abs_rel_error", "mean error", "pct3"),
                   ("field_gross_error_fraction", "gross", "pct3"), ("frames_per_fixation", "frames/fixation", "f1"))


def _figure_text(value, how: str) -> str:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        return "—"
    return {"pct": f"{value:.1%}", "pct3": f"{value:.3%}", "f1": f"{value:.1f}"}[how]


def _future_run_cell(m: dict | None, variant: str) -> str:
    """The variant beside the paper's run of the same scan: each figure as paper -> variant."""
    runs = (m or {}).get("variants", {})
    if not variant:
        return "—"
    if variant not in runs or "paper" not in runs:
        return "not measured (run the notebook)"
    p, v = runs["paper"], runs[variant]
    parts = [f"{label} {_figure_text(p.get(key), how)} → {_figure_text(v.get(key), how)}"
             for key, label, how in _FUTURE_FIGURES]
    reach = v.get("fixations_to_reach_paper")
    parts.append(f"the paper's coverage reached after {reach} fixation(s)" if reach
                 else f"the paper's coverage not reached in {m.get('fixations')} fixations")
    return "; ".join(parts)


def _future_sweep_cell(m: dict | None, key: str) -> str:
    """Per scene, the sweep's medians of the variant against the reference (coverage, mean error, reach).

    ``m[key]`` holds ``"scene.value"`` entries; the variant's carries ``paired_seeds`` (the
    reference's has none), else the reference is the first of the scene (metrics files sort
    their keys, so the order alone cannot tell).
    """
    rows = (m or {}).get(key) if key else None
    if not key:
        return "—"
    if not rows:
        return "no rows of the variant in the sweep's table"
    by_scene: dict = {}
    for name, figures in rows.items():
        scene, value = name.split(".", 1)
        by_scene.setdefault(scene, []).append((value, figures))
    parts = []
    for scene, values in by_scene.items():
        if len(values) == 2 and values[0][1].get("paired_seeds") is not None \
                and values[1][1].get("paired_seeds") is None:
            values = values[::-1]
        (_, ref), (_, var) = values[0], values[-1]
        text = (f"{scene}: coverage {_figure_text(ref.get('coverage'), 'pct')} → "
                f"{_figure_text(var.get('coverage'), 'pct')}, error "
                f"{_figure_text(ref.get('field_mean_abs_rel_error'), 'pct3')} → "
                f"{_figure_text(var.get('field_mean_abs_rel_error'), 'pct3')} ({var.get('seeds', 0)} seeds")
        if var.get("reached_reference") is not None:
            reach = var.get("fixations_to_reference")
            text += (f"; the reference's coverage reached on {var['reached_reference']} of {var.get('paired_seeds', 0)}"
                     + (f", median fixation {reach:g}" if isinstance(reach, (int, float)) and math.isfinite(reach)
                        else ""))
        parts.append(text + ")")
    return "; ".join(parts)


def _future_work_section(config: Config, metrics: dict) -> list:
    """The paper's future work: what it says, what was built, what it measured (notebook and sweep)."""
    if not config.future_work:
        return []
    lines = ["## The paper's future work", "",
             "Each item the paper left for later, what this reproduction built, and what it measured: on the same "
             "scan as the paper's loop (paper → extension, against ground truth), and on the sweep's seeds of every "
             "gallery scene (median, the reference → the extension; the reference is the paper's version, or for an "
             "extension of the full-grid mode that mode without it).", "",
             "| Section | The paper | Built | On the same scan | On the sweep |", "|---|---|---|---|---|"]
    for item in config.future_work:
        m = metrics.get(item.notebook)
        lines.append(f"| {item.section} | {_cell(item.statement)} | {_cell(item.built)} | "
                     f"{_cell(_future_run_cell(m, item.variant))} | {_cell(_future_sweep_cell(m, item.sweep))} |")
    return lines + [""]


def _notebook_section(name: str, spec: NotebookSpec, m: dict | None, folder: Path) -> list:
    lines = [f"### {name}", ""]
    if spec.description:
        lines += [spec.description, ""]
    if not spec.present:
        lines += [f"Not available yet: `{spec.path.name}` does not exist.", ""]
        if m is None:
            return lines
    if m is None:
        return lines + ["Not run yet (no `metrics.json`).", ""]
    used = _parameters_used(folder)
    if used is not None:
        # the executed notebook is a record of the run, written by `make reproduce` but not
        # committed (its outputs carry timings), so it is named, not linked
        lines += [f"Executed notebook: `{name}/{name}.ipynb` (written by `make reproduce`, not committed)", ""]
        if used:
            lines += ["Parameters: " + ", ".join(f"`{k} = {v!r}`" for k, v in sorted(used.items())), ""]
    figures = sorted(p.name for p in folder.glob("*.png"))
    if figures:
        lines += ["Figures: " + ", ".join(f"[{f}]({name}/{f})" for f in figures), ""]
    lines += ["| metric | value |", "|---|---|"]
    lines += [f"| `{k}` | {_cell(_fmt(v))} |" for k, v in _flatten(m)]
    return lines + [""]


def _ablation_gallery_section(metrics: dict) -> list:
    """The abstract's claim per scene of the sweep, from the ablation notebook's ``gallery`` entry."""
    lines = []
    for name, m in metrics.items():
        if not isinstance(m, dict) or not isinstance(m.get("gallery"), dict):
            continue
        lines += ["## The abstract's claim on every scene", "",
                  f"From notebook {name} on the sweep's ablation rows: per scene, on how many seeds the integrated "
                  "map covers more of the field within 1 % than every single cue over the same scan *and*, on the "
                  "cells it shares with each cue (at least 1 000), has a mean error no worse than that cue's; where "
                  "it does not, which part fails. The maps: paper mode and the full-grid extension, the single cues "
                  "revisiting paper mode's scan; and the integrated full mode (full grid with surface continuation), "
                  "the single cues revisiting its own scan.", "",
                  gallery_claim_text(m["gallery"]) if m["gallery"] else "No ablation rows in the sweep's table yet.",
                  ""]
    return lines


def write_report(config: Config, results) -> Path:
    """Write ``<results>/README.md``: the paper's claims beside the measured metrics.

    Generated from each notebook's ``metrics.json``, the config's claims and facts and,
    when the config has a ``[sweep]``, the sweep's table; the only hand-typed text is the
    paper's statements (and section numbers). The measured claims and the set-up facts
    are in separate tables; the claims counted on the sweep's seeds and scenes beside them.
    """
    results = Path(results)
    metrics = {n: _read_metrics(results / n) for n in config.notebooks}
    lines = [
        "# Results: the paper's claims against this reproduction",
        "",
        "Generated by `python -m vsrlib reproduce` from each notebook's `metrics.json` and the claims in "
        f"`{config.source.name}`; do not edit by hand. Paper: Abbott & Ahuja, \"Surface reconstruction by "
        "dynamic integration of focus, camera vergence, and stereo\", ICCV 1988.",
        "",
    ]
    table, failures, missing = load_sweep(config)
    counts = _lab_counts(config, table, failures)
    lines += _claims_section(config, metrics, results, [_count_cell(c) for c in counts])
    lines += _sweep_notes(config, counts, missing)
    lines += _gallery_section(config, table, failures, missing)
    lines += _ablation_gallery_section(metrics)
    lines += _facts_section(config, metrics, results)
    lines += _future_work_section(config, metrics)
    lines += ["## Notebooks", ""]
    for name, spec in config.notebooks.items():
        lines += _notebook_section(name, spec, metrics[name], results / name)
    path = results / "README.md"
    results.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
