"""What every notebook does first: check its parameters, find its files, load or make its inputs.

A notebook runs in more than one place: under the runner (papermill, working directory
the repository root), in JupyterLab (``make lab``, working directory ``notebooks/``), or
as a user's own copy anywhere. Its path parameters (``SCENE``, ``OUT_DIR``,
``FOCUS_CALIBRATION``, ...) are written relative to the **repository root**, so they
are resolved against it here, never against the kernel's working directory; an
absolute path is taken as it is. A parameter naming a file that is not there fails
with the parameter, the value, where it was looked for and how to fix it.

Two inputs made by earlier notebooks have a fallback, so that any notebook runs on its
own: the focus calibration of notebook 02 (:func:`load_or_calibrate`: calibrate the
motors here, Section 6.1) and the fixation record of notebook 03
(:func:`load_or_fixate`: fixate here, Section 6.3).

Typical set-up cell::

    check_parameters(SCENE=(SCENE, str), SEED=(SEED, int), OUT_DIR=(OUT_DIR, str))
    scene = load_scene(resolve_path("SCENE", SCENE))
    out = output_folder(OUT_DIR)
    calibration, calibration_source = load_or_calibrate(FOCUS_CALIBRATION, seed=SEED, quick=QUICK)
"""

from __future__ import annotations

import os
from pathlib import Path

from vsrlib.common.files import output_dir
from vsrlib.evaluate.fixation import calibrate_for_fixation
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.fixate.fixation import fixate
from vsrlib.observer.fixate.record import FixationRecord
from vsrlib.study.reproduce import REPO_ROOT

__all__ = ["check_parameters", "resolve_path", "output_folder", "load_or_calibrate", "load_or_fixate"]

CALIBRATION_MADE_HERE = "calibrated in this notebook"
"""The calibration source recorded when the calibration file is missing."""
FIXATION_MADE_HERE = "fixated in this notebook"
"""The fixation source recorded when the fixation record is missing."""


def check_parameters(**parameters) -> None:
    """Check the types of a notebook's parameters; raise TypeError naming the bad one.

    Call it in the notebook's first code cell after the ``parameters`` cell::

        check_parameters(SCENE=(SCENE, str), SEED=(SEED, int), QUICK=(QUICK, bool))

    Parameters
    ----------
    **parameters : (value, type or tuple of types)
        ``bool`` is not accepted as ``int`` or ``float``; an ``int`` is accepted
        where ``float`` is asked for.

    Raises
    ------
    TypeError
        ``notebook parameter SEED must be int, got str 'oops'``.
    """
    for name, spec in parameters.items():
        try:
            value, types = spec
        except (TypeError, ValueError):
            raise TypeError(f"check_parameters({name}=...) needs a (value, type) pair, got {spec!r}") from None
        types = types if isinstance(types, tuple) else (types,)
        if float in types and int not in types:
            types = types + (int,)
        ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
        if not ok:
            allowed = " or ".join(t.__name__ for t in types)
            raise TypeError(f"notebook parameter {name} must be {allowed}, got {type(value).__name__} {value!r}")


def _resolved(value) -> Path:
    path = Path(os.fspath(value)).expanduser()
    return path if path.is_absolute() else REPO_ROOT / path


def _where(name: str, value, resolved: Path) -> str:
    """Which file a path parameter named, where it was looked for and how to fix it (for messages)."""
    text = f"notebook parameter {name} = {os.fspath(value)!r}: no file {resolved}"
    if Path(os.fspath(value)).expanduser().is_absolute():
        return text
    text += (f" (a relative path is taken from the repository root {REPO_ROOT}, not from the working "
             f"directory {Path.cwd()})")
    beside = Path.cwd() / os.fspath(value)
    if beside.is_file():
        text += f"; {beside} exists: give it relative to the repository root, or as an absolute path"
    return text


def resolve_path(name: str, value, *, must_exist: bool = True) -> Path:
    """The absolute path a notebook's path parameter names.

    Parameters
    ----------
    name : str
        The parameter's name (for the message), e.g. ``"SCENE"``.
    value : str or path-like
        Relative to the repository root, or absolute; ``~`` is expanded.
    must_exist : bool
        Require an existing file (default) or accept any path.

    Returns
    -------
    pathlib.Path
        Absolute.

    Raises
    ------
    TypeError
        ``value`` is not a string or path.
    FileNotFoundError
        ``must_exist`` and no file is there: names the parameter, the value, the
        resolved path, the root it was resolved against and how to fix it.
    """
    if not isinstance(value, (str, os.PathLike)) or isinstance(value, bytes):
        raise TypeError(f"notebook parameter {name} must be a path (str), got {type(value).__name__} {value!r}")
    resolved = _resolved(value)
    if must_exist and not resolved.is_file():
        raise FileNotFoundError(_where(name, value, resolved)
                                + "; give a path relative to the repository root, or an absolute path")
    return resolved


def output_folder(value, *, name: str = "OUT_DIR") -> Path:
    """Create (if needed) and return the notebook's output folder, resolved like :func:`resolve_path`."""
    return output_dir(resolve_path(name, value, must_exist=False))


def load_or_calibrate(value, *, seed: int, quick: bool, name: str = "FOCUS_CALIBRATION"):
    """The focus calibration of notebook 02, or one measured here when its file is missing.

    Parameters
    ----------
    value : str or path-like
        The calibration file (``focus_calibration.json``), as :func:`resolve_path` takes it.
    seed : int
        Seed of the calibration rig when calibrating here.
    quick : bool
        Calibrate at fewer distances (the tests' fast mode).
    name : str
        The parameter's name, for the note.

    Returns
    -------
    calibration : LensCalibration
    source : str
        ``value`` as given when the file was read (so ``metrics.json`` does not depend
        on where the clone lives), else :data:`CALIBRATION_MADE_HERE`.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Section 6.1 (the lens-law calibration).
    """
    path = resolve_path(name, value, must_exist=False)
    if path.is_file():
        return LensCalibration.load(path), os.fspath(value)
    print(f"NOTE: {_where(name, value, path)}; calibrating the focus motors here (Section 6.1). "
          "Notebook 02 makes that file: python -m vsrlib reproduce --only 02_focus_search")
    return calibrate_for_fixation(seed=seed, quick=quick), CALIBRATION_MADE_HERE


def load_or_fixate(value, device, calibration: LensCalibration, *, name: str = "FIXATION_RECORD"):
    """The fixation record of notebook 03, or a fixation run here when its file is missing.

    Parameters
    ----------
    value : str or path-like
        The record file (``fixation_record.json``), as :func:`resolve_path` takes it.
    device : HeadDevice
        The observer's head; fixated from its current state when the file is missing.
    calibration : LensCalibration
        The observer's focus calibration.
    name : str
        The parameter's name, for the note.

    Returns
    -------
    record : FixationRecord
        A successful fixation with a fixation point.
    source : str
        ``value`` as given when the file was read, else :data:`FIXATION_MADE_HERE`.

    Raises
    ------
    ValueError
        The record holds no successful fixation.

    References
    ----------
    .. [1] Abbott & Ahuja, ICCV 1988, Sections 5 (step 2) and 6.3 (the first fixation).
    """
    path = resolve_path(name, value, must_exist=False)
    if path.is_file():
        record, source = FixationRecord.load(path), os.fspath(value)
    else:
        print(f"NOTE: {_where(name, value, path)}; running the fixation of Section 6.3 here. "
              "Notebook 03 makes that file: python -m vsrlib reproduce --only 03_fixation")
        record, source = fixate(device, "left_centre", calibration), FIXATION_MADE_HERE
    if not record.success or record.fixation_point_home is None:
        raise ValueError(f"the fixation record ({source}) holds no successful fixation: {record.reason}")
    return record, source
