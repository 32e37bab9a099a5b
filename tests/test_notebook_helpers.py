"""The notebooks' shared set-up (vsrlib.study.notebook): parameter types, paths, fallbacks.

Paths must resolve against the repository root whatever the working directory (the
runner's is the root, JupyterLab's is ``notebooks/``); the fallbacks must give what the
producing notebook would, checked against the world's truth.
"""

from __future__ import annotations

import json
import math
import os

import pytest

from vsrlib.evaluate import fixation as evaluate_fixation
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.study import notebook
from vsrlib.study.notebook import (CALIBRATION_MADE_HERE, FIXATION_MADE_HERE, check_parameters,
                                   load_or_calibrate, load_or_fixate, output_folder, resolve_path)
from vsrlib.study.reproduce import REPO_ROOT
from vsrlib.world.render import VirtualHead


@pytest.fixture(scope="module")
def calibration():
    """The observer's focus calibration, measured on the card of Section 6.1 (quick set)."""
    return evaluate_fixation.calibrate_for_fixation(seed=3, quick=True)


# ------------------------------------------------------------------ parameter types
def test_check_parameters_names_the_bad_parameter():
    check_parameters(SEED=(0, int), SIGMA=(1, float), NAME=("x", str), QUICK=(True, bool), X=(None, (float, type(None))))
    with pytest.raises(TypeError, match=r"notebook parameter SEED must be int, got str 'oops'"):
        check_parameters(SEED=("oops", int))
    with pytest.raises(TypeError, match=r"notebook parameter SEED must be int, got bool True"):
        check_parameters(SEED=(True, int))
    with pytest.raises(TypeError, match=r"QUICK must be bool, got int 1"):
        check_parameters(QUICK=(1, bool))
    with pytest.raises(TypeError, match=r"SIGMA must be float or int, got bool False"):
        check_parameters(SIGMA=(False, float))
    with pytest.raises(TypeError, match=r"check_parameters\(SEED=...\) needs a \(value, type\) pair, got 3"):
        check_parameters(SEED=3)


# ----------------------------------------------------------------------- paths
@pytest.mark.parametrize("cwd", ["root", "notebooks", "elsewhere"])
def test_relative_paths_resolve_against_the_repository_root(cwd, tmp_path, monkeypatch):
    """The runner's working directory is the root, JupyterLab's notebooks/, a copy's anywhere."""
    monkeypatch.chdir({"root": REPO_ROOT, "notebooks": REPO_ROOT / "notebooks", "elsewhere": tmp_path}[cwd])
    path = resolve_path("SCENE", "scenes/lab.toml")
    assert path == REPO_ROOT / "scenes" / "lab.toml" and path.is_file()
    # an absolute path is taken as it is
    assert resolve_path("SCENE", str(path)) == path
    assert resolve_path("SCENE", path) == path


def test_a_missing_file_says_which_where_and_how_to_fix(tmp_path, monkeypatch):
    monkeypatch.chdir(REPO_ROOT / "notebooks")
    with pytest.raises(FileNotFoundError) as caught:
        resolve_path("SCENE", "scenes/nowhere.toml")
    text = str(caught.value)
    assert "notebook parameter SCENE = 'scenes/nowhere.toml'" in text
    assert f"no file {REPO_ROOT / 'scenes' / 'nowhere.toml'}" in text
    assert f"taken from the repository root {REPO_ROOT}, not from the working directory {REPO_ROOT / 'notebooks'}" in text
    assert "give a path relative to the repository root, or an absolute path" in text
    # a path meant relative to the working directory is pointed out
    (tmp_path / "mine.toml").write_text("")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError, match=rf"{tmp_path / 'mine.toml'} exists: give it relative to the repository"):
        resolve_path("SCENE", "mine.toml")
    with pytest.raises(FileNotFoundError, match=r"no file /nowhere/at/all.toml; give a path"):
        resolve_path("SCENE", "/nowhere/at/all.toml")
    with pytest.raises(TypeError, match=r"notebook parameter SCENE must be a path \(str\), got int 3"):
        resolve_path("SCENE", 3)


def test_output_folder_is_made_under_the_root_whatever_the_working_directory(tmp_path, monkeypatch):
    root = tmp_path / "clone"
    monkeypatch.setattr(notebook, "REPO_ROOT", root)
    monkeypatch.chdir(tmp_path)
    out = output_folder("results/01_imaging_system")
    assert out == root / "results" / "01_imaging_system" and out.is_dir()
    assert not (tmp_path / "results").exists()
    assert output_folder(str(tmp_path / "abs")) == tmp_path / "abs" and (tmp_path / "abs").is_dir()


# ------------------------------------------------------------------- fallbacks
def test_calibration_is_read_or_measured_here(lab_scene, calibration, tmp_path, monkeypatch, capsys):
    saved = calibration.save(tmp_path / "focus_calibration.json")
    monkeypatch.chdir(REPO_ROOT / "notebooks")
    loaded, source = load_or_calibrate(str(saved), seed=3, quick=True)
    assert loaded == calibration and source == str(saved)
    assert capsys.readouterr().out == ""
    # missing: a note naming the file and the notebook that makes it, then a calibration
    made, source = load_or_calibrate("results/nothing/focus_calibration.json", seed=3, quick=True)
    note = capsys.readouterr().out
    assert source == CALIBRATION_MADE_HERE
    assert f"NOTE: notebook parameter FOCUS_CALIBRATION = 'results/nothing/focus_calibration.json': no file " \
           f"{REPO_ROOT / 'results' / 'nothing' / 'focus_calibration.json'}" in note
    assert "--only 02_focus_search" in note
    assert isinstance(made, LensCalibration)
    # ... that knows the hidden lens law: its in-focus distances within 0.5 % of the truth's
    motor = VirtualHead(lab_scene, seed=0).truth.focus_motor
    for zoom in (0.105, 0.0175):
        for step in (200, 500, 800):
            true_u = float(motor.in_focus_distance(step, zoom))
            assert math.isclose(float(made.at(zoom).distance(step)), true_u, rel_tol=5e-3)


def test_fixation_record_is_read_or_fixated_here(lab_scene, calibration, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    world = VirtualHead(lab_scene, seed=5)
    record, source = load_or_fixate("results/nothing/fixation_record.json", world.device, calibration)
    note = capsys.readouterr().out
    assert source == FIXATION_MADE_HERE and "--only 03_fixation" in note
    assert f"no file {REPO_ROOT / 'results' / 'nothing' / 'fixation_record.json'}" in note
    # the fixation of Section 6.3: the left centre is occluded, the head fixates the barrel
    barrel = lab_scene.objects[lab_scene.object_index("barrel")]
    x, _, z = record.fixation_point_home
    assert abs(math.hypot(x - barrel.center_x, z - barrel.center_z) - barrel.radius) < 0.01
    saved = tmp_path / "fixation_record.json"
    record.save(saved)
    again, source = load_or_fixate(str(saved), VirtualHead(lab_scene, seed=5).device, calibration)
    assert source == str(saved) and again.to_dict() == record.to_dict()
    # a record without a successful fixation is refused, naming where it came from
    data = json.loads(saved.read_text())
    data["success"] = False
    bad = tmp_path / "failed.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=rf"the fixation record \({bad}\) holds no successful fixation"):
        load_or_fixate(str(bad), world.device, calibration)


def test_fallback_sources_do_not_depend_on_where_the_clone_lives(calibration, tmp_path, monkeypatch):
    """metrics.json records the source as given: a relative path stays relative."""
    monkeypatch.setattr(notebook, "REPO_ROOT", tmp_path)
    (tmp_path / "results" / "02").mkdir(parents=True)
    calibration.save(tmp_path / "results" / "02" / "focus_calibration.json")
    loaded, source = load_or_calibrate("results/02/focus_calibration.json", seed=3, quick=True)
    assert source == "results/02/focus_calibration.json" and not os.path.isabs(source)
    assert loaded == calibration
