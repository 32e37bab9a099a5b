"""The figure modules (vsrlib.figures) draw what they are given: axes, labels and data ranges.

Each figure is drawn from small inputs made here (tables, a synthetic map, a head state)
and read back from the matplotlib objects: which axes exist, what they are labelled, and
that the plotted data are the inputs (in the units the labels say), not just that a
figure came back.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402

from vsrlib.common.head import BASELINE_M, HeadState, command  # noqa: E402
from vsrlib.figures import ablation as ablation_figures  # noqa: E402
from vsrlib.figures import fixation as fixation_figures  # noqa: E402
from vsrlib.figures import focus as focus_figures  # noqa: E402
from vsrlib.figures import imaging as imaging_figures  # noqa: E402
from vsrlib.figures import mapping as mapping_figures  # noqa: E402
from vsrlib.figures import precision as precision_figures  # noqa: E402
from vsrlib.figures import stereo as stereo_figures  # noqa: E402
from vsrlib.observer.map.field import directions_from_angles  # noqa: E402
from vsrlib.observer.map.patch import SurfacePatch  # noqa: E402
from vsrlib.observer.map.surface_map import SurfaceMap  # noqa: E402
from vsrlib.world.scene import load_scene  # noqa: E402


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def line_data(ax, label):
    """(x, y) of the line with this legend label."""
    for line in ax.get_lines():
        if line.get_label() == label:
            return np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
    raise AssertionError(f"no line labelled {label!r}; lines: {[l.get_label() for l in ax.get_lines()]}")


def bar_heights(ax):
    return [p.get_height() for p in ax.patches if isinstance(p, matplotlib.patches.Rectangle)]


# -------------------------------------------------------------------------- precision
def precision_table(kept, error, gross):
    return pd.DataFrame({"strictness": [0.0, 1.0, 2.0], "kept_fraction": kept, "mean_abs_rel_error": error,
                         "gross_error_fraction": gross, "coverage": kept})


def test_precision_coverage_draws_percent_against_percent_and_circles_the_filter_in_use():
    curves = {"map": precision_table([0.30, 0.25, 0.20], [0.0010, 0.0006, 0.0005], [0.002, 0.0, 0.0])}
    fig = precision_figures.plot_precision_coverage(curves, xlabels={"map": "of the field"})
    error_ax, gross_ax = fig.axes
    assert "kept (%)" in error_ax.get_xlabel() and "error" in error_ax.get_ylabel()
    assert "gross" in gross_ax.get_ylabel()
    x, y = line_data(error_ax, "map (of the field)")
    np.testing.assert_allclose(x, [20, 25, 30])            # sorted by the fraction kept, in percent
    np.testing.assert_allclose(y, [0.05, 0.06, 0.10])
    _, g = line_data(gross_ax, "map (of the field)")
    np.testing.assert_allclose(g, [0.0, 0.0, 0.2])
    circled = [l for l in error_ax.get_lines() if l.get_markersize() > 10]
    assert len(circled) == 1 and np.allclose(circled[0].get_xdata(), [25]) and np.allclose(circled[0].get_ydata(), [0.06])
    assert error_ax.get_xlim()[0] == 0 and error_ax.get_ylim()[0] == 0


def test_precision_coverage_refuses_a_table_without_its_columns():
    with pytest.raises(ValueError, match=r"curve 'map' lacks the column\(s\) \['gross_error_fraction'\]"):
        precision_figures.plot_precision_coverage({"map": pd.DataFrame(
            {"strictness": [1.0], "kept_fraction": [0.2], "mean_abs_rel_error": [0.001]})})
    with pytest.raises(ValueError, match="curves must be a non-empty dict"):
        precision_figures.plot_precision_coverage({})


# ---------------------------------------------------------------------------- mapping
def test_coverage_figure_draws_each_mode_and_its_mapped_share_with_no_typed_thresholds():
    table = pd.DataFrame({"fixation": [1, 2, 3], "coverage": [0.1, 0.2, 0.25], "mapped_fraction": [0.12, 0.22, 0.3],
                          "mean_abs_rel_error": [4e-4, 5e-4, 6e-4], "gross_error_fraction": [0.0, 0.0, 1e-4]})
    fig = mapping_figures.plot_coverage({"paper": table})
    cov_ax, err_ax, gross_ax = fig.axes
    x, y = line_data(cov_ax, "paper")
    np.testing.assert_allclose(x, [1, 2, 3])
    np.testing.assert_allclose(y, [10, 20, 25])
    _, mapped = line_data(cov_ax, "paper: mapped (any estimate)")
    np.testing.assert_allclose(mapped, [12, 22, 30])
    np.testing.assert_allclose(line_data(err_ax, "paper")[1], [0.04, 0.05, 0.06])
    assert cov_ax.get_ylim() == (0, 100) and all(ax.get_xlabel() == "fixations" for ax in fig.axes)
    # reference lines only when asked for (the claims' thresholds live in reproduce.toml)
    assert len(err_ax.get_lines()) == 1
    fig = mapping_figures.plot_coverage({"paper": table}, error_limit=0.0015)
    np.testing.assert_allclose(line_data(fig.axes[1], "limit 0.15 %")[1], [0.15, 0.15])


def synthetic_map(range_m=2.5):
    """A map of one frontal patch at ``range_m`` over azimuth -5..5 deg, elevation -2..2 deg."""
    az, el = np.meshgrid(np.radians(np.arange(-5, 5, 0.05)), np.radians(np.arange(-2, 2, 0.05)))
    P = directions_from_angles(az, el).reshape(-1, 3) * range_m
    m = SurfaceMap()
    eye = np.eye(4)
    m.add_patch(SurfacePatch(points_home=P, confidence=np.ones(len(P)), fixation=0, cue="stereo",
                             left_cam2home=eye, right_cam2home=eye, zoom_m=0.0175))
    return m


def test_map_panorama_shows_disparity_of_the_range_over_the_field():
    m = synthetic_map(2.5)
    fig = mapping_figures.plot_map_panorama(m, quantity="disparity")
    ax = fig.axes[0]
    assert ax.get_xlabel().startswith("azimuth") and ax.get_ylabel().startswith("elevation")
    image = ax.get_images()[0].get_array()
    shown = np.asarray(image.compressed() if np.ma.isMaskedArray(image) else image[np.isfinite(image)])
    f_px = 0.0175 / (6.6e-3 / 512)
    # every mapped cell shows f B / range at 17.5 mm (about 152 px at 2.5 m)
    np.testing.assert_allclose(shown, f_px * BASELINE_M / 2.5, rtol=1e-6)
    assert ax.get_xlim() == (-33.0, 33.0) and ax.get_ylim() == (-13.0, 13.0)
    assert fig.axes[1].get_ylabel() == "f B / range at 17.5 mm (px)"
    with pytest.raises(ValueError, match="quantity must be"):
        mapping_figures.plot_map_panorama(m, quantity="colour")


# --------------------------------------------------------------------------- ablation
def test_ablation_bars_draw_one_bar_per_method_and_panel():
    table = pd.DataFrame({"method": ["focus_only", "integrated"], "cue": ["focus", "integrated"],
                          "coverage": [0.3, 0.25], "mean_abs_rel_error": [0.03, 5e-4],
                          "gross_error_fraction": [0.2, 0.0], "frames": [60, 500]})
    fig = ablation_figures.plot_ablation_bars(table)
    panels = [ax for ax in fig.axes if ax.get_xlabel()]
    assert [ax.get_xlabel() for ax in panels] == ["coverage of the field (within 1 %)", "mean |relative depth error|",
                                                  "gross errors (> 5 %) of the map", "frames grabbed"]
    widths = [[p.get_width() for p in ax.patches] for ax in panels]
    np.testing.assert_allclose(widths[0], [0.3, 0.25])
    np.testing.assert_allclose(widths[3], [60, 500])
    assert [t.get_text() for t in panels[0].get_yticklabels()] == ["focus_only", "integrated"]
    with pytest.raises(TypeError, match="table must be the DataFrame"):
        ablation_figures.plot_ablation_bars(table.drop(columns="frames"))


# ----------------------------------------------------------------------------- stereo
def test_motorcycle_table_colours_rows_by_their_prior_and_labels_the_values():
    table = pd.DataFrame({"method": ["seeded_opencv_oracle", "seeded_opencv_pair", "sgbm_full"],
                          "prior": ["oracle", "pair", "none"], "bad2": [0.18, 0.19, 0.183],
                          "density": [0.9, 0.88, 0.88], "seconds": [0.1, 0.2, 0.05]})
    table.attrs.update(image_shape=(500, 741), half_width=15)
    fig = stereo_figures.plot_motorcycle_table(table)
    bad2_ax, density_ax = fig.axes          # the timings are not drawn: a committed figure is run-independent
    np.testing.assert_allclose(bar_heights(bad2_ax), [0.18, 0.19, 0.183])
    np.testing.assert_allclose(bar_heights(density_ax), [0.9, 0.88, 0.88])
    colours = [matplotlib.colors.to_hex(p.get_facecolor()) for p in bad2_ax.patches]
    assert len(set(colours)) == 3                                  # one colour per prior
    assert [t.get_text() for t in bad2_ax.texts] == ["0.180", "0.190", "0.183"]
    assert "oracle" in " ".join(t.get_text() for t in bad2_ax.get_legend().get_texts())
    assert "(500, 741)" in fig._suptitle.get_text() and "+-15 px" in fig._suptitle.get_text()


def test_coverage_bars_group_by_mode_without_a_typed_threshold():
    coverage = {"frontal": {"barrel": 0.0, "box": 0.84}, "integrated": {"barrel": 0.71, "box": 0.0}}
    fig = stereo_figures.plot_coverage_bars(coverage, title="t")
    ax = fig.axes[0]
    np.testing.assert_allclose(bar_heights(ax), [0.0, 0.84, 0.71, 0.0])
    assert [t.get_text() for t in ax.get_xticklabels()] == ["barrel", "box"] and ax.get_ylim() == (0, 1.05)
    assert not ax.get_lines()
    fig = stereo_figures.plot_coverage_bars(coverage, reference=0.1)
    np.testing.assert_allclose(fig.axes[0].get_lines()[0].get_ydata(), [0.1, 0.1])


# ------------------------------------------------------------------------------ focus
def depth_rows():
    rows = []
    for d, e in ((2.0, 0.001), (2.5, -0.002), (3.0, 0.0005)):
        rows.append({"distance_m": d, "criterion": "tenengrad", "zoom_mm": 105.0, "f_number": 2.8,
                     "noise_sigma": 1.0, "found": True, "rel_error": e, "frames": 11})
    rows.append({"distance_m": 3.5, "criterion": "tenengrad", "zoom_mm": 105.0, "f_number": 2.8,
                 "noise_sigma": 1.0, "found": False, "rel_error": float("nan"), "frames": 9})
    return rows


def test_depth_errors_plot_absolute_errors_on_a_log_scale_and_crosses_for_misses():
    fig = focus_figures.plot_depth_errors(depth_rows())
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    x, y = line_data(ax, "tenengrad")
    np.testing.assert_allclose(x, [2.0, 2.5, 3.0, 3.5])
    np.testing.assert_allclose(y[:3], [0.001, 0.002, 0.0005])
    misses = [l for l in ax.get_lines() if l.get_marker() == "x"]
    assert len(misses) == 1 and np.allclose(misses[0].get_xdata(), [3.5])
    np.testing.assert_allclose(line_data(ax, "Krotkov 1987: 2.5 % at 1-3 m")[1], [0.025, 0.025])


def test_calibration_out_of_sample_draws_errors_in_percent_at_their_distances():
    series = {"lens, fitted distances": ([1.5, 2.5, 4.5], [1e-4, -2e-4, 3e-4]),
              "lens, held out": ([2.0, 3.5], [5e-4, -1e-4])}
    fig = focus_figures.plot_calibration_out_of_sample(series, fitted_distances_m=[1.5, 2.5, 4.5])
    ax = fig.axes[0]
    x, y = line_data(ax, "lens, held out")
    np.testing.assert_allclose(x, [2.0, 3.5])
    np.testing.assert_allclose(y, [0.05, -0.01])
    held = next(l for l in ax.get_lines() if l.get_label() == "lens, held out")
    assert held.get_markerfacecolor() == "none" and held.get_linestyle() == "--"
    verticals = [l for l in ax.get_lines() if l.get_label().startswith("_") and np.ptp(l.get_xdata()) == 0]
    assert sorted(float(l.get_xdata()[0]) for l in verticals) == [1.5, 2.5, 4.5]
    assert "(%)" in ax.get_ylabel() and "distance (m)" in ax.get_xlabel()
    with pytest.raises(ValueError, match="series must be a non-empty dict"):
        focus_figures.plot_calibration_out_of_sample({})


def test_frames_per_estimate_is_a_histogram_of_the_rows():
    fig = focus_figures.plot_frames_per_estimate(depth_rows())
    ax = fig.axes[0]
    assert ax.get_xlabel() == "frames grabbed per estimate" and ax.get_ylabel() == "searches"
    counts = {round(p.get_x() + p.get_width() / 2): p.get_height() for p in ax.patches}
    # three searches took 11 frames and one 9; bins one frame wide from 1 to the most
    assert counts[11] == 3 and counts[9] == 1 and sum(counts.values()) == 4
    assert min(counts) == 1 and max(counts) == 11
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["105.0 mm f/2.8"]


# ---------------------------------------------------------------------------- imaging
def test_vergence_geometry_closes_the_triangle_and_the_figure_marks_it():
    state = command(HeadState(), vergence=math.radians(3.2))
    g = imaging_figures.vergence_geometry(state)
    assert g["a_rad"] + g["b_rad"] + g["v_rad"] == pytest.approx(math.pi)
    assert g["baseline_m"] == pytest.approx(BASELINE_M)
    # symmetric vergence: the point lies on the midline at (B / 2) / tan(v / 2)
    assert g["vergence_point_home"][0] == pytest.approx(0.0, abs=1e-9)
    assert g["vergence_distance_m"] == pytest.approx(BASELINE_M / 2 / math.tan(state.vergence_left), rel=1e-6)
    fig = imaging_figures.plot_vergence_geometry(state)
    full, zoom = fig.axes
    texts = " ".join(t.get_text() for t in zoom.texts)
    assert f"v = 180° - a - b = {math.degrees(g['v_rad']):.3f}°" in texts
    assert f"a = {math.degrees(g['a_rad']):.3f}°, b = {math.degrees(g['b_rad']):.3f}°" in texts
    # the baseline runs between the optic points, 0.14 m either side of the pan axis
    xs = np.concatenate([np.asarray(l.get_xdata(), float) for l in full.get_lines()])
    assert np.nanmin(xs) <= -BASELINE_M / 2 + 1e-6 and np.nanmax(xs) >= BASELINE_M / 2 - 1e-6
    assert full.get_xlabel() == "x (m, right)" and full.get_ylabel() == "z (m, forward)"
    with pytest.raises(TypeError, match="state must be a HeadState"):
        imaging_figures.vergence_geometry("pan 0")


def test_defocus_check_draws_measured_against_formula_with_the_tolerance():
    df = pd.DataFrame({"distance_m": [2.4, 2.5, 2.8], "formula_px": [4.0, 1.0, 8.0], "measured_px": [4.1, 1.02, 7.8],
                       "rel_error": [0.025, 0.02, 0.025]})
    fig = imaging_figures.plot_defocus_check(df, tolerance=0.1)
    ax1, ax2, ax3 = fig.axes
    assert ax1.get_xscale() == "log" and ax1.get_yscale() == "log"
    points = next(l for l in ax1.get_lines() if l.get_marker() == "o")
    np.testing.assert_allclose(points.get_xdata(), [4.0, 1.0, 8.0])
    np.testing.assert_allclose(points.get_ydata(), [4.1, 1.02, 7.8])
    np.testing.assert_allclose(line_data(ax2, "measured")[0], [2.4, 2.5, 2.8])   # sorted by distance
    assert ax3.get_title() == "largest relative error 0.025"
    np.testing.assert_allclose(line_data(ax3, "tolerance 10%")[1], [0.1, 0.1])


def test_top_view_draws_the_lab_to_scale_with_both_fields_of_view():
    scene = load_scene("scenes/lab.toml")
    fig = imaging_figures.plot_top_view(scene, HeadState())
    ax = fig.axes[0]
    assert "x" in ax.get_xlabel() and "z" in ax.get_ylabel()
    # the wall polygon spans x -3..3 at z = 3.6, the table box's footprint starts at (-1.2, 2.0)
    wall = np.asarray(ax.patches[0].get_xy(), float)
    assert wall[:, 0].min() == pytest.approx(-3.0) and wall[:, 0].max() == pytest.approx(3.0)
    assert wall[:, 1].max() == pytest.approx(3.6)
    assert ax.patches[1].get_xy() == pytest.approx((-1.2, 2.0))
    labels = [l.get_label() for l in ax.get_lines() if not l.get_label().startswith("_")]
    # both fields of view at 17.5 mm: 2 atan(3.3 mm / 17.5 mm) = 21.4 deg
    assert labels == ["left camera: optical axis, field of view 21.4°", "right camera: optical axis, field of view 21.4°"]
    assert ax.get_ylim() == pytest.approx((-0.4, 3.9))


# --------------------------------------------------------------------------- fixation
def test_pair_figure_shows_both_images_and_the_centre_window():
    left = np.full((64, 64), 40, np.uint8)
    right = np.full((64, 64), 200, np.uint8)
    fig = fixation_figures.plot_pair(left, right, title="pair", window_px=16)
    a, b = fig.axes
    assert a.get_title() == "left (64 x 64)" and b.get_title() == "right (64 x 64)"
    assert a.get_images()[0].get_array().mean() == 40 and b.get_images()[0].get_array().mean() == 200
    box = a.patches[0]
    assert (box.get_width(), box.get_height()) == (16, 16) and box.get_xy() == (23.5, 23.5)


def test_ncc_curve_marks_the_best_and_the_sub_step_vergence():
    curve = SimpleNamespace(vergence_rad=np.radians([3.0, 3.1, 3.2, 3.3]), score=np.array([0.2, 0.7, 0.8, 0.3]),
                            best_vergence_rad=math.radians(3.2), refined_vergence_rad=math.radians(3.17),
                            method="zncc")
    fig = fixation_figures.plot_ncc_curve(curve)
    ax = fig.axes[0]
    x, y = line_data(ax, "NCC of 48 x 48 centres")
    np.testing.assert_allclose(x, [3.0, 3.1, 3.2, 3.3])
    np.testing.assert_allclose(y, [0.2, 0.7, 0.8, 0.3])
    np.testing.assert_allclose(line_data(ax, "best step 3.20 deg")[0], [3.2, 3.2])
    np.testing.assert_allclose(line_data(ax, "sub-step 3.170 deg")[0], [3.17, 3.17])
    assert ax.get_ylabel() == "NCC (zncc)"
    empty = fixation_figures.plot_ncc_curve(None)
    assert "no registration" in empty.axes[0].texts[0].get_text()
