"""The notebooks, executed headless through the runner in quick mode.

Every notebook of ``notebooks/reproduce.toml`` whose ``.ipynb`` exists (and whose
inputs can be made) is run once, in dependency order, into a temporary results
folder; each test then checks one notebook's ``metrics.json`` against thresholds
derived from ground truth and the head's geometry, not against stored numbers.
Where a bound is a figure of merit, it is a few times the figure measured in quick mode
(stated beside it), so that a tenfold regression fails; where a figure is an error over
what the observer kept, the fraction kept has a floor too. Add a notebook's checks here
when the notebook arrives.
"""

from __future__ import annotations

import json
import math

import nbformat
import numpy as np
import pytest

from vsrlib import evaluate
from vsrlib.common import head
from vsrlib.study import report as rep
from vsrlib.study import reproduce as rp
from vsrlib.__main__ import main
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene, scene_from_dict

CONFIG = rp.load_config(rp.DEFAULT_CONFIG)
# Claims the reproduction measures but may honestly not meet (the report says so): the
# abstract's claim in the ablation, and the full-grid coverage target of the extension.
# Claims the reproduction measures but may honestly not meet (the report says so): the
# abstract's claim in the ablation, the full-grid coverage target of the extension, and the
# Motorcycle comparison with a prior from the pair itself (no oracle).
MAY_NOT_HOLD = {("07_integration_ablation", "integrated_beats_every_single_cue_on_coverage"),
                ("07_integration_ablation", "integrated_beats_every_single_cue_on_error"),
                ("07_integration_ablation", "integrated_claim_holds"),
                ("07_integration_ablation", "integrated_full_grid_claim_holds"),
                ("07_integration_ablation", "integrated_full_claim_holds"),
                ("05_six_fixation_map", "full_grid_coverage"),
                ("04_focus_grid_stereo", "motorcycle_margin_pair_prior")}


QUICK_SWEEP = """
[sweep]
name = "quick"
calibration = "{root}/results/02_focus_search/focus_calibration.json"
out_dir = "{out}"

[[grid]]
stage = "focus"
seed = [0, 1]
noise_sigma = [0.0, 1.0, 2.0]
quick = true

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = [0, 1]
mode = ["paper", "full_grid"]
fixations = 1

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
noise_sigma = [0.0, 2.0]
fixations = 1

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
fixations = 1
stereo = "verged"

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
fixations = 1
targets = "image"

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
fixations = 1
estimation = "joint"

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
mode = "full_grid"
fixations = 1
continuation = "planes"
visibility = ["none", "home"]

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
mode = "full_grid"
fixations = 2
continuation = "planes"
after_failure = ["leave", "retry_registration"]
visibility = ["none", "home"]

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
mode = "full_grid"
fixations = 2
continuation = "planes"
after_failure = "retry_registration"
monocular = 2
monocular_zoom = [105.0, 35.0]

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
mode = "full_grid"
fixations = 2
continuation = "planes"
after_failure = "retry_registration"
visibility = ["none", "home"]
near = "stereo"

[[grid]]
stage = "reconstruct"
scene = "{root}/scenes/lab.toml"
seed = 0
mode = "full_grid"
fixations = 2
continuation = "planes"
after_failure = "retry_registration"
visibility = ["none", "home"]
near = "stereo"
stereo = "verged_near"

[[grid]]
stage = "reconstruct"
scene = "{no_barrel}"
seed = 0
mode = ["paper", "full_grid"]
fixations = 1

[[grid]]
stage = "ablation"
scene = "{root}/scenes/lab.toml"
seed = 0
fixations = 1
scan = ["paper", "full"]
"""


def _lab_without_barrel(folder):
    """The lab scene with its barrel taken out: the first fixation lands on the rear wall."""
    text = (rp.REPO_ROOT / "scenes" / "lab.toml").read_text()
    blocks = text.split("[[objects]]")
    path = folder / "no_barrel.toml"
    path.write_text("[[objects]]".join(b for b in blocks if 'name = "barrel"' not in b))
    return path


@pytest.fixture(scope="module")
def quick_sweep(tmp_path_factory):
    """A small real sweep (about 170 s serial) for notebooks 07, 08 and 09: quick focus tasks at noise 0, 1 and 2,
    one-fixation reconstructions of the lab (2 seeds, both modes; noise 0 and 2; one each with verged stereo,
    image-structure targets and the joint criterion; with surface continuation, one and two fixations, the two
    with both rules after a failure: 08's fixation budget; each also with visibility = home; the two-fixation
    one retrying after a failed registration also with two monocular views, at 105 and at 35 mm, and with near =
    stereo) and of the lab
    without its barrel,
    and one-fixation ablations of the lab (on paper mode's scan and on the full mode's own)."""
    folder = tmp_path_factory.mktemp("sweep")
    config = folder / "quick.toml"
    config.write_text(QUICK_SWEEP.format(root=rp.REPO_ROOT, out=folder / "out",
                                         no_barrel=_lab_without_barrel(folder)))
    assert main(["sweep", str(config), "--serial", "--no-progress"]) == 0
    return folder / "out" / "table.csv"


@pytest.fixture(scope="module")
def quick_results(tmp_path_factory, quick_sweep):
    """Run every notebook that can run, in quick mode, into a temporary results folder (08 reads the quick sweep)."""
    results = tmp_path_factory.mktemp("results")
    assert main(["reproduce", "--quick", "--jobs", "2", "--results", str(results),
                 "-p", "SWEEP_TABLE", str(quick_sweep), "-p", "BUDGET_FIXATIONS", "2",
                 "-p", "REFERENCE_FIXATIONS", "1", "-p", "MONOCULAR_VIEWS", "2", "-p", "WIDE_VIEWS", "2"]) == 0
    return results


def metrics_of(results, name):
    spec = CONFIG.notebooks[name]
    if not spec.present:
        pytest.skip(f"{spec.path.name} does not exist yet")
    path = results / name / "metrics.json"
    if not path.is_file():
        pytest.skip(f"{name} was not run (its inputs come from a notebook that does not exist yet)")
    return json.loads(path.read_text())


# ----------------------------------------------------------------- saved notebooks
@pytest.mark.parametrize("name", [n for n, s in CONFIG.notebooks.items() if s.present])
def test_saved_notebook_follows_the_rules(name):
    """Saved without outputs, parameters cell first with OUT_DIR, SEED and QUICK, kernel python3."""
    nb = nbformat.read(str(CONFIG.notebooks[name].path), as_version=4)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    first = nb.cells[0]
    assert first.cell_type == "code" and "parameters" in first.metadata.get("tags", [])
    for constant in ("OUT_DIR", "SEED", "QUICK"):
        assert f"{constant} =" in first.source, f"{name}: parameters cell lacks {constant}"
    # nbformat.read fills a missing id in (with a warning), so the file itself is read for them
    raw_cells = json.loads(CONFIG.notebooks[name].path.read_text())["cells"]
    assert all(cell.get("id") for cell in raw_cells), f"{name}: a cell without an id (nbformat 4.5 asks for one)"
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{name}: saved with outputs"


# ------------------------------------------------------------- 01 imaging system
@pytest.mark.notebooks
def test_01_imaging_system(quick_results):
    m = metrics_of(quick_results, "01_imaging_system")
    # Figure 5: the left centre's scene point is hidden from the right camera (ray casting)
    assert m["left_centre_hidden_from_right"] is True
    assert m["left_centre_object"] == "rear_wall" and m["blocking_object"] == "barrel"
    assert m["right_pixel_object"] == "barrel"
    scene = load_scene("scenes/lab.toml")
    wall = scene.objects[scene.object_index("rear_wall")]
    assert math.isclose(m["left_centre_range_m"], float(wall.corner[2]), abs_tol=1e-6)
    # the blocking distance lies within the barrel's depth extent along the right camera's sight line
    barrel = scene.objects[scene.object_index("barrel")]
    assert barrel.center_z - barrel.radius - 0.05 < m["blocking_distance_m"] < barrel.center_z + barrel.radius
    # the defocus check covers 0.5 to 20 px and agrees with the formula: measured 1.6 % at
    # worst in quick mode (3.6 % over the full run's 14 distances); 5 %
    assert m["blur_formula_min_px"] <= 0.5 + 1e-6 and m["blur_formula_max_px"] >= 20 - 1e-6
    assert m["blur_rel_error_max"] < 0.05
    # Figure 1: symmetric fixation of the barrel's front point; the vergence point from the
    # angles lies on the barrel within the depth of half a vergence motor step
    assert m["verged_centre_objects"] == {"left": "barrel", "right": "barrel"}
    r, half_b = m["vergence_distance_m"], head.BASELINE_M / 2
    half_step_depth = (r ** 2 + half_b ** 2) / half_b * head.VERGENCE_STEP_RAD / 2
    assert m["vergence_point_error_m"] <= half_step_depth + 1e-4
    assert math.isclose(m["vergence_a_deg"] + m["vergence_b_deg"] + m["vergence_angle_deg"], 180.0, abs_tol=1e-6)
    assert m["frames_grabbed"] == 2


# ------------------------------------------------------------------ 00 explore
@pytest.mark.notebooks
def test_00_explore(quick_results):
    from vsrlib.study.explore import CONTROLS

    m = metrics_of(quick_results, "00_explore")
    # the widget tree was built headless: all nine motor controls, and no command refused
    assert m["motor_controls"] == len(CONTROLS) == 9
    assert m["widgets_built"] >= 30
    assert m["messages_shown"] == 0
    # the sweep of the left centre window (the rear wall alone, Figure 5) peaks within a
    # quarter of its sample spacing of the step that truly focuses the window's median depth
    assert m["sweep_frames"] == 2 * m["sweep_samples"]
    assert m["sweep_peak_step_error_left"] <= m["sweep_spacing_steps"] / 4
    # one fixation through the button's own handler: the occlusion, then the barrel (as in 03)
    assert m["fixation_run"] is True and m["fixation_success"] is True
    assert m["occlusion_detected_first_attempt"] is True and 2 <= m["attempts"] <= 4
    assert m["fixation_object_left"] == m["fixation_object_right"] == "barrel"
    # measured 9.2e-5 and 8.0e-5 (as notebook 03): bounds about four times that
    assert 0 <= m["fixation_range_rel_error"] <= 4e-4
    assert 0 <= m["vergence_depth_rel_error"] <= 4e-4
    scene = load_scene("scenes/lab.toml")
    barrel = scene.objects[scene.object_index("barrel")]
    x, y, z = m["fixation_point_home"]
    assert abs(math.hypot(x - barrel.center_x, z - barrel.center_z) - barrel.radius) < 0.01
    assert barrel.y_min <= y <= barrel.y_max
    # the local surface: the paper's same-depth rectangle holds the barrel, which covers about
    # 17 % of the 17.5 mm image from 2.5 m (0.24 m x 0.65 m at f = 1358 px: 130 x 350 px)
    assert 0.05 <= m["patch_valid_fraction"] <= 0.2
    assert m["frames"] == m["fixation_frames"] + m["patch_frames"]


# --------------------------------------------------------------- 02 focus search
@pytest.mark.notebooks
def test_02_focus_search(quick_results):
    from vsrlib.observer.cues.calibration import LensCalibration

    m = metrics_of(quick_results, "02_focus_search")
    # searches at distances the calibration was not fitted on: measured median 1.3e-4 over
    # five, all found; the bound is about four times that, the floor on what was found 100 %
    assert m["searches_105mm_held_out"] >= 5 and m["found_fraction_105mm_held_out"] == 1.0
    assert 0 <= m["median_abs_rel_depth_error_105mm_held_out"] <= 5e-4
    assert 1 <= m["max_frames_per_estimate"] <= 11      # the search's own cap (a set-up fact)
    # the held-out distances lie strictly between the calibration distances, one per gap
    fitted, held = sorted(m["calibration_distances_m"]), m["calibration_held_out_distances_m"]
    assert len(held) == len(fitted) - 1 and all(a < h < b for a, h, b in zip(fitted, held, fitted[1:]))
    # out of sample on this lens: measured 3.4e-4 (17.5 mm) and 3.2e-5 (105 mm); three times that
    assert 0 <= m["calibration_held_out_max_rel_error"] <= 1e-3
    assert m["calibration"]["105mm"]["held_out_max_rel_error"] <= 1e-4
    # a lens whose hidden law bows 3 steps away from the fitted form: the straight-line fit
    # cannot follow it (measured 7.1e-4 held out, 20 times this lens's at 105 mm) and the
    # searches through it are worse (median 4.3e-4); a few times those
    bowed = m["bowed_lens"]
    assert bowed["bow_steps"] == 3.0
    assert 10 * m["calibration"]["105mm"]["held_out_max_rel_error"] < bowed["held_out_max_rel_error"] <= 2e-3
    assert bowed["search_found_fraction"] == 1.0 and bowed["search_median_abs_rel_error"] <= 1.5e-3
    # the reloaded calibration against the world's hidden motor at three steps: measured
    # 2.5e-5 (105 mm) and 2.9e-4 (17.5 mm); three times the larger
    cal = LensCalibration.load(quick_results / "02_focus_search" / "focus_calibration.json")
    world = VirtualHead(load_scene("scenes/lab.toml"), seed=0)
    for zoom in (0.105, 0.0175):
        fitted_model = cal.at(zoom)
        for step in (300, 600, 900):
            true_u = float(world.truth.in_focus_distance(step, zoom))
            assert abs(float(fitted_model.distance(step)) - true_u) / true_u < 1e-3


# -------------------------------------------------------------------- 03 fixation
@pytest.mark.notebooks
def test_03_fixation(quick_results):
    m = metrics_of(quick_results, "03_fixation")
    # Section 6.3: the first attempt finds the barrel blocking the right camera, and ray
    # casting agrees on the side (the claim is the comparison, not the observer's flag)
    assert m["occlusion_detected_first_attempt"] is True
    assert m["first_attempt_blocked_truth"] == "right" and m["first_blocking_object"] == "barrel"
    assert m["occlusion_side_correct"] is True
    assert m["success"] is True and 2 <= m["attempts"] <= 4
    assert m["fixation_object_left"] == "barrel" and m["fixation_object_right"] == "barrel"
    # measured 9.7e-5 and 8.6e-5: bounds about four times that (a tenfold regression fails)
    assert 0 <= m["fixation_range_rel_error"] <= 4e-4
    assert 0 <= m["vergence_depth_rel_error"] <= 4e-4


# ------------------------------------------------------- 04 focus grid and stereo
@pytest.mark.notebooks
def test_04_focus_grid_stereo(quick_results):
    m = metrics_of(quick_results, "04_focus_grid_stereo")
    # paper mode on the lab scene, against truth on the valid patch pixels: measured mean
    # 8.0e-4 and no gross error over 11.9 % of the image; bounds three times the error, and
    # a floor on the share kept (the barrel is about 17 % of the image at 2.5 m)
    assert 0 <= m["patch_mean_abs_rel_error"] <= 2.4e-3
    assert 0 <= m["patch_gross_error_fraction"] <= 1e-3
    assert m["patch_valid_fraction"] >= 0.08
    # the curved barrel (Figure 8, footnote 2): measured radius error 1.0 % over 72 % of the
    # barrel's pixels; three times that, half the barrel at least
    assert m["barrel_radius_rel_error"] <= 0.03
    assert m["valid_fraction_by_object"]["barrel"] >= 0.5
    assert m["barrel_flat_rms_m"] > 5 * m["barrel_fit_median_abs_residual_m"]   # a circle fits, a line does not
    # precision against coverage: a stricter filter keeps less, and strictness 0 is the patch itself
    curve = m["patch_precision_coverage"]
    kept = curve["kept_fraction"]
    assert curve["strictness"][0] == 0 and kept[0] == pytest.approx(m["patch_valid_fraction"], abs=1e-9)
    assert all(b < a for a, b in zip(kept, kept[1:]))
    assert curve["mean_abs_rel_error"][0] == pytest.approx(m["patch_mean_abs_rel_error"], rel=1e-6)
    # Motorcycle: the oracle prior beats full-range SGBM (measured margin 0.0057 at half size);
    # the prior from the pair does not (measured -0.051), and is never better than the oracle
    mc = m["motorcycle"]
    assert set(mc) == {"seeded_numpy_oracle", "seeded_opencv_oracle", "seeded_numpy_pair", "seeded_opencv_pair",
                       "sgbm_full"}
    assert m["motorcycle_margin_oracle_prior"] >= 0
    for prior in ("oracle", "pair"):
        assert m[f"motorcycle_margin_{prior}_prior"] == pytest.approx(
            mc["sgbm_full"]["bad2"] - mc[f"seeded_opencv_{prior}"]["bad2"], abs=1e-9)
    assert mc["seeded_opencv_pair"]["bad2"] > mc["seeded_opencv_oracle"]["bad2"]
    assert mc["seeded_opencv_pair"]["bad2"] < mc["sgbm_full"]["bad2"] + 0.08


# --------------------------------------------------------- 05 six-fixation map
@pytest.mark.notebooks
def test_05_six_fixation_map(quick_results):
    m = metrics_of(quick_results, "05_six_fixation_map")
    # Section 6.3: the barrel first (occlusion found by focus), then occlusions predicted from
    # the map before the right camera is focused, each one confirmed by ray casting
    assert m["first_fixation_object"] == "barrel"
    assert m["occlusion_predicted_from_map"] is True
    assert m["map_occlusions_checked"] >= 1 and m["map_occlusions_confirmed"] == 1.0
    assert m["map_occlusions_true"] == m["map_occlusions_checked"]
    # the composite map against truth, over its cells in the field: measured mean 4.7e-4 and no
    # gross error, over 12.7 % of the field after two fixations. Bounds three times the error;
    # a floor of 0.09 on the share mapped, so a merge filter keeping half as much fails
    assert 0 <= m["field_mean_abs_rel_error"] <= 1.5e-3
    assert 0 <= m["field_gross_error_fraction"] <= 1e-3
    assert m["mapped_fraction"] >= 0.09
    assert m["coverage"] <= m["mapped_fraction"] + 1e-12      # covered cells are mapped cells
    # coverage is reported per fixation and never shrinks as patches merge
    cov = m["coverage_by_fixation"]
    assert len(cov) == m["fixations"] >= 2
    assert all(b >= a - 1e-9 for a, b in zip(cov, cov[1:])) and 0 < cov[-1] <= 1
    full = m["full_grid_coverage_by_fixation"]
    assert len(full) >= 2 and full[-1] >= cov[-1]
    # precision against coverage: merging the run's patches again with the filter the run used
    # gives back the run's map; a stricter filter keeps less, a laxer one more
    for prefix in ("", "full_grid_"):
        curve = m[f"{prefix}map_precision_coverage"]
        at_default = curve["strictness"].index(1.0)
        assert curve["kept_fraction"][at_default] == pytest.approx(m[f"{prefix}mapped_fraction"], abs=1e-9)
        assert all(b < a for a, b in zip(curve["kept_fraction"], curve["kept_fraction"][1:]))
    # without a filter the paper-mode map keeps more and has gross errors (measured 0.3 %)
    assert m["map_precision_coverage"]["gross_error_fraction"][0] > m["field_gross_error_fraction"]


# ----------------------------------------------------------- 06 frontal failure
@pytest.mark.notebooks
def test_06_frontal_failure(quick_results):
    m = metrics_of(quick_results, "06_frontal_failure")
    names = set(load_scene("scenes/lab.toml").object_names)
    cov = m["coverage_by_object"]
    assert names <= set(cov["frontal"]) and names <= set(cov["integrated"])
    # Figure 11 by construction: the 2.9 m seed's window (+-6 px, the edges rejected) reaches
    # f B / (d0 +- 5 px) only, so not one barrel or wall pixel is in it
    from vsrlib.common.optics import focal_length_px

    fB = focal_length_px(head.ZOOM_MIN_M) * head.BASELINE_M
    d0 = round(fB / m["frontal_depth_m"])
    assert m["search_depth_range_m"]["frontal"] == pytest.approx([fB / (d0 + 5), fB / (d0 - 5)], rel=1e-9)
    assert m["frontal_barrel_wall_max_in_window"] == 0.0 and m["frontal_barrel_wall_max_coverage"] == 0.0
    # measured: of what the window holds, the frontal seed recovers the box front (0.84 of its
    # camera-facing pixels, 0.72 of the box in the window) and the integrated seeds the barrel
    # (0.71, nearly all of the 0.72 in their window)
    assert m["frontal_box_front_coverage"] >= 0.6 and m["frontal_box_in_window"] >= 0.5
    assert cov["integrated"]["barrel"] >= 0.6 > cov["frontal"]["barrel"]
    assert cov["integrated"]["barrel"] >= 0.9 * m["integrated_barrel_in_window"]


# ------------------------------------------------------- 07 integration ablation
@pytest.mark.notebooks
def test_07_integration_ablation(quick_results, quick_sweep):
    import pandas as pd
    from vsrlib.evaluate.ablation import MIN_SHARED_CELLS
    from vsrlib.observer.ablation import SINGLE_CUE_METHODS
    from vsrlib.common.optics import focal_length_px
    from vsrlib.observer.map.field import directions_from_angles

    m = metrics_of(quick_results, "07_integration_ablation")
    a = m["ablation"]
    assert set(SINGLE_CUE_METHODS) | {"integrated"} <= set(a)
    for row in a.values():
        assert 0 <= row["coverage"] <= 1 and row["frames"] > 0
    integrated = a["integrated"]
    # the integrated map is accurate where it exists (the paper-mode patches): measured mean 4.7e-4
    # and no gross error over 12.7 % of the field; three times the error, a floor on the coverage
    assert 0 <= integrated["mean_abs_rel_error"] <= 1.5e-3 and 0 <= integrated["gross_error_fraction"] <= 1e-3
    assert integrated["coverage"] >= 0.09
    # it covers more of the field within 1 % than vergence alone and stereo alone over the same scan
    for method in ("vergence_only", "stereo_frontal", "stereo_uniform"):
        assert integrated["coverage"] > a[method]["coverage"], method
    # vergence alone: one point per fixation, each one 0.1 deg direction of the 600 x 200 field
    assert a["vergence_only"]["cells"] <= m["scan_steps"]
    assert a["vergence_only"]["coverage"] <= 1.0001 * m["scan_steps"] / (600 * 200)
    # Figure 11 over a scan: one seed depth recovers only surfaces near it. Coverage is at most the
    # share of the field whose true range lies within the depths of the search window (+-6 px about
    # the seed at 17.5 mm, +1 px sub-pixel), widened for off-axis rays and the left camera's offset
    scene = load_scene("scenes/lab.toml")
    az = np.radians(np.arange(600) * 0.1 - 30 + 0.05)
    el = np.radians(np.arange(200) * 0.1 - 10 + 0.05)
    true_range, _ = evaluate.true_ranges(scene, directions_from_angles(az[None, :], el[:, None]).reshape(-1, 3))
    fB = focal_length_px(head.ZOOM_MIN_M) * head.BASELINE_M
    for method, depth in (("stereo_frontal", m["frontal_depth_m"]), ("stereo_uniform", m["uniform_depth_m"])):
        d = fB / depth
        near, far = fB / (d + 7), fB / (d - 7)
        assert a[method]["coverage"] <= np.mean((true_range >= 0.97 * near) & (true_range <= 1.05 * far)), method
    assert a["stereo_frontal"]["coverage"] < 0.10
    # focus alone gives each cell's depth to its pixels: gross errors across every depth edge
    assert a["focus_only"]["gross_error_fraction"] > max(10 * integrated["gross_error_fraction"], 0.05)
    # the verdict and its lists are the table's
    singles = [k for k in SINGLE_CUE_METHODS if k in a]
    not_beaten = [k for k in singles if not integrated["coverage"] > a[k]["coverage"]]
    assert m["single_cues_not_beaten_on_coverage"] == not_beaten
    assert m["integrated_beats_every_single_cue_on_coverage"] is (not not_beaten)
    assert m["integrated_beats_every_single_cue_on_error"] is (not m["single_cues_not_beaten_on_error"])
    # the whole claim: coverage above every single cue, and no worse where they both mapped; the paper
    # map's list of cues it is worse than is the paired errors' (recomputed from the CSV)
    paired = pd.read_csv(quick_results / "07_integration_ablation" / "paired_errors.csv")
    assert m["integrated_worse_on_shared_cells"] == [
        r.method for r in paired.itertuples() if r.method in SINGLE_CUE_METHODS and r.common_cells >= MIN_SHARED_CELLS
        and not r.reference_mean_abs_rel_error <= r.mean_abs_rel_error]
    # each map merged at least one and at most one patch per scan step into the cells they share
    shared_rows = paired[paired["common_cells"] > 0]
    for column in ("mean_patches", "reference_mean_patches"):
        assert shared_rows[column].between(1, m["scan_steps"]).all(), column
    for name, beats in (("integrated", m["integrated_beats_every_single_cue_on_coverage"]),
                        ("integrated_full_grid", m["integrated_full_grid_beats_every_single_cue_on_coverage"])):
        assert set(m[f"{name}_worse_on_shared_cells"]) <= set(SINGLE_CUE_METHODS)
        assert m[f"{name}_claim_holds"] is (beats and not m[f"{name}_worse_on_shared_cells"])
    # the full mode on its own scan: its single cues revisited its views; scored against truth it maps
    # more than every one of them (measured 0.389 against 0.383 for the focus grid, quick) and on the
    # cells shared with uniform stereo its error is that of a stereo map (measured 3.4e-4)
    full = m["full_scan"]
    assert set(full["ablation"]) == set(SINGLE_CUE_METHODS) | {"integrated_full"}
    assert full["ablation"]["stereo_uniform"]["frames"] == 2 * full["scan_steps"] == 2 * full["fixations_run"]
    assert full["ablation"]["integrated_full"]["coverage"] > 3 * integrated["coverage"]
    assert full["not_beaten_on_coverage"] == [k for k in SINGLE_CUE_METHODS if not full["ablation"][
        "integrated_full"]["coverage"] > full["ablation"][k]["coverage"]]
    assert 0 < full["paired_errors"]["stereo_uniform"]["integrated_mean_abs_rel_error"] < 1e-3
    paired_full = pd.read_csv(quick_results / "07_integration_ablation" / "paired_errors_full_scan.csv")
    assert m["integrated_full_worse_on_shared_cells"] == [
        r.method for r in paired_full.itertuples() if r.common_cells >= MIN_SHARED_CELLS
        and not r.reference_mean_abs_rel_error <= r.mean_abs_rel_error]
    assert m["integrated_full_claim_holds"] is (not full["not_beaten_on_coverage"]
                                                and not m["integrated_full_worse_on_shared_cells"])
    # on every scene of the sweep: here the quick sweep's lab ablations (one fixation), read back; each
    # map's row is that of its scan
    raw = pd.read_csv(quick_sweep)
    rows = raw[raw["stage"] == "ablation"].assign(scan=lambda t: t["scan"].fillna("paper")).set_index("scan")
    gallery = m["gallery"]["lab"]
    for name, scan in (("integrated", "paper"), ("integrated_full_grid", "paper"), ("integrated_full", "full")):
        row = rows.loc[scan]
        assert gallery[name]["seeds"] == 1
        assert gallery[name]["claim_holds"] == int(bool(row[f"{name}.claim_holds"]))
        assert gallery[name]["coverage_median"] == pytest.approx(row[f"ablation.{name}.coverage"], rel=1e-9)
    assert gallery["integrated_full"]["best_single_cue_coverage_median"] == pytest.approx(
        max(rows.loc["full", f"ablation.{k}.coverage"] for k in SINGLE_CUE_METHODS), rel=1e-9)
    # scored against truth by the sweep's stage: one fixation's full grid maps more than the paper's
    # rectangle (measured 0.178 against 0.039), and on the cells they share a focus grid's error is
    # many times the map's (measured ratios 0.01 to 0.06)
    assert gallery["integrated_full_grid"]["coverage_median"] > 2 * gallery["integrated"]["coverage_median"] > 0.01
    shared = pd.read_csv(quick_results / "07_integration_ablation" / "gallery_shared_cells.csv")
    focus = shared[shared["cue"].isin(["focus_only", "focus_only_fine"])]
    assert len(focus) == 6 and (focus["error_ratio_median"] < 0.3).all()
    assert (quick_results / "07_integration_ablation" / "gallery_claims.png").is_file()


# ------------------------------------------------------------------ 08 robustness
@pytest.mark.notebooks
def test_08_robustness(quick_results, quick_sweep):
    import pandas as pd

    m = metrics_of(quick_results, "08_robustness")
    raw = pd.read_csv(quick_sweep)
    # every row of the table was read, none failed: 6 focus tasks, 23 reconstructions (one verged, one with
    # image-structure targets, one joint, twelve full-grid with surface continuation, five of them with
    # visibility = home, two with monocular views (105 and 35 mm), four with near = stereo and two of those
    # with stereo = verged_near, which the
    # summaries of the paper's loop leave out: lab paper and full grid still have 2 seeds each), two
    # ablations (both scans)
    assert m["rows_read"] == len(raw) == 31 and m["failed_tasks"] == 0
    assert m["rows_by_stage"] == {"focus": 6, "reconstruct": 23, "ablation": 2}
    lab, other = m["by_scene"]["lab"], m["by_scene"]["no_barrel"]
    assert lab["paper"]["seeds"] == lab["full_grid"]["seeds"] == 2 and other["paper"]["seeds"] == 1
    # the medians are the table's, recomputed here from the CSV (lab, paper, noise 1)
    rows = raw[(raw["stage"] == "reconstruct") & raw["scene"].str.endswith("/lab.toml", na=False) & (raw["mode"] == "paper")
               & (raw["noise_sigma"] == 1.0) & (raw["stereo"] == "reset") & (raw["targets"] == "geometry")
               & (raw["estimation"] == "two_step")]
    assert lab["paper"]["coverage_median"] == pytest.approx(rows["coverage"].median(), rel=1e-9)
    worst = rows.loc[rows["field_mean_abs_rel_error"].idxmax()]
    assert lab["paper"]["field_mean_abs_rel_error_worst"] == pytest.approx(worst["field_mean_abs_rel_error"], rel=1e-9)
    assert lab["paper"]["field_mean_abs_rel_error_worst_seed"] == worst["seed"]
    # against truth, one fixation a run: the first fixation lands on every lab seed and its patch
    # is accurate (measured map error 3.9e-4 paper, 6.1e-4 full grid: bounds the claim's 1.5e-3);
    # the full grid covers more than the paper's rectangle (measured 17.7 % against 3.9 %)
    for mode in ("paper", "full_grid"):
        assert lab[mode]["first_fixation_failed"] == 0 and lab[mode]["first_patch_empty"] == 0
        assert lab[mode]["all_fixations_succeeded"] == 1.0
        assert 0 < lab[mode]["field_mean_abs_rel_error_median"] <= 1.5e-3
        assert lab[mode]["field_gross_error_fraction_median"] <= 1e-3
    assert lab["full_grid"]["coverage_median"] > 2 * lab["paper"]["coverage_median"] > 0
    # the noise series has each level, focus and map; the focus search stays within the claim's 0.3 %
    series = m["noise_series"]
    assert set(series["median_abs_rel_depth_error_105mm_held_out"]) == {"0", "1", "2"}
    assert set(series["field_mean_abs_rel_error"]) == {"0", "1", "2"}
    assert series["median_abs_rel_depth_error_105mm_held_out"]["1"]["seeds"] == 2
    assert all(v["median"] <= 3e-3 for v in series["median_abs_rel_depth_error_105mm_held_out"].values())
    assert series["coverage"]["1"]["seeds"] == 2 and series["coverage"]["0"]["seeds"] == 1
    # the claims on the lab seeds: every selector names a column of a real table, the barrel is
    # fixated first on both seeds, and the map claims fail their coverage floor (0.2 of the
    # field) after one fixation: the floor is part of the criterion
    k_of_n = m["claims_k_of_n"]
    swept = {c.metric for c in CONFIG.claims if c.sweep}
    assert set(k_of_n) == swept
    for metric in ("first_fixation_object", "occlusion_side_correct", "patch_mean_abs_rel_error",
                   "median_abs_rel_depth_error_105mm_held_out", "fixation_range_rel_error"):
        assert k_of_n[metric] == {"k": 2, "n": 2, "holds_for_seed_0": True}, metric
    assert k_of_n["field_mean_abs_rel_error"]["k"] == 0 and k_of_n["field_mean_abs_rel_error"]["n"] == 2
    claims = pd.read_csv(quick_results / "08_robustness" / "claims_k_of_n.csv")
    assert not claims["note"].str.startswith("undecidable").any()
    _check_budget(m, raw, quick_results / "08_robustness")
    _check_visibility(m, raw, quick_results / "08_robustness")
    _check_monocular(m, raw, quick_results / "08_robustness")
    _check_near(m, raw, quick_results / "08_robustness")


def _check_budget(m, raw, out):
    """08's fixation budget on the quick sweep: the two-fixation run beside the one-fixation run (lab, seed 0)."""
    import pandas as pd

    assert m["budget_fixations"] == 2 and m["reference_fixations"] == 1
    assert m["budget_after_failure"] == "retry_registration"
    assert m["budget_by_loop"]["retry"] == {}       # the quick sweep has no row retrying after every failure
    grown = raw[(raw["stage"] == "reconstruct") & (raw["mode"] == "full_grid") & (raw["continuation"] == "planes")
                & (raw["visibility"] != "home") & (raw["monocular"].fillna(0) == 0)]
    by_cause = grown["after_failure"] == "retry_registration"
    one = grown[(grown["fixations"] == 1) & ~by_cause].iloc[0]
    two = grown[(grown["fixations"] == 2) & by_cause].iloc[0]
    # no fixation failed on the lab: the rule after a failure changed nothing, row for row
    assert two["coverage"] == grown[(grown["fixations"] == 2) & ~by_cause].iloc[0]["coverage"]
    assert m["budget_by_loop"]["leave"]["lab"]["coverage"] == pytest.approx(two["coverage"], rel=1e-9)
    lab = m["budget"]["lab"]
    # the same code made both rows, so the long run begins with the short one: its coverage after one
    # fixation is the short run's, and the frames it adds are its second fixation's (measured: 0.201 -> 0.40)
    assert lab["seeds"] == 1 and lab["same_first_fixations"] == 1
    assert lab["coverage_at_reference"] == pytest.approx(one["coverage"], rel=1e-9)     # metrics.json: 10 digits
    assert lab["coverage"] == pytest.approx(two["coverage"], rel=1e-9) and lab["coverage"] > 1.5 * one["coverage"]
    assert lab["extra_frames"] == two["frames"] - one["frames"] > 0
    assert lab["frames_per_added_percent"] == pytest.approx(
        lab["extra_frames"] / (100 * (two["coverage"] - one["coverage"])))
    # against truth: two fixations map the lab accurately (the error bounds: 0.10 % mean, 0.1 % gross)
    assert lab["field_mean_abs_rel_error_worst"] <= 1e-3 and lab["field_gross_error_fraction_worst"] <= 1e-3
    # the lab's field is textured everywhere; the per-object shares of the field it covered sum to its coverage
    # (the medians of one seed are that seed's figures)
    assert m["textured_bound"] == {"lab": 1.0}
    losses = pd.read_csv(out / "coverage_loss_by_object.csv")
    assert losses["field_share"].sum() == pytest.approx(1.0)
    assert losses["covered_share"].sum() == pytest.approx(two["coverage"], rel=1e-6)
    assert m["coverage_lost_most"]["lab"] == losses.iloc[0]["object"]
    # without its barrel the lab's first fixation is the rear wall: no occlusion to find
    no_barrel = raw[raw["scene"].str.endswith("no_barrel.toml", na=False)]
    assert set(no_barrel["first_fixation_object"]) == {"rear_wall"}


def _check_visibility(m, raw, out):
    """08's home-visibility section on the quick sweep: the lab's one- and two-fixation runs with and without."""
    import pandas as pd

    grown = raw[(raw["stage"] == "reconstruct") & (raw["mode"] == "full_grid") & (raw["continuation"] == "planes")
                & (raw["monocular"].fillna(0) == 0)]
    home = grown[grown["visibility"] == "home"]
    for loop, fixations, after_failure in (("six", 1, "leave"), ("budget", 2, "retry_registration")):
        lab = m["visibility"][loop]["by_scene"]["lab"]
        mine = home[(home["fixations"] == fixations) & (home["after_failure"] == after_failure)].iloc[0]
        plain = grown[(grown["fixations"] == fixations) & (grown["after_failure"] == after_failure)
                      & (grown["visibility"] != "home")].iloc[0]
        assert lab["home"]["seeds"] == lab["none"]["seeds"] == 1
        assert lab["home"]["coverage"] == pytest.approx(mine["coverage"], rel=1e-9)
        assert lab["none"]["coverage"] == pytest.approx(plain["coverage"], rel=1e-9)
        assert lab["home"]["frames_change"] == mine["frames"] - plain["frames"]
        # against truth: the lab has no thin occluder; the home map is as accurate and covers about as much
        # (measured after one fixation: 0.210 against 0.201, the fine lattice matching more of the box)
        assert lab["home"]["coverage"] >= 0.95 * lab["none"]["coverage"]
        assert lab["home"]["field_gross_error_fraction_worst"] <= 1e-3
        assert (out / f"visibility_{loop}.png").is_file()
    table = pd.read_csv(out / "visibility_summary.csv")
    assert set(table["visibility"]) == {"none", "home"} and set(table["fixations"]) == {1, 2}


def _check_near(m, raw, out):
    """08's near section on the quick sweep: the lab's two-fixation loop with near = stereo. Nothing in the lab
    is nearer than the lenses focus (its nearest surface is 2.0 m away), so by truth the runs are the same."""
    import pandas as pd

    for visibility in ("none", "home"):
        lab = m["near"]["by_scene"][visibility]["lab"]
        assert lab["stereo"]["seeds"] == lab["none"]["seeds"] == 1
        assert lab["stereo"]["coverage"] == lab["none"]["coverage"] > 0.1
        assert lab["stereo"]["frames_change"] == 0
    assert m["near"]["home_coverage_gain_min"] == 0.0
    stereo = raw[(raw["stage"] == "reconstruct") & (raw["near"] == "stereo") & (raw["stereo"] == "reset")]
    assert len(stereo) == 2 and set(stereo["visibility"]) == {"none", "home"}
    table = pd.read_csv(out / "near_summary.csv")
    assert set(table["near"]) == {"none", "stereo"} and (out / "near_fixation.png").is_file()
    # the lab's fixations are all farther than 1.48 m, where the reset pair shares more than half its
    # columns: stereo = verged_near keeps the reset pair, and the run is the same
    for visibility in ("none", "home"):
        lab = m["near_verged"]["by_scene"][visibility]["lab"]
        assert lab["verged_near"]["seeds"] == lab["reset"]["seeds"] == 1
        assert lab["verged_near"]["coverage"] == lab["reset"]["coverage"] > 0.1
        assert lab["verged_near"]["frames_change"] == 0
    assert m["near_verged"]["home_scenes"] == 1 and m["near_verged"]["home_coverage_gain_min"] == 0.0
    assert set(pd.read_csv(out / "near_verged_summary.csv")["stereo"]) == {"reset", "verged_near"}
    assert (out / "near_verged.png").is_file()


def _check_monocular(m, raw, out):
    """08's monocular section on the quick sweep: two views after the lab's two-fixation loop."""
    import pandas as pd

    rows = raw[(raw["stage"] == "reconstruct") & (raw["monocular"].fillna(0) == 2)]
    assert len(rows) == 2 and m["monocular_views"] == 2 and set(rows["monocular_zoom"]) == {105.0, 35.0}
    row = rows[rows["monocular_zoom"] == 105.0].iloc[0]
    plain = raw[(raw["stage"] == "reconstruct") & (raw["fixations"] == 2) & (raw["visibility"] != "home")
                & (raw["after_failure"] == "retry_registration") & (raw["monocular"].fillna(0) == 0)].iloc[0]
    # the loop before the views is the same task's loop without them, and both are scored by truth
    assert row["monocular.before.coverage"] == pytest.approx(plain["coverage"], rel=1e-12)
    assert row["monocular.views"] == 2 and row["monocular.frames"] > 0
    lab = m["monocular"]["by_scene"]["lab"]
    assert lab["seeds"] == 1 and lab["coverage_after"] == pytest.approx(row["coverage"], rel=1e-9)
    # measured: 2 views, 83 frames, 1 660 cells added, all within 1 % (coverage 0.389 -> 0.403)
    assert lab["coverage_gain"] >= 0.005 and lab["added_cells"] >= 500
    assert lab["added_within_1pct"] >= 0.95 and lab["added_gross"] <= 0.01
    assert m["monocular"]["min_scene_median_added_within_1pct"] == lab["added_within_1pct"]
    assert (out / "monocular_views.png").is_file()
    assert list(pd.read_csv(out / "monocular_summary.csv")["scene"]) == ["lab"]
    _check_wide_monocular(m, rows[rows["monocular_zoom"] == 35.0].iloc[0], row, out)


def _check_wide_monocular(m, wide, long, out):
    """08's views at 35 mm beside those at 105 mm: the same loop, then two views each (lab, seed 0)."""
    import pandas as pd

    assert m["monocular_wide_views"] == 2 and m["monocular_wide_zoom_mm"] == 35.0
    assert wide["monocular.before.coverage"] == long["monocular.before.coverage"]     # the same loop's map
    lab = m["monocular_wide"]["by_scene"]["lab"]
    assert lab["seeds"] == 1 and lab["coverage_after"] == pytest.approx(wide["coverage"], rel=1e-9)
    # against truth: what the wide views added is as accurate as the long views' (the claim's 95 %)
    assert lab["added_within_1pct"] >= 0.95 and lab["added_gross"] <= 0.01
    comparison = pd.read_csv(out / "monocular_zoom_comparison.csv")
    assert list(comparison["scene"]) == ["lab"] and comparison["seeds"].tolist() == [1]
    assert comparison["coverage_after_wide"].iloc[0] == pytest.approx(wide["coverage"], rel=1e-6)
    assert comparison["coverage_after_long"].iloc[0] == pytest.approx(long["coverage"], rel=1e-6)
    assert m["monocular_zoom_comparison"]["pairs"] == 1
    assert (out / "monocular_wide_views.png").is_file()


@pytest.mark.notebooks
def test_08_robustness_without_a_table_says_run_make_sweep(tmp_path, capsys):
    status = main(["reproduce", "--quick", "--only", "08_robustness", "--results", str(tmp_path),
                   "-p", "SWEEP_TABLE", str(tmp_path / "no_such_table.csv")])
    err = capsys.readouterr().err
    assert status == 1
    assert "FileNotFoundError: no sweep table" in err and "run `make sweep`" in err


@pytest.mark.notebooks
def test_09_future_work(quick_results, quick_sweep):
    import pandas as pd

    m = metrics_of(quick_results, "09_future_work")
    runs = m["variants"]
    assert set(runs) == {"paper", "verged", "image_criteria", "joint"} and m["fixations"] == 2
    paper = runs["paper"]
    # against truth, two fixations of the paper's loop (measured: coverage 12.7 %, error 4.7e-4, no gross)
    assert paper["successful_fixations"] == 2 and paper["coverage"] > 0.05
    assert paper["field_mean_abs_rel_error"] <= 1.5e-3 and paper["field_gross_error_fraction"] <= 1e-3
    assert paper["fixations_to_reach_paper"] == 2 and len(paper["coverage_by_fixation"]) == 2
    # verged stereo is as accurate where it maps (measured 4.2e-4 over 4.0 % of the field) and grabs no more
    # frames for its stereo pair than the reset pair does (measured 13 per successful fixation, both)
    verged = runs["verged"]
    assert verged["coverage"] > 0.02 and verged["field_mean_abs_rel_error"] <= 1.5e-3
    assert verged["field_gross_error_fraction"] <= 1e-3
    assert (verged["frames_stereo_per_fixation"] * verged["fixations"] / max(verged["successful_fixations"], 1)
            <= paper["frames_stereo_per_fixation"] * paper["fixations"] / paper["successful_fixations"])
    assert runs["image_criteria"]["field_mean_abs_rel_error"] <= 1.5e-3
    # the joint criterion on the same pairs: as accurate, and no frame added (measured: the same 2 x 102 frames)
    joint = runs["joint"]
    assert joint["successful_fixations"] == 2 and joint["field_mean_abs_rel_error"] <= 1.5e-3
    assert joint["field_gross_error_fraction"] <= 1e-3 and joint["frames"] == paper["frames"]
    # the sweep's verged row beside the reset rows of the same scene, medians recomputed from the CSV
    raw = pd.read_csv(quick_sweep)
    lab = raw[(raw["stage"] == "reconstruct") & raw["scene"].str.endswith("/lab.toml", na=False)
              & (raw["mode"] == "paper") & (raw["noise_sigma"] == 1.0)]
    sweep = m["sweep_verged"]
    assert sweep["lab.verged"]["seeds"] == 1 and sweep["lab.reset"]["seeds"] == 2
    assert sweep["lab.verged"]["coverage"] == pytest.approx(float(lab[lab["stereo"] == "verged"]["coverage"].iloc[0]))
    # the other extensions' rows are in neither side of that comparison, and each has its own
    paper_rows = lab[(lab["stereo"] == "reset") & (lab["targets"] == "geometry") & (lab["estimation"] == "two_step")]
    assert len(paper_rows) == 2 and len(lab[lab["stereo"] == "reset"]) == 4
    assert sweep["lab.reset"]["coverage"] == pytest.approx(paper_rows["coverage"].median())
    for key, column, value in (("sweep_image_targets", "targets", "image"), ("sweep_joint", "estimation", "joint")):
        mine = m[key]
        assert mine[f"lab.{value}"]["seeds"] == 1 and mine[f"lab.{value}"]["paired_seeds"] == 1
        assert mine[f"lab.{value}"]["coverage"] == pytest.approx(float(lab[lab[column] == value]["coverage"].iloc[0]))
    # surface continuation against the full grid's matching alone, on the full-grid rows
    full = raw[(raw["stage"] == "reconstruct") & raw["scene"].str.endswith("/lab.toml", na=False)
               & (raw["mode"] == "full_grid") & (raw["fixations"] == 1)]   # not 08's two-fixation budget
    mine = m["sweep_continuation"]
    assert mine["lab.planes"]["seeds"] == 1 and mine["lab.planes"]["paired_seeds"] == 1
    assert mine["lab.none"]["seeds"] == 2
    grown = full[full["continuation"] == "planes"]
    assert mine["lab.planes"]["coverage"] == pytest.approx(float(grown["coverage"].iloc[0]))
    # against truth, one fixation: the continuation maps more of the field within 1 % than the matching alone
    # on the same seed, and as accurately (measured on seed 0: coverage 0.178 -> 0.201, error 6.1e-4 -> 4.8e-4,
    # gross 0 -> 2.5e-4, the same 102 frames)
    alone = full[(full["continuation"] != "planes") & (full["seed"] == 0)]
    assert float(grown["coverage"].iloc[0]) > float(alone["coverage"].iloc[0])
    assert float(grown["field_mean_abs_rel_error"].iloc[0]) <= 1.5e-3
    assert float(grown["field_gross_error_fraction"].iloc[0]) <= 1e-3
    # the report's future-work section shows each item with the figures of this run
    report = (quick_results / "README.md").read_text().split("## The paper's future work")[1].split("## Notebooks")[0]
    for item in CONFIG.future_work:
        assert item.statement.replace("|", "\\|") in report
    assert f"coverage {paper['coverage']:.1%} → {verged['coverage']:.1%}" in report
    assert "lab: coverage" in report


@pytest.mark.notebooks
def test_report_measures_every_claim_of_the_notebooks_run(quick_results):
    """Every claim of a notebook that ran has a row with its measured value and a verdict
    that follows from metrics.json; claims that do not hold are reported, not hidden."""
    report = (quick_results / "README.md").read_text()
    claims_part = report.split("## Set-up facts")[0]
    for claim in CONFIG.claims:
        path = quick_results / claim.notebook / "metrics.json"
        if not path.is_file():
            continue
        row = next(line for line in claims_part.splitlines() if f"| {claim.kind} | `{claim.metric}`" in line)
        value, holds = rep.evaluate_claim(claim, json.loads(path.read_text()))
        assert holds is not None, f"claim not measured: {row}"
        assert ("| yes |" if holds else "| **no** |") in row, row
        if (claim.notebook, claim.metric) not in MAY_NOT_HOLD:
            assert holds, f"claim not holding in quick mode: {row}"
        if claim.figure:
            assert (quick_results / claim.notebook / claim.figure).is_file()
    # every accuracy claim states its coverage; facts are in their own table, none of them a claim
    assert all(c.coverage_metric and c.coverage_min is not None for c in CONFIG.claims if c.kind == "accuracy")
    facts_part = report.split("## Set-up facts")[1].split("## Notebooks")[0].split("## The paper's future work")[0]
    for fact in CONFIG.facts:
        if (quick_results / fact.notebook / "metrics.json").is_file():
            assert fact.statement.replace("|", "\\|") in facts_part
            assert "not as described" not in facts_part and "not measured" not in facts_part


@pytest.mark.notebooks
def test_the_loop_and_the_ablation_are_deterministic(quick_results, quick_sweep, tmp_path):
    """Same parameters, same bytes: notebooks 05 (the loop) and 07 (the ablation) run again."""
    again = tmp_path / "again"
    calibration = quick_results / "02_focus_search" / "focus_calibration.json"
    # the same calibration path as the first run, so that calibration_source is the same too, and the
    # same sweep table (07 reads its ablation rows)
    assert main(["reproduce", "--quick", "--only", "05_six_fixation_map", "07_integration_ablation",
                 "--jobs", "2", "--results", str(again), "-p", "FOCUS_CALIBRATION", str(calibration),
                 "-p", "SWEEP_TABLE", str(quick_sweep)]) == 0
    for name, files in (("05_six_fixation_map", ("metrics.json", "evaluation_by_fixation.csv", "occlusion_log.csv")),
                        ("07_integration_ablation", ("metrics.json", "scan.csv", "paired_errors.csv"))):
        for file in files:
            assert (again / name / file).read_bytes() == (quick_results / name / file).read_bytes(), f"{name}/{file}"


# ------------------------------------- the truth behind notebook 01 can say "no" too
def test_left_centre_is_visible_without_the_barrel():
    data = {"scene": {"name": "wall only"},
            "objects": [{"name": "rear_wall", "type": "plane", "corner": [-3.0, -1.5, 3.6],
                         "edge_u": [6.0, 0.0, 0.0], "edge_v": [0.0, 2.5, 0.0]}]}
    world = VirtualHead(scene_from_dict(data), seed=0)
    vis = evaluate.left_centre_visibility(world.truth, world.device.state)
    assert vis["object"] == "rear_wall" and not vis["blocked"] and vis["hidden_from_right"] is False
    # and the projection into the right image is the parallel-axes disparity f B / Z
    f_px = 0.0175 / (6.6e-3 / 512)
    assert math.isclose(vis["left_pixel"][1] - vis["right_pixel"][1], f_px * 0.28 / 3.6, rel_tol=1e-9)


@pytest.mark.parametrize("diameter", [1.0, 5.0, 15.0])
def test_blur_measurement_recovers_a_disk_made_by_shifts(diameter):
    """A disk blur built as the average of sub-pixel shifted copies (polar quadrature over
    the disk, spline shifts; no transfer function) is measured within 3 %."""
    from scipy import ndimage

    rng = np.random.default_rng(1)
    margin, size = 18, 48
    sharp = ndimage.gaussian_filter(rng.normal(128, 60, (size + 2 * margin,) * 2), 2.0)
    R, rings = diameter / 2, 10
    acc, total = np.zeros_like(sharp), 0.0
    for i in range(rings):
        r = (i + 0.5) / rings * R
        m = max(8, int(round(2 * np.pi * r / (R / rings))))
        weight = 2 * np.pi * r * (R / rings) / m          # ring area shared by its points
        for phi in (np.arange(m) + 0.5 * (i % 2)) * 2 * np.pi / m:
            acc += weight * ndimage.shift(sharp, (r * np.sin(phi), r * np.cos(phi)), order=3, mode="nearest")
            total += weight
    blurred = (acc / total)[margin:-margin, margin:-margin]
    measured, _ = evaluate.measure_blur_diameter(blurred, sharp, margin=margin, max_diameter_px=24.0)
    assert abs(measured - diameter) / diameter < 0.03


def test_defocus_check_rejects_bad_input():
    with pytest.raises(ValueError, match="distances_m must be finite distances in metres greater than 0.2"):
        evaluate.defocus_check([0.1])
    with pytest.raises(ValueError, match="side must be 'left' or 'right'"):
        evaluate.defocus_check([2.0], side="centre")
    with pytest.raises(ValueError, match="blur_px must be positive"):
        evaluate.distances_for_blur([0.0], zoom_m=0.105, f_number=2.8, focus_distance_m=2.6)
