"""A sweep's configuration: the TOML file, its grid blocks and the tasks they expand to.

A sweep is a list of tasks, each one run of one *stage* (:mod:`vsrlib.study.sweep_stages`)
with one set of parameters. The file (``python -m vsrlib sweep CONFIG``) has a
``[sweep]`` table and one or more ``[[grid]]`` blocks; every block is the Cartesian
product of its lists::

    [sweep]
    name = "gallery"                       # the results go to results/sweep/<name>/
    description = "every gallery scene, 20 seeds, both modes, noise 1"
    calibration = "results/02_focus_search/focus_calibration.json"

    [[grid]]
    stage = "reconstruct"                  # focus | fixation | reconstruct | ablation
    scene = ["scenes/lab.toml", "scenes/corridor.toml"]
    seed = { first = 0, count = 20 }       # or a list, or one integer
    noise_sigma = [1.0]                    # grey levels
    mode = ["paper", "full_grid"]
    fixations = 6
    stereo = ["reset", "verged"]           # the stereo pair: the paper's reset vergence, verged, or verged_near
    targets = ["geometry", "image"]        # target criteria: f(P) and criterion 8, or also 2 and 5
    estimation = ["two_step", "joint"]     # fixation, then stereo (the paper's), or one criterion (4.2.2)
    fusion = ["confidence", "inverse_variance"]   # how the map fuses a cell's estimates
    continuation = ["none", "planes"]      # stereo alone, or also the matched planes' continuation
    after_failure = ["leave", "retry"]     # a failed fixation's neighbourhood: left like an unproductive one, or not
                                           # ("retry_registration": not, when only its registration failed)
    scan = ["paper", "full"]               # ablation: the scan the single cues revisit (paper mode, the full mode)
    visibility = ["none", "home"]          # the map's points as merged, or only those home sees (fine focus lattice)
    monocular = [0, 8]                     # after the fixations, views of the map's holes by focus
    monocular_zoom = [105.0, 35.0]         # the views' focal length, mm (17.5..105)
    near = ["none", "stereo"]              # a surface nearer than the lens focuses: not fixated, or by stereo

A parameter a stage does not take is an error that names it; one the block leaves out
takes the stage's default (:data:`STAGE_PARAMETERS`). Relative paths are taken from the
working directory (as ``reconstruct --scene`` does); the table records them as written.
The scene and calibration files are read here and travel with the task as text, so a
worker of a remote cluster needs vsrlib, not this file system.

A task's identity (:func:`task_id`) is a hash of its parameters and of the text of the
files it reads: change a scene file or the calibration and its tasks are new tasks,
never stale rows reused.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from vsrlib.common.head import ZOOM_MAX_M, ZOOM_MIN_M

__all__ = ["PARAMETER_COLUMNS", "STAGE_PARAMETERS", "STAGE_VERSION", "LATER_PARAMETERS", "STEREO_PAIRS",
           "TARGET_CRITERIA", "CONTINUATIONS", "AFTER_FAILURE", "SCANS", "VISIBILITIES", "MONOCULAR_MAX",
           "MONOCULAR_ZOOM_DEFAULT_MM", "NEAR_FIXATIONS",
           "SweepConfigError", "SweepConfig",
           "load_sweep_config", "expand_block", "task_id", "complete_task"]

STAGE_VERSION = 1
"""Bumped when a stage's figures change meaning, so that old rows are not reused."""

PARAMETER_COLUMNS = ("stage", "scene", "mode", "fixations", "seed", "noise_sigma", "quick", "stereo", "targets",
                     "estimation", "fusion", "continuation", "after_failure", "scan", "visibility", "monocular",
                     "monocular_zoom", "near")
"""The task parameters, the table's first columns (None where a stage does not take one)."""

STEREO_PAIRS = ("reset", "verged", "verged_near")
"""Values of ``stereo``: the paper's pair at zero vergence (reset after fixation, Section
6.2), the verged pair the fixation registered (the paper's future work), or the verged pair
at a near fixation only, where the reset pair would share less than half its columns at the
fixation depth, and the reset pair otherwise (``verged_near``:
:data:`vsrlib.observer.estimate.stereo.NEAR_OVERLAP`)."""

TARGET_CRITERIA = {"geometry": (0.0, 0.0), "image": (0.5, 0.5)}
"""Values of ``targets`` and the weights (k5, k6) they give the image-structure criteria 2
and 5 of Section 4.1.2 (:class:`vsrlib.observer.select.targets.TargetWeights`): none (the
paper's geometry-only targets) or 0.5 each, the weight notebook 09 uses (half of the
unit k4 the unknown view has, so geometry and the unknown field still lead)."""

CONTINUATIONS = ("none", "planes")
"""Values of ``continuation``: the seeded matching alone (the paper's) or also the
continuation of the planes it matched, matched along each plane
(``estimate_local_surface(continuation=CONTINUATION_PLANES)``, the surface-smoothness
criterion of Section 4.1.2)."""

AFTER_FAILURE = ("leave", "retry", "retry_registration")
"""Values of ``after_failure``: a fixation that failed leaves its neighbourhood untried for
good like an unproductive one ("leave", the loop of the rows before), or only the directions
it tried ("retry": ``SelectionOptions().retrying_after_failure()``), or only the directions
it tried when its vergence registration failed and its neighbourhood when focus itself failed
("retry_registration": ``retrying_after_failure("registration")``)."""

SCANS = ("paper", "full")
"""Values of the ablation's ``scan``: the single cues revisit the paper-mode run's head states
(both integrated maps of the first rows) or those of the integrated full mode (full grid with
surface continuation, :func:`vsrlib.observer.ablation.run_integrated_full`), compared with it.
(The same as ``vsrlib.observer.ablation.SCANS``; the tests check that they agree.)"""

VISIBILITIES = ("none", "home")
"""Values of ``visibility``: every point the merge filter keeps goes into the map (the paper's
merge), or only those the home origin sees, the map's own viewpoint ("home":
``MergeFilterOptions(home_visibility=True)``), with the fine focus lattice as one more stereo
hypothesis (``estimate_local_surface(fine_grid=FINE_GRID)``), which ranges thin surfaces and so
says what they hide."""

NEAR_FIXATIONS = ("none", "stereo")
"""Values of ``near``: a fixation target nearer than the lenses focus (about 1 m) fails as in
the paper ("none"), or is ranged by stereo at 17.5 mm and fixated by vergence ("stereo":
``fixate(near_fixation=True)``, :mod:`vsrlib.observer.fixate.near`)."""

MONOCULAR_MAX = 64
"""Most views of ``monocular``: after the loop's fixations, that many views of the map's holes by
monocular focus at ``monocular_zoom`` (:func:`vsrlib.observer.fill.fill_by_monocular_focus`); 0, the default,
none (the loop of every row before)."""

MONOCULAR_ZOOM_DEFAULT_MM = ZOOM_MAX_M * 1e3
"""The views' focal length (mm) of a row that does not name ``monocular_zoom``: the rows made
before it existed ran their views at 105 mm, the longest."""
MONOCULAR_ZOOM_RANGE_MM = (ZOOM_MIN_M * 1e3, ZOOM_MAX_M * 1e3)
"""The zoom lens's focal lengths (mm)."""

_COMMON = {"seed": 0, "noise_sigma": 1.0, "quick": False}
STAGE_PARAMETERS = {
    "focus": dict(_COMMON),
    "fixation": {**_COMMON, "scene": "scenes/lab.toml"},
    "reconstruct": {**_COMMON, "scene": "scenes/lab.toml", "mode": "paper", "fixations": 6, "stereo": "reset",
                    "targets": "geometry", "estimation": "two_step", "fusion": "confidence",
                    "continuation": "none", "after_failure": "leave", "visibility": "none", "monocular": 0,
                    "monocular_zoom": MONOCULAR_ZOOM_DEFAULT_MM, "near": "none"},
    "ablation": {**_COMMON, "scene": "scenes/lab.toml", "fixations": 6, "scan": "paper"},
}
"""Each stage's parameters and their defaults."""

LATER_PARAMETERS = ("stereo", "targets", "estimation", "fusion", "continuation", "after_failure", "scan",
                    "visibility", "monocular", "monocular_zoom", "near")
"""Parameters added after sweeps had been run: at their stage's default they are left out of
a task's identity (:func:`task_id`), so the rows computed before they existed stay valid,
and :func:`complete_task` fills them into those rows' tasks."""


class SweepConfigError(ValueError):
    """A sweep configuration that cannot be used (the message names the file and the key)."""


@dataclass(frozen=True)
class SweepConfig:
    """A loaded sweep: its name, where its results go and its tasks, in the file's order.

    Attributes
    ----------
    name : str
    description : str
    source : Path
        The configuration file.
    out_dir : Path
        ``results/sweep/<name>`` (or the file's ``out_dir``).
    tasks : tuple of dict
        Each with the keys of :data:`PARAMETER_COLUMNS` (None where not taken).
    payloads : dict
        task id -> the files' text the task needs (``scene_text``, ``calibration_text``).
    """

    name: str
    description: str
    source: Path
    out_dir: Path
    tasks: tuple
    payloads: dict = field(repr=False)

    @property
    def task_ids(self) -> list:
        """The tasks' ids, in the file's order."""
        return list(self.payloads)


def complete_task(task: dict) -> dict:
    """``task`` with every :data:`PARAMETER_COLUMNS` key, the stage's default where a later one is missing."""
    defaults = STAGE_PARAMETERS.get(task.get("stage"), {})
    full = dict.fromkeys(PARAMETER_COLUMNS)
    full.update({name: defaults.get(name) for name in LATER_PARAMETERS})
    full.update(task)
    return full


def task_id(task: dict, payload: dict) -> str:
    """A 16-hex-digit identity of a task: its parameters, the files' text and :data:`STAGE_VERSION`.

    A parameter of :data:`LATER_PARAMETERS` at its stage's default (or None) is left out.
    """
    defaults = STAGE_PARAMETERS.get(task.get("stage"), {})
    hashed = {k: v for k, v in task.items() if not (k in LATER_PARAMETERS and v in (None, defaults.get(k)))}
    text = json.dumps({"task": hashed, "files": payload, "version": STAGE_VERSION}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _fail(where: str, message: str):
    raise SweepConfigError(f"{where}: {message}")


def _seeds(value, where: str) -> list:
    if isinstance(value, dict):
        if set(value) != {"first", "count"}:
            _fail(where, f"seed as a table takes exactly 'first' and 'count', got {sorted(value)}")
        first, count = value["first"], value["count"]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in (first, count)) or first < 0 or count < 1:
            _fail(where, f"seed = {{first, count}} needs integers first >= 0 and count >= 1, got {value}")
        return list(range(first, first + count))
    return value if isinstance(value, list) else [value]


def _check_value(name: str, value, where: str):
    """One parameter value, checked and normalised (ints for seed and fixations, floats for noise)."""
    integer = isinstance(value, int) and not isinstance(value, bool)
    if name == "seed" and not (integer and value >= 0):
        _fail(where, f"seed must be an integer >= 0, got {value!r}")
    if name == "fixations" and not (integer and value >= 1):
        _fail(where, f"fixations must be an integer >= 1, got {value!r}")
    if name == "noise_sigma":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value)
                                                                                  and 0 <= value < 100):
            _fail(where, f"noise_sigma must be a number of grey levels in 0..100, got {value!r}")
        return float(value)
    if name == "quick" and not isinstance(value, bool):
        _fail(where, f"quick must be true or false, got {value!r}")
    if name == "mode":
        from vsrlib.observer.loop import MODES
        if value not in MODES:
            _fail(where, f"mode must be one of {list(MODES)}, got {value!r}")
    if name == "stereo" and value not in STEREO_PAIRS:
        _fail(where, f"stereo must be one of {list(STEREO_PAIRS)}, got {value!r}")
    if name == "targets" and value not in TARGET_CRITERIA:
        _fail(where, f"targets must be one of {list(TARGET_CRITERIA)}, got {value!r}")
    if name == "estimation":
        from vsrlib.observer.loop import ESTIMATIONS
        if value not in ESTIMATIONS:
            _fail(where, f"estimation must be one of {list(ESTIMATIONS)}, got {value!r}")
    if name == "fusion":
        from vsrlib.observer.map.surface_map import FUSIONS
        if value not in FUSIONS:
            _fail(where, f"fusion must be one of {list(FUSIONS)}, got {value!r}")
    if name == "continuation" and value not in CONTINUATIONS:
        _fail(where, f"continuation must be one of {list(CONTINUATIONS)}, got {value!r}")
    if name == "after_failure" and value not in AFTER_FAILURE:
        _fail(where, f"after_failure must be one of {list(AFTER_FAILURE)}, got {value!r}")
    if name == "scan" and value not in SCANS:
        _fail(where, f"scan must be one of {list(SCANS)}, got {value!r}")
    if name == "visibility" and value not in VISIBILITIES:
        _fail(where, f"visibility must be one of {list(VISIBILITIES)}, got {value!r}")
    if name == "near" and value not in NEAR_FIXATIONS:
        _fail(where, f"near must be one of {list(NEAR_FIXATIONS)}, got {value!r}")
    if name == "monocular" and not (integer and 0 <= value <= MONOCULAR_MAX):
        _fail(where, f"monocular must be a number of views, an integer in 0..{MONOCULAR_MAX}, got {value!r}")
    if name == "monocular_zoom":
        lo, hi = MONOCULAR_ZOOM_RANGE_MM
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
            _fail(where, f"monocular_zoom must be a focal length in mm, {lo:g}..{hi:g}, got {value!r}")
        return float(value)
    if name == "scene" and not isinstance(value, str):
        _fail(where, f"scene must be a path (a string), got {value!r}")
    return value


def expand_block(block: dict, where: str) -> list:
    """The tasks of one ``[[grid]]`` block: the product of its lists, over the stage's defaults.

    Returns
    -------
    list of dict
        Each with every key of :data:`PARAMETER_COLUMNS` (None where the stage does not take it).
    """
    if not isinstance(block, dict):
        _fail(where, "a [[grid]] block must be a table")
    stage = block.get("stage")
    if stage not in STAGE_PARAMETERS:
        _fail(where, f"stage must be one of {sorted(STAGE_PARAMETERS)}, got {stage!r}")
    allowed = STAGE_PARAMETERS[stage]
    unknown = sorted(set(block) - set(allowed) - {"stage", "label"})
    if unknown:
        _fail(where, f"stage {stage!r} takes {sorted(allowed)} (and 'label'), not {unknown}")
    axes = {}
    for name, default in allowed.items():
        raw = block.get(name, default)
        values = _seeds(raw, where) if name == "seed" else (raw if isinstance(raw, list) else [raw])
        if not values:
            _fail(where, f"{name} is an empty list")
        axes[name] = [_check_value(name, v, where) for v in values]
    tasks = []
    for combo in itertools.product(*axes.values()):
        task = dict.fromkeys(PARAMETER_COLUMNS)
        task.update(zip(axes, combo), stage=stage)
        tasks.append(task)
    return tasks


def _read_text(path_text: str, where: str, what: str) -> str:
    path = Path(path_text).expanduser()
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:
        _fail(where, f"cannot read the {what} {path_text!r} (resolved to {path.resolve()}): {e.strerror}")


def _payload(task: dict, calibration_text, where: str, cache: dict) -> dict:
    payload = {}
    if task["scene"] is not None:
        if task["scene"] not in cache:
            cache[task["scene"]] = _read_text(task["scene"], where, "scene file")
        payload["scene_text"] = cache[task["scene"]]
    if task["stage"] in ("fixation", "reconstruct", "ablation"):
        if calibration_text is None:
            _fail(where, f"stage {task['stage']!r} needs [sweep] calibration = <focus calibration JSON>")
        payload["calibration_text"] = calibration_text
    return payload


def _header(data: dict, source: Path) -> dict:
    head = data.get("sweep")
    if not isinstance(head, dict):
        _fail(str(source), "needs a [sweep] table with at least name = \"...\"")
    unknown = sorted(set(head) - {"name", "description", "calibration", "out_dir"})
    if unknown:
        _fail(f"{source} [sweep]", f"unknown key(s) {unknown}; allowed: name, description, calibration, out_dir")
    name = head.get("name")
    if not (isinstance(name, str) and name and all(c.isalnum() or c in "-_" for c in name)):
        _fail(f"{source} [sweep]", f"name must be letters, digits, '-' or '_', got {name!r}")
    return head


def load_sweep_config(path) -> SweepConfig:
    """Read and check a sweep file; expand its blocks into tasks (duplicates are kept once).

    Raises
    ------
    SweepConfigError
        Unreadable or malformed file, an unknown stage or parameter, a bad value, a
        missing scene or calibration file: the message names the file, block and key.
    """
    source = Path(path)
    try:
        data = tomllib.loads(source.read_text(encoding="utf-8"))
    except OSError as e:
        raise SweepConfigError(f"{source}: cannot read the sweep file: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepConfigError(f"{source}: not valid TOML: {e}") from None
    head = _header(data, source)
    unknown = sorted(set(data) - {"sweep", "grid"})
    if unknown:
        _fail(str(source), f"unknown table(s) {unknown}; allowed: [sweep], [[grid]]")
    blocks = data.get("grid")
    if not isinstance(blocks, list) or not blocks:
        _fail(str(source), "needs at least one [[grid]] block")
    calibration = head.get("calibration")
    calibration_text = None if calibration is None else _read_text(calibration, f"{source} [sweep]", "calibration")
    tasks, payloads, cache = [], {}, {}
    for i, block in enumerate(blocks, 1):
        where = f"{source} [[grid]] #{i}" + (f" ({block['label']})" if isinstance(block, dict) and "label" in block
                                              else "")
        for task in expand_block(block, where):
            payload = _payload(task, calibration_text, where, cache)
            tid = task_id(task, payload)
            if tid not in payloads:
                tasks.append(task)
                payloads[tid] = payload
    out_dir = Path(head.get("out_dir", f"results/sweep/{head['name']}"))
    return SweepConfig(name=head["name"], description=str(head.get("description", "")), source=source,
                       out_dir=out_dir, tasks=tuple(tasks), payloads=payloads)
