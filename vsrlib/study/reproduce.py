"""Run the study's notebooks headless, in dependency order, and write the report.

``python -m vsrlib reproduce`` (what ``make reproduce`` calls) reads the reproduction
config ``notebooks/reproduce.toml``: one ``[notebooks.<name>]`` table per notebook,
a list of measured ``[[claims]]`` and a list of set-up ``[[facts]]``::

    [notebooks.03_fixation]
    path = "notebooks/03_fixation.ipynb"        # relative to the repository root
    parameters = { SEED = 0 }                   # the full run's parameters
    quick_parameters = { QUICK = true }         # added by --quick
    inputs = { FOCUS_CALIBRATION = "02_focus_search/focus_calibration.json" }
    outputs = ["metrics.json", "fixation_log.json"]

    [[claims]]                                  # measured against ground truth
    statement = "the seeded patch's depth error is at most 0.3 %"
    section = "6.3, Figure 8"
    notebook = "04_focus_grid_stereo"
    metric = "patch_mean_abs_rel_error"         # a key (dotted for nesting) of metrics.json
    comparison = "<="                           # one of == != <= < >= >
    threshold = 0.003
    kind = "accuracy"                           # accuracy | estimate | coverage | comparison
    measured_over = "the patch's valid pixels"
    coverage_metric = "patch_valid_fraction"    # accuracy: the fraction measured over ...
    coverage_min = 0.08                         # ... and its floor (part of the criterion)
    quick = { coverage_min = 0.05 }             # optional: the criterion of a quick run
    figure = "figure8_disparity.png"
    # optional: the same criterion on every seed of the sweep (see below), or why not
    sweep = { stage = "reconstruct", mode = "paper", column = "first_patch.patch_mean_abs_rel_error",
              coverage_column = "first_patch.patch_valid_fraction" }
    # not_swept = "real data, no seed"

    [sweep]                                     # optional: the sweep the report counts on
    table = "results/sweep/gallery/table.csv"   # relative to the repository root
    scene = "scenes/lab.toml"                   # the lab scene (matched by file name)
    noise_sigma = 1.0                           # grey levels of the rows counted
    reference_seed = 0                          # the single-run notebooks' seed

    [[facts]]                                   # how the set-up was built: not claims
    statement = "the barrel hides the left image centre from the right camera"
    section = "6.3, Figure 5"
    notebook = "01_imaging_system"
    metrics = ["left_centre_hidden_from_right"]
    set_by = "the layout of scenes/lab.toml"
    comparison = "=="                           # optional check that it is still so
    threshold = true

    [[future_work]]                             # what the paper left for later (optional)
    section = "6.2"
    statement = "the stereo module is being modified to accept nonzero vergence angles"
    built = "verged stereo: stereo_options vergence_reset = false"   # or "not built: ..."
    notebook = "09_future_work"
    variant = "verged"                          # its run in the notebook's metrics "variants" ("" if none)
    sweep = "sweep_verged"                      # optional: the notebook's metrics of the sweep's rows

The thresholds of the claims live only here: notebooks record measured values, never
booleans against a typed limit.

A claim's ``sweep`` selector (:data:`SWEEP_SELECTOR_KEYS`) names the sweep's stage and the
table's column holding the claim's metric (and ``coverage_column``, the column of its
coverage, which a claim with a floor must name); ``mode`` and ``fixations`` narrow the
rows; ``gallery_modes`` lists the modes in which the claim is also checked on every scene
of the sweep (the claims that make sense on any scene). The report then counts the seeds
of the lab scene, at the ``[sweep]`` noise, on which the claim's criterion holds
("holds in k of N"). A claim the sweep does not measure says why in ``not_swept``.

``inputs`` maps a notebook parameter to a file (``<notebook>/<file>`` inside the
results folder) made by an earlier notebook; it sets the run order, and the
parameter is given that file's path. ``outputs`` are the files the notebook must
write into ``OUT_DIR``. A notebook whose ``.ipynb`` does not exist yet is skipped
with a note, so adding a notebook is one table.

Each notebook runs with papermill (kernel ``python3``, working directory the
repository root) into ``results/.tmp-<name>/`` with ``OUT_DIR`` pointing there; the
executed copy is saved there as ``<name>.ipynb``, without the metadata that depends on
the run (:func:`strip_run_metadata`). The executed copy is a record of the run (its
outputs show timings and progress) and is not committed (``.gitignore``); nor are the
``timings.csv`` files some notebooks write beside their tables. The parameters it was given
(``OUT_DIR`` left out) are written beside its results as ``parameters.json``, which is
committed, so the report says the same on a fresh checkout. Only after it succeeds and wrote its
outputs is ``results/<name>/`` replaced by it (old folder renamed aside, new one
renamed in, old deleted), so a failing notebook leaves the previous results of that
notebook untouched. A failure stops the run with a message naming the notebook, the
cell and the error, and a non-zero exit status.

Finally ``results/README.md`` is generated from every notebook's ``metrics.json``,
the claims and the facts (:func:`vsrlib.study.report.write_report`): nothing in it is
typed by hand except the paper's statements.

What a notebook does in its own first cells (the type check of its parameters, its
paths resolved against the repository root, the fallbacks for missing inputs) is in
:mod:`vsrlib.study.notebook`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from vsrlib.common.files import atomic_write_text
from vsrlib.study.report import COMPARISONS, PARAMETERS_FILE, write_report

REPO_ROOT = Path(__file__).resolve().parents[2]
"""The repository root: notebooks run with it as working directory."""
DEFAULT_CONFIG = REPO_ROOT / "notebooks" / "reproduce.toml"
DEFAULT_RESULTS = REPO_ROOT / "results"
KERNEL = "python3"
RUNNER_PARAMETERS = ("OUT_DIR",)

__all__ = [
    "ReproduceError", "NotebookFailed", "NotebookSpec", "Claim", "Fact", "FutureWork", "SweepSpec", "Config",
    "CLAIM_KINDS",
    "SWEEP_SELECTOR_KEYS",
    "parse_value", "strip_run_metadata", "load_config", "run_order", "reproduce", "add_subparser",
]


class ReproduceError(Exception):
    """A problem with the config, the parameters or the inputs; nothing was run."""


class NotebookFailed(Exception):
    """A notebook raised an error; its previous results were left untouched."""


def parse_value(text: str):
    """Parse a ``-p NAME VALUE`` value as papermill does: True/False, None, int, float, else str."""
    if text == "True":
        return True
    if text == "False":
        return False
    if text == "None":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


# --------------------------------------------------------------------------- config
@dataclass
class NotebookSpec:
    """One notebook of the reproduction (a ``[notebooks.<name>]`` table)."""

    name: str
    path: Path
    parameters: dict = field(default_factory=dict)
    quick_parameters: dict = field(default_factory=dict)
    inputs: dict = field(default_factory=dict)       # parameter -> "<notebook>/<file>"
    outputs: list = field(default_factory=list)
    description: str = ""

    @property
    def present(self) -> bool:
        return self.path.is_file()

    def input_notebooks(self) -> set[str]:
        return {ref.split("/", 1)[0] for ref in self.inputs.values()}


CLAIM_KINDS = ("accuracy", "estimate", "coverage", "comparison")
"""What a measured claim states (``kind`` in the config):

* ``accuracy``: an error averaged over what the observer kept (a patch's valid pixels,
  the map's cells, the searches that found a peak); it must name the fraction kept
  (``coverage_metric``) and set a floor on it (``coverage_min``), so that a stricter
  filter cannot buy accuracy unseen;
* ``estimate``: the error of one estimate or of a fitted model at test points nobody
  selected (a fixation, a calibration at held-out distances);
* ``coverage``: a share recovered, itself the figure;
* ``comparison``: an outcome compared with the truth or with another method.
"""


@dataclass
class Claim:
    """One measured claim of the paper, checked against a metric of a notebook.

    ``quick`` holds the criterion of a quick run (``threshold`` and/or ``coverage_min``)
    where the quick mode measures less (fewer fixations): the report uses it when the
    notebook's ``metrics.json`` says ``"quick": true``.
    """

    statement: str
    section: str
    notebook: str
    metric: str
    comparison: str
    threshold: object
    figure: str = ""
    kind: str = "estimate"
    measured_over: str = ""
    coverage_metric: str = ""
    coverage_min: object = None
    quick: dict = field(default_factory=dict)
    sweep: dict = field(default_factory=dict)
    not_swept: str = ""


@dataclass
class SweepSpec:
    """The ``[sweep]`` table: the sweep table the report counts the claims on.

    ``table`` is absolute (resolved against the repository root); ``scene`` names the lab
    scene (rows are matched by the scene file's name); ``noise_sigma`` is the noise of the
    rows counted (grey levels); ``reference_seed`` is the seed of the single-run notebooks.
    """

    table: Path
    scene: str = "scenes/lab.toml"
    noise_sigma: float = 1.0
    reference_seed: int = 0

    @property
    def failures(self) -> Path:
        """The sweep's ``failures.csv``, beside the table."""
        return self.table.with_name("failures.csv")


@dataclass
class Fact:
    """A set-up fact: how the scene or the head was built, shown with its value, not a claim.

    ``set_by`` says what makes it so (a scene file, the head model, a search's cap); an
    optional ``comparison`` and ``threshold`` check that the set-up is still as described.
    """

    statement: str
    section: str
    notebook: str
    metrics: list
    set_by: str
    figure: str = ""
    comparison: str = ""
    threshold: object = None


@dataclass
class FutureWork:
    """An item of the paper's future work: what it says, what was built, where it is measured.

    ``variant`` names the run in the notebook's ``metrics["variants"]`` set beside the
    paper's (``"paper"``), "" when nothing was built; ``sweep`` the notebook's metrics of
    the sweep's rows of that variant (optional).
    """

    section: str
    statement: str
    built: str
    notebook: str
    variant: str = ""
    sweep: str = ""


@dataclass
class Config:
    source: Path
    notebooks: dict          # name -> NotebookSpec, in file order
    claims: list
    facts: list = field(default_factory=list)
    sweep: SweepSpec | None = None
    future_work: list = field(default_factory=list)


def _fail(source, where, msg):
    raise ReproduceError(f"{source}: {where}: {msg}")


def _read_toml(path: Path) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ReproduceError(f"{path}: cannot read the reproduction config: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ReproduceError(f"{path}: not valid TOML: {e}") from None


def load_config(path) -> Config:
    """Read and validate a reproduction config (see the module docstring).

    Raises
    ------
    ReproduceError
        Naming the file, the table and key, and what is allowed.
    """
    path = Path(path)
    data = _read_toml(path)
    unknown = set(data) - {"notebooks", "claims", "facts", "sweep", "future_work"}
    if unknown:
        _fail(path, "top level", f"unknown key(s) {sorted(unknown)} (allowed: notebooks, claims, facts, sweep, "
                                 f"future_work)")
    tables = data.get("notebooks")
    if not isinstance(tables, dict) or not tables:
        _fail(path, "top level", "needs at least one [notebooks.<name>] table")
    notebooks = {name: _notebook_spec(path, name, t, tables) for name, t in tables.items()}
    for spec in notebooks.values():
        for ref in spec.inputs.values():
            producer, file = ref.split("/", 1)
            if file not in notebooks[producer].outputs:
                _fail(path, f"[notebooks.{spec.name}]", f"input {ref!r} is not among the outputs of "
                      f"{producer} ({notebooks[producer].outputs})")
    claims = [_claim(path, f"claims[{k}]", c, notebooks) for k, c in enumerate(_array(path, data, "claims"))]
    facts = [_fact(path, f"facts[{k}]", c, notebooks) for k, c in enumerate(_array(path, data, "facts"))]
    _order(notebooks, list(notebooks), source=path)   # rejects cycles early
    sweep = _sweep_spec(path, data["sweep"]) if "sweep" in data else None
    future = [_future_work(path, f"future_work[{k}]", c, notebooks)
              for k, c in enumerate(_array(path, data, "future_work"))]
    return Config(source=path, notebooks=notebooks, claims=claims, facts=facts, sweep=sweep, future_work=future)


_NOTEBOOK_KEYS = {"path", "parameters", "quick_parameters", "inputs", "outputs", "description"}


def _notebook_spec(path: Path, name: str, t, tables: dict) -> NotebookSpec:
    """One ``[notebooks.<name>]`` table, checked."""
    where = f"[notebooks.{name}]"
    if not isinstance(t, dict):
        _fail(path, where, "must be a table")
    if set(t) - _NOTEBOOK_KEYS:
        _fail(path, where, f"unknown key(s) {sorted(set(t) - _NOTEBOOK_KEYS)} "
                           f"(allowed: {', '.join(sorted(_NOTEBOOK_KEYS))})")
    if not isinstance(t.get("path"), str) or not t["path"]:
        _fail(path, where, f"key 'path' = {t.get('path')!r}: expected the notebook's .ipynb path (a string)")
    for key in ("parameters", "quick_parameters", "inputs"):
        if not isinstance(t.get(key, {}), dict):
            _fail(path, where, f"key '{key}' = {t[key]!r}: expected a table {{NAME = value}}")
    for pname, ref in t.get("inputs", {}).items():
        if not isinstance(ref, str) or ref.count("/") < 1 or ref.startswith("/"):
            _fail(path, where, f"inputs.{pname} = {ref!r}: expected '<notebook>/<file>' inside the results folder")
        if ref.split("/", 1)[0] not in tables:
            _fail(path, where, f"inputs.{pname} = {ref!r}: no notebook named {ref.split('/', 1)[0]!r} "
                               f"(notebooks: {', '.join(tables)})")
    outputs = t.get("outputs", [])
    if not isinstance(outputs, list) or not all(isinstance(o, str) and o for o in outputs):
        _fail(path, where, f"key 'outputs' = {outputs!r}: expected a list of file names")
    for key in ("parameters", "quick_parameters"):
        clash = set(t.get(key, {})) & (set(RUNNER_PARAMETERS) | set(t.get("inputs", {})))
        if clash:
            _fail(path, where, f"{key} sets {sorted(clash)}, which the runner sets itself")
    nb_path = Path(t["path"])
    return NotebookSpec(
        name=name, path=nb_path if nb_path.is_absolute() else REPO_ROOT / nb_path,
        parameters=dict(t.get("parameters", {})), quick_parameters=dict(t.get("quick_parameters", {})),
        inputs=dict(t.get("inputs", {})), outputs=list(outputs), description=str(t.get("description", "")))


def _array(path: Path, data: dict, key: str) -> list:
    raw = data.get(key, [])
    if not isinstance(raw, list) or not all(isinstance(c, dict) for c in raw):
        _fail(path, key, f"expected an array of tables [[{key}]]")
    return raw


def _check_keys(path: Path, where: str, table: dict, required: set, optional: set) -> None:
    missing, unknown = required - set(table), set(table) - required - optional
    if missing or unknown:
        _fail(path, where, f"needs keys {sorted(required)} (optional: {', '.join(sorted(optional))}); "
                           f"missing {sorted(missing)}, unknown {sorted(unknown)}")


def _check_notebook_and_comparison(path: Path, where: str, table: dict, notebooks: dict) -> None:
    if table["notebook"] not in notebooks:
        _fail(path, where, f"notebook = {table['notebook']!r}: no such notebook "
                           f"(notebooks: {', '.join(notebooks)})")
    if table.get("comparison", "==") not in COMPARISONS:
        _fail(path, where, f"comparison = {table['comparison']!r}: expected one of {' '.join(COMPARISONS)}")


_CLAIM_REQUIRED = {"statement", "section", "notebook", "metric", "comparison", "threshold"}
_CLAIM_OPTIONAL = {"figure", "kind", "measured_over", "coverage_metric", "coverage_min", "quick", "sweep",
                   "not_swept"}


def _claim(path: Path, where: str, c: dict, notebooks: dict) -> Claim:
    """One ``[[claims]]`` table, checked: an accuracy claim must name its coverage and floor."""
    _check_keys(path, where, c, _CLAIM_REQUIRED, _CLAIM_OPTIONAL)
    _check_notebook_and_comparison(path, where, c, notebooks)
    kind = c.get("kind", "estimate")
    if kind not in CLAIM_KINDS:
        _fail(path, where, f"kind = {kind!r}: expected one of {', '.join(CLAIM_KINDS)}")
    has_metric, has_floor = bool(c.get("coverage_metric")), c.get("coverage_min") is not None
    if kind == "accuracy" and not (has_metric and has_floor):
        _fail(path, where, f"an accuracy claim ({c['metric']!r}) needs coverage_metric and coverage_min: "
                           "the fraction it was measured over and a floor on it")
    if has_metric != has_floor:
        _fail(path, where, "coverage_metric and coverage_min go together (one is missing)")
    quick = c.get("quick", {})
    if not isinstance(quick, dict) or set(quick) - {"threshold", "coverage_min"}:
        _fail(path, where, f"quick = {quick!r}: expected a table with threshold and/or coverage_min")
    if "coverage_min" in quick and not has_floor:
        _fail(path, where, "quick.coverage_min needs coverage_metric and coverage_min")
    if "sweep" in c:
        _check_sweep_selector(path, where, c["sweep"], has_floor=has_floor)
        if "not_swept" in c:
            _fail(path, where, "sweep and not_swept exclude each other (a claim is swept, or says why not)")
    if "not_swept" in c and not (isinstance(c["not_swept"], str) and c["not_swept"]):
        _fail(path, where, f"not_swept = {c['not_swept']!r}: expected the reason (a non-empty string)")
    return Claim(**{key: c[key] for key in _CLAIM_REQUIRED | _CLAIM_OPTIONAL if key in c})


SWEEP_SELECTOR_KEYS = {"stage": "the sweep's stage (focus, fixation, reconstruct, ablation); required",
                       "column": "the table's column holding the claim's metric; required",
                       "coverage_column": "the column of the fraction measured over (required with a coverage floor)",
                       "mode": "only rows of this mode (paper or full_grid; stages that take a mode)",
                       "fixations": "only rows with this many fixations (the reconstruct stage's table holds the "
                                    "fixations a run tried there)",
                       "gallery_modes": "check the claim on every scene of the sweep in these modes",
                       "scan": "only ablation rows of this scan (paper or full; default paper)"}
"""The keys of a claim's ``sweep`` selector."""


def _check_sweep_selector(path: Path, where: str, sel, *, has_floor: bool) -> None:
    """A claim's ``sweep = {...}``, checked against the sweep's stages and parameters."""
    from vsrlib.study.sweep_config import SCANS, STAGE_PARAMETERS

    if not isinstance(sel, dict):
        _fail(path, where, f"sweep = {sel!r}: expected a table {{stage = ..., column = ...}}")
    unknown = sorted(set(sel) - set(SWEEP_SELECTOR_KEYS))
    if unknown:
        _fail(path, f"{where}.sweep", f"unknown key(s) {unknown} (allowed: {', '.join(SWEEP_SELECTOR_KEYS)})")
    for key in ("stage", "column"):
        if not (isinstance(sel.get(key), str) and sel[key]):
            _fail(path, f"{where}.sweep", f"needs {key} ({SWEEP_SELECTOR_KEYS[key]})")
    stage = sel["stage"]
    if stage not in STAGE_PARAMETERS:
        _fail(path, f"{where}.sweep", f"stage = {stage!r}: expected one of {', '.join(sorted(STAGE_PARAMETERS))}")
    if has_floor and not sel.get("coverage_column"):
        _fail(path, f"{where}.sweep", "the claim has a coverage floor: name its column (coverage_column)")
    for key in ("mode", "fixations", "gallery_modes", "scan"):
        taken = "mode" if key == "gallery_modes" else key
        if key in sel and taken not in STAGE_PARAMETERS[stage]:
            _fail(path, f"{where}.sweep", f"{key}: stage {stage!r} takes no {taken}")
    modes = ([sel["mode"]] if "mode" in sel else []) + list(sel.get("gallery_modes", []))
    if not isinstance(sel.get("gallery_modes", []), list) or any(m not in ("paper", "full_grid") for m in modes):
        _fail(path, f"{where}.sweep", f"mode = {sel.get('mode')!r}, gallery_modes = {sel.get('gallery_modes')!r}: "
                                      "modes are 'paper' or 'full_grid' (gallery_modes a list)")
    if "scan" in sel and sel["scan"] not in SCANS:
        _fail(path, f"{where}.sweep", f"scan = {sel['scan']!r}: expected one of {', '.join(SCANS)}")
    if "fixations" in sel and not (isinstance(sel["fixations"], int) and not isinstance(sel["fixations"], bool)
                                   and sel["fixations"] >= 1):
        _fail(path, f"{where}.sweep", f"fixations = {sel['fixations']!r}: expected an integer >= 1")


def _sweep_spec(path: Path, t) -> SweepSpec:
    """The ``[sweep]`` table, checked."""
    if not isinstance(t, dict):
        _fail(path, "[sweep]", "must be a table")
    _check_keys(path, "[sweep]", t, {"table"}, {"scene", "noise_sigma", "reference_seed"})
    if not (isinstance(t["table"], str) and t["table"]):
        _fail(path, "[sweep]", f"table = {t['table']!r}: expected the sweep's table.csv (a path)")
    noise = t.get("noise_sigma", 1.0)
    if isinstance(noise, bool) or not isinstance(noise, (int, float)) or not 0 <= noise < 100:
        _fail(path, "[sweep]", f"noise_sigma = {noise!r}: expected grey levels in 0..100")
    seed = t.get("reference_seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        _fail(path, "[sweep]", f"reference_seed = {seed!r}: expected an integer >= 0")
    if not (isinstance(t.get("scene", ""), str)):
        _fail(path, "[sweep]", f"scene = {t['scene']!r}: expected a scene file's path")
    table = Path(t["table"])
    return SweepSpec(table=table if table.is_absolute() else REPO_ROOT / table,
                     scene=t.get("scene", "scenes/lab.toml"), noise_sigma=float(noise), reference_seed=seed)


def _fact(path: Path, where: str, c: dict, notebooks: dict) -> Fact:
    """One ``[[facts]]`` table, checked."""
    _check_keys(path, where, c, {"statement", "section", "notebook", "metrics", "set_by"},
                {"figure", "comparison", "threshold"})
    _check_notebook_and_comparison(path, where, c, notebooks)
    if not isinstance(c["metrics"], list) or not c["metrics"] or not all(isinstance(m, str) for m in c["metrics"]):
        _fail(path, where, f"metrics = {c['metrics']!r}: expected a non-empty list of metric names")
    if ("comparison" in c) != ("threshold" in c):
        _fail(path, where, "comparison and threshold go together (one is missing)")
    return Fact(**c)


def _future_work(path: Path, where: str, c: dict, notebooks: dict) -> FutureWork:
    """One ``[[future_work]]`` table, checked."""
    _check_keys(path, where, c, {"section", "statement", "built", "notebook"}, {"variant", "sweep"})
    _check_notebook_and_comparison(path, where, c, notebooks)
    for key in ("section", "statement", "built", "variant", "sweep"):
        if not isinstance(c.get(key, ""), str):
            _fail(path, where, f"{key} = {c[key]!r}: expected a string")
    return FutureWork(**c)


def _order(notebooks: dict, names: list, *, source) -> list:
    """Topological order of ``names`` by their inputs; ties keep the config's order."""
    position = {n: i for i, n in enumerate(notebooks)}
    done, order, visiting = set(), [], []

    def visit(n):
        if n in done:
            return
        if n in visiting:
            cycle = " -> ".join(visiting[visiting.index(n):] + [n])
            raise ReproduceError(f"{source}: notebook inputs form a cycle: {cycle}")
        visiting.append(n)
        for dep in sorted(notebooks[n].input_notebooks(), key=position.get):
            visit(dep)
        visiting.pop()
        done.add(n)
        order.append(n)

    for n in sorted(names, key=position.get):
        visit(n)
    wanted = set(names)
    return [n for n in order if n in wanted]


def run_order(config: Config, only: list | None = None) -> list:
    """Names of the notebooks to run, dependencies first (``only``: just these)."""
    if only:
        unknown = [n for n in only if n not in config.notebooks]
        if unknown:
            raise ReproduceError(f"--only: no notebook named {', '.join(map(repr, unknown))} in {config.source} "
                                 f"(notebooks: {', '.join(config.notebooks)})")
        return _order(config.notebooks, list(dict.fromkeys(only)), source=config.source)
    return _order(config.notebooks, list(config.notebooks), source=config.source)


def _notebook_parameter_names(spec: NotebookSpec) -> dict:
    import papermill

    return papermill.inspect_notebook(str(spec.path))


# ---------------------------------------------------------------------- the runner
def _say(msg: str) -> None:
    print(msg, flush=True)


_PAPERMILL_TAGS = {"injected-parameters", "papermill-error-cell-tag"}


def _cell_of_failure(executed: Path, error) -> str:
    """Where a notebook failed: "cell 2 (`first line`), line 12: `failing line`".

    The cell index counts the cells of the source notebook from 0 (papermill's
    injected parameters and error cells are not counted).
    """
    import re

    from papermill.exceptions import strip_color

    source = getattr(error, "source", "") or ""
    index = None
    try:
        import nbformat

        nb = nbformat.read(str(executed), as_version=4)
        own = [c for c in nb.cells if not (_PAPERMILL_TAGS & set(c.metadata.get("tags", [])))]
        for k, c in enumerate(own):
            if c.cell_type == "code" and any(o.get("output_type") == "error" for o in c.get("outputs", [])):
                index, source = k, source or c.source
                break
    except Exception:  # the partial notebook may be unreadable; the error still names the cell
        pass
    if index is None:
        index = getattr(error, "cell_index", "?")
    first = next((line.strip() for line in source.splitlines() if line.strip()), "")
    where = f"cell {index} (`{first}`)"
    # the failing line of that cell, from the traceback's first "Cell In[n]" frame
    lines = strip_color("\n".join(getattr(error, "traceback", []) or [])).splitlines()
    for k, line in enumerate(lines):
        if line.startswith("Cell In["):
            for frame_line in lines[k + 1:]:
                m = re.match(r"^-+> *(\d+) (.*)$", frame_line)
                if m:
                    return f"{where}, line {m.group(1)}: `{m.group(2).strip()}`"
                if frame_line.startswith("File ") or frame_line.startswith("Cell In["):
                    break
            break
    return where


def _replace_dir(new: Path, final: Path) -> None:
    """Move ``new`` to ``final``: old folder aside, new one in, then delete the old."""
    backup = final.parent / f".tmp-{final.name}.old"
    if backup.exists():
        shutil.rmtree(backup)
    if final.exists():
        os.replace(final, backup)
    try:
        os.replace(new, final)
    except BaseException:
        if backup.exists() and not final.exists():
            os.replace(backup, final)
        raise
    if backup.exists():
        shutil.rmtree(backup)


RUN_METADATA = {"start_time", "end_time", "duration", "input_path", "output_path", "environment_variables"}
"""Papermill's notebook metadata that depends on the run (when, how long, where the clone lives)."""


def strip_run_metadata(executed) -> None:
    """Remove what depends on the run from an executed notebook's metadata, in place.

    Papermill records when and for how long the notebook and each cell ran, and the
    absolute paths of its input and output; Jupyter records each cell's execution
    timestamps; the cells papermill adds get random ids. They are dropped (the ids made
    from the cell's tag and position), so that two runs of the same notebook with the same
    parameters differ only where a cell printed something that depends on the run (a
    timing, a progress bar). Kept: the parameters, papermill's version, and each
    cell's status and exception.

    Parameters
    ----------
    executed : path
        The executed ``.ipynb`` (rewritten in place, atomically).
    """
    import nbformat

    executed = Path(executed)
    nb = nbformat.read(str(executed), as_version=4)
    papermill_meta = nb.metadata.get("papermill", {})
    for key in RUN_METADATA:
        papermill_meta.pop(key, None)
    for k, cell in enumerate(nb.cells):
        cell.metadata.pop("execution", None)
        for key in ("start_time", "end_time", "duration"):
            cell.metadata.get("papermill", {}).pop(key, None)
        added_by = _PAPERMILL_TAGS & set(cell.metadata.get("tags", []))
        if added_by and "id" in cell:     # papermill gives the cells it adds random ids
            cell.id = f"{min(added_by)}-{k}"
    text = nbformat.writes(nb)
    atomic_write_text(executed, text if text.endswith("\n") else text + "\n")


def _run_one(spec: NotebookSpec, parameters: dict, results: Path, progress: bool) -> None:
    import papermill

    tmp = results / f".tmp-{spec.name}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    executed = tmp / f"{spec.name}.ipynb"
    parameters = dict(parameters, OUT_DIR=_rel(Path(tmp).resolve()))
    try:
        papermill.execute_notebook(str(spec.path), str(executed), parameters=parameters, kernel_name=KERNEL,
                                   cwd=str(REPO_ROOT), log_output=False, progress_bar=progress,
                                   # widget state would embed every image again (~1 MB a notebook)
                                   store_widget_state=False)
    except papermill.PapermillExecutionError as e:
        raise NotebookFailed(f"notebook {spec.name} failed\n  in {_cell_of_failure(executed, e)}\n"
                             f"  {e.ename}: {e.evalue}\n"
                             f"  (partial output in {tmp}; the previous {results / spec.name} is untouched)") from None
    except Exception as e:  # kernel died, notebook unreadable, ...
        raise NotebookFailed(f"notebook {spec.name} could not be executed: {type(e).__name__}: {e}"
                             f"\n  (the previous {results / spec.name} is untouched)") from None
    strip_run_metadata(executed)
    # committed (the executed notebook is not): the report names what each notebook was run with
    used = {k: v for k, v in sorted(parameters.items()) if k != "OUT_DIR"}
    atomic_write_text(tmp / PARAMETERS_FILE, json.dumps(used, indent=1) + "\n")
    missing = [o for o in spec.outputs if not (tmp / o).is_file()]
    if missing:
        raise NotebookFailed(f"notebook {spec.name} ran but did not write its declared outputs {missing} "
                             f"into OUT_DIR (see {tmp}; the previous {results / spec.name} is untouched)")
    _replace_dir(tmp, results / spec.name)


def _plan(config: Config, names: list, overrides: dict, quick: bool, results: Path, only: bool) -> list:
    """Check everything before running anything.

    Returns [(spec, parameters)], parameters being a dict, or a str saying why the
    notebook is skipped.
    """
    skip = _skipped(config, names, only)
    runnable = [n for n in names if n not in skip]
    allowed_by = {n: _notebook_parameter_names(config.notebooks[n]) for n in runnable}
    _check_config_parameters(config, runnable, allowed_by, quick)
    _check_overrides(overrides, runnable, allowed_by)
    plan, will_make = [], set()
    for name in names:
        spec = config.notebooks[name]
        if name in skip:
            plan.append((spec, skip[name]))
            continue
        params = dict(spec.parameters)
        if quick:
            params.update(spec.quick_parameters)
        params.update(_input_parameters(config, spec, overrides, results, will_make))
        params.update({k: v for k, v in overrides.items() if k in allowed_by[name] and k not in spec.inputs})
        plan.append((spec, params))
        will_make.add(name)
    return plan


def _skipped(config: Config, names: list, only: bool) -> dict:
    """name -> why it cannot run: its notebook does not exist, or (full run) it waits for one that does not."""
    skip = {}
    for name in names:
        spec = config.notebooks[name]
        if not spec.present:
            skip[name] = f"{_rel(spec.path)} does not exist yet"
        elif not only:
            # in a full run, a notebook waiting for one that cannot run is skipped too
            waiting = sorted(p for p in spec.input_notebooks() if p in skip or not config.notebooks[p].present)
            if waiting:
                skip[name] = f"needs the outputs of {', '.join(waiting)}, which cannot run yet"
    return skip


def _check_config_parameters(config: Config, runnable: list, allowed_by: dict, quick: bool) -> None:
    """Every parameter the config sets, and every one the runner sets, is in the notebook's parameters cell."""
    for name in runnable:
        spec = config.notebooks[name]
        for key in list(spec.parameters) + (list(spec.quick_parameters) if quick else []):
            if key not in allowed_by[name]:
                raise ReproduceError(f"{config.source}: [notebooks.{name}] sets parameter {key!r}, which is not "
                                     f"in the parameters cell of {spec.path.name} "
                                     f"(allowed: {', '.join(allowed_by[name])})")
        for key in set(spec.inputs) | {"OUT_DIR"}:
            if key not in allowed_by[name]:
                raise ReproduceError(f"{spec.path}: the parameters cell has no {key!r}, which the runner sets "
                                     f"(parameters: {', '.join(allowed_by[name])})")


def _check_overrides(overrides: dict, runnable: list, allowed_by: dict) -> None:
    """Every ``-p`` parameter is one that some notebook to run takes, and not the runner's own."""
    for key in overrides:
        if key in RUNNER_PARAMETERS:
            raise ReproduceError(f"-p {key}: {key} is set by the runner (use --results to choose the folder)")
        if not runnable:
            raise ReproduceError(f"-p {key}: none of the selected notebooks can run, so no parameter applies")
        if not any(key in allowed_by[n] for n in runnable):
            allowed = sorted(set().union(*(allowed_by[n] for n in runnable)) - set(RUNNER_PARAMETERS))
            raise ReproduceError(f"-p {key}: unknown parameter; the notebooks to run ({', '.join(runnable)}) "
                                 f"take: {', '.join(allowed)}")


def _input_parameters(config: Config, spec: NotebookSpec, overrides: dict, results: Path, will_make: set) -> dict:
    """The paths of a notebook's input files; raises naming every one that is missing."""
    params, missing = {}, []
    for pname, ref in spec.inputs.items():
        if pname in overrides:
            target = Path(str(overrides[pname])).resolve()   # the notebook runs in the repository root
            params[pname] = str(target)
            if not target.is_file():
                missing.append(f"{target} (given with -p {pname})")
            continue
        producer = ref.split("/", 1)[0]
        target = results / ref
        # relative to the repository root (where notebooks run) when inside it, so that
        # executed notebooks and metrics do not depend on where the clone lives
        params[pname] = _rel(target.resolve())
        if producer in will_make:
            continue
        if not target.is_file():
            why = ("its notebook does not exist yet" if not config.notebooks[producer].present
                   else f"run notebook {producer} first")
            missing.append(f"{target} (parameter {pname}, made by {producer}: {why})")
    if missing:
        raise ReproduceError(f"notebook {spec.name} needs input file(s) that are missing:\n  " + "\n  ".join(missing))
    return params


def _rel(path: Path) -> str:
    path = Path(path)
    return str(path.relative_to(REPO_ROOT)) if path.is_relative_to(REPO_ROOT) else str(path)


def reproduce(config_path=DEFAULT_CONFIG, *, results=DEFAULT_RESULTS, only: list | None = None,
              quick: bool = False, overrides: dict | None = None, progress: bool = False,
              jobs: int = 1) -> list:
    """Run the notebooks of a config in dependency order, then write the report.

    Parameters
    ----------
    config_path : path
        The reproduction config (default ``notebooks/reproduce.toml``).
    results : path
        The results folder (default ``results/`` of the repository).
    only : list of str, optional
        Run just these notebooks, from the files they depend on.
    quick : bool
        Add each notebook's ``quick_parameters``.
    overrides : dict, optional
        Parameter values (``-p``), given to every selected notebook that has them.
    progress : bool
        Show papermill's per-cell progress bar.
    jobs : int
        How many notebooks may run at once (each in its own kernel); a notebook starts
        only after the notebooks whose files it reads have finished.

    Returns
    -------
    list of str
        Names of the notebooks run.

    Raises
    ------
    ReproduceError
        Bad config, unknown parameter or missing inputs (nothing is run).
    NotebookFailed
        A notebook failed (the notebooks before it have their new results).
    """
    config = load_config(config_path)
    results = Path(results).resolve()
    names = run_order(config, only)
    if only:
        absent = [n for n in names if not config.notebooks[n].present]
        if absent:
            raise ReproduceError("--only: notebook file(s) missing: "
                                 + ", ".join(f"{n} ({config.notebooks[n].path})" for n in absent))
    plan = _plan(config, names, dict(overrides or {}), quick, results, bool(only))
    results.mkdir(parents=True, exist_ok=True)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ReproduceError(f"jobs must be a positive integer, got {jobs!r}")
    runnable = [(spec, params) for spec, params in plan if isinstance(params, dict)]
    for spec, params in plan:
        if isinstance(params, str):
            _say(f"[skip] {spec.name}: {params}")
    total = len(runnable)
    ran: list = []
    try:
        _run_plan(runnable, results, progress, jobs, ran, total)
    finally:
        report = write_report(config, results)
        _say(f"report: {report}")
    return ran


def _run_plan(runnable: list, results: Path, progress: bool, jobs: int, ran: list, total: int) -> None:
    """Run notebooks as soon as the notebooks they read from are done, ``jobs`` at a time.

    Each notebook runs in its own kernel process, so threads suffice to overlap them.
    After a failure no new notebook starts; those running finish, then the first
    failure is raised.
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    pending = {spec.name: (spec, params) for spec, params in runnable}
    order = [spec.name for spec, _ in runnable]
    done: set = set()
    failures: list = []
    started: dict = {}

    def ready(name):
        spec = pending[name][0]
        return all(dep in done or dep not in pending for dep in spec.input_notebooks())

    def run(spec, params):
        start = time.perf_counter()
        _say(f"[start] {spec.name} ...")
        _run_one(spec, params, results, progress)
        return time.perf_counter() - start

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        running: dict = {}
        while True:
            if not failures:
                for name in order:
                    if name in pending and name not in started and len(running) < jobs and ready(name):
                        started[name] = True
                        running[pool.submit(run, *pending[name])] = name
            if not running:
                break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for future in finished:
                name = running.pop(future)
                try:
                    elapsed = future.result()
                except BaseException as e:  # noqa: BLE001 - reported after the running ones end
                    failures.append(e)
                    continue
                done.add(name)
                ran.append(name)
                _say(f"[{len(ran)}/{total}] {name} done in {elapsed:.1f} s -> {results / name}")
    if failures:
        raise failures[0]


# ---------------------------------------------------------------------------- CLI
def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Add the ``reproduce`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "reproduce", help="run the notebooks headless into results/ and write results/README.md",
        description="Run the study's notebooks with papermill, in dependency order, into "
                    "results/<notebook>/ (figures, metrics.json, the executed notebook), then write "
                    "results/README.md (the paper's claims against the measured metrics). A failing "
                    "notebook stops the run, names the notebook, cell and error, exits non-zero and "
                    "leaves that notebook's previous results untouched.")
    p.add_argument("--only", nargs="+", metavar="NAME", default=None,
                   help="run only these notebooks (names as in the config, e.g. 01_imaging_system), "
                        "from the files of earlier notebooks they depend on, which must exist")
    p.add_argument("--quick", action="store_true",
                   help="quick mode: add each notebook's quick_parameters (QUICK=True: smaller, faster)")
    p.add_argument("-p", "--parameter", nargs=2, action="append", metavar=("NAME", "VALUE"), default=[],
                   help="set a notebook parameter, parsed as papermill does (True/False/None, int, float, "
                        "else string); given to every selected notebook that has it; repeatable")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                   help="reproduction config (default: notebooks/reproduce.toml of the repository)")
    p.add_argument("--results", type=Path, default=DEFAULT_RESULTS,
                   help="results folder (default: results/ of the repository)")
    p.add_argument("--progress", action="store_true", help="show papermill's per-cell progress bar")
    p.add_argument("-j", "--jobs", type=int, default=1, metavar="N",
                   help="run up to N independent notebooks at once (default 1; `make reproduce` uses 2, "
                        "one per core)")
    p.set_defaults(func=_cli_reproduce)
    return p


def _cli_reproduce(args) -> int:
    overrides = {}
    for name, value in args.parameter:
        overrides[name] = parse_value(value)
    try:
        reproduce(args.config, results=args.results, only=args.only, quick=args.quick,
                  overrides=overrides, progress=args.progress, jobs=args.jobs)
    except ReproduceError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except NotebookFailed as e:
        print(f"FAILED: {e}", file=sys.stderr)
        return 1
    return 0

