"""The report ``results/README.md``: the paper's claims beside what the notebooks measured.

:func:`write_report` (called by :func:`vsrlib.study.reproduce.reproduce` after the
notebooks ran, or on its own from the committed ``metrics.json`` files) writes, from the
reproduction config (:func:`vsrlib.study.reproduce.load_config`) and each notebook's
``results/<notebook>/metrics.json``:

* the measured claims, each checked by :func:`evaluate_claim` (its threshold and, for a
  claim with a coverage, the floor on the fraction it was measured over; a quick run
  uses the claim's quick criterion, :func:`claim_criterion`);
* the set-up facts, in their own table (true by construction, not evidence);
* per notebook, its parameters, figures and every metric.

Nothing in it is typed by hand except the paper's statements and section numbers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

from vsrlib.common.files import atomic_write_text

if TYPE_CHECKING:   # the config's classes, for annotations only (reproduce imports this module)
    from vsrlib.study.reproduce import Claim, Config, Fact, NotebookSpec

COMPARISONS = {
    "==": lambda a, b: a == b, "!=": lambda a, b: a != b,
    "<=": lambda a, b: a <= b, "<": lambda a, b: a < b,
    ">=": lambda a, b: a >= b, ">": lambda a, b: a > b,
}
"""The comparisons a claim or a fact may use (``comparison`` in the config)."""

__all__ = ["COMPARISONS", "claim_criterion", "evaluate_claim", "write_report"]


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


def _parameters_used(executed: Path) -> dict:
    """Parameters papermill gave an executed notebook (OUT_DIR, a temporary path, left out)."""
    try:
        nb = json.loads(executed.read_text(encoding="utf-8"))
        params = dict(nb["metadata"]["papermill"]["parameters"])
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    params.pop("OUT_DIR", None)
    return params


def _read_metrics(folder: Path):
    try:
        return json.loads((folder / "metrics.json").read_text())
    except (OSError, ValueError):
        return None


def _figure_link(results: Path, notebook: str, figure: str) -> str:
    if not figure:
        return ""
    return f"[{figure}]({notebook}/{figure})" if (results / notebook / figure).is_file() else f"{figure} (missing)"


def _claim_row(claim: Claim, metrics: dict | None, results: Path) -> tuple[str, bool | None]:
    """One markdown row of the claims table, and whether the claim holds."""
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
    cells = (claim.section, claim.statement, claim.kind, measured, over, criterion, status,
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


def _claims_section(config: Config, metrics: dict, results: Path) -> list:
    rows = [_claim_row(c, metrics.get(c.notebook), results) for c in config.claims]
    held = sum(1 for _, holds in rows if holds)
    failed = sum(1 for _, holds in rows if holds is False)
    lines = [
        f"## Measured claims ({len(rows)}: {held} hold, {failed} do not, {len(rows) - held - failed} not decided)",
        "",
        "Each claim is checked against ground truth by evaluation code (`vsrlib.evaluate`), never by the "
        "observer's own flags. An accuracy claim names the fraction it was measured over and holds only "
        "when that fraction meets its floor too. A quick run (the tests' mode) is checked against the "
        "claim's quick criterion where it has one.",
        "",
        "| paper (section) | statement | kind | measured | measured over | criterion | holds | figure |",
        "|---|---|---|---|---|---|---|---|",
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
    executed = folder / f"{name}.ipynb"
    if executed.is_file():
        # the executed notebook is a record of the run, written by `make reproduce` but not
        # committed (its outputs carry timings), so it is named, not linked
        lines += [f"Executed notebook: `{name}/{name}.ipynb` (written by `make reproduce`, not committed)", ""]
        used = _parameters_used(executed)
        if used:
            lines += ["Parameters: " + ", ".join(f"`{k} = {v!r}`" for k, v in sorted(used.items())), ""]
    figures = sorted(p.name for p in folder.glob("*.png"))
    if figures:
        lines += ["Figures: " + ", ".join(f"[{f}]({name}/{f})" for f in figures), ""]
    lines += ["| metric | value |", "|---|---|"]
    lines += [f"| `{k}` | {_cell(_fmt(v))} |" for k, v in _flatten(m)]
    return lines + [""]


def write_report(config: Config, results) -> Path:
    """Write ``<results>/README.md``: the paper's claims beside the measured metrics.

    Generated from each notebook's ``metrics.json`` and the config's claims and facts;
    the only hand-typed text is the paper's statements (and section numbers). The
    measured claims and the set-up facts are in separate tables.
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
    lines += _claims_section(config, metrics, results)
    lines += _facts_section(config, metrics, results)
    lines += ["## Notebooks", ""]
    for name, spec in config.notebooks.items():
        lines += _notebook_section(name, spec, metrics[name], results / name)
    path = results / "README.md"
    results.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path
