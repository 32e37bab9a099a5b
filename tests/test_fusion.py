"""Each estimate's uncertainty and the map's fusion by inverse variance (issue 14, item 1).

vsrlib.observer.cues.matching.precision against a synthetic pair whose shift and noise are
known, the map's rule on cells whose answer is known, and the whole on the lab scene
against its truth.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from vsrlib.common import head
from vsrlib.evaluate.stereo import surface_truth
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.observer.cues.matching.precision import disparity_precision
from vsrlib.observer.cues.matching.refine import refine_disparity
from vsrlib.observer.estimate.merge_filter import reliable_stereo_points
from vsrlib.observer.estimate.uncertainty import range_sigma
from vsrlib.observer.loop import reconstruct
from vsrlib.observer.map import surface_map as sm
from vsrlib.observer.map.field import directions_from_angles
from vsrlib.observer.map.io import load_map, save_map
from vsrlib.observer.map.patch import SurfacePatch

CALIBRATION = Path(__file__).resolve().parents[1] / "results" / "02_focus_search" / "focus_calibration.json"
DEG = math.pi / 180.0
LEFT, RIGHT = head.left_cam2home(head.HeadState()), head.right_cam2home(head.HeadState())


def _shifted_pair(shift_px: float, noise: float, *, seed: int = 0, size: int = 128):
    """A textured left image and the right image shifted by ``shift_px`` (right(c) = left(c + shift)), both noisy."""
    rng = np.random.default_rng(seed)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, (size, size)).astype(np.float32), (0, 0), 1.5)
    texture = 40 + 4 * (texture - texture.mean())
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float32)
    right = cv2.remap(texture, cols + np.float32(shift_px), rows, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return texture + noise * rng.standard_normal(texture.shape), right + noise * rng.standard_normal(texture.shape)


def test_disparity_precision_predicts_the_spread_of_the_refined_disparity():
    left, right = _shifted_pair(3.3, noise=4.0)
    start = np.full(left.shape, 3.0, np.float32)
    refined = refine_disparity(left, right, start, iterations=3)
    sigma = disparity_precision(left, right, refined)
    inner = (slice(16, -16), slice(16, -16))
    spread = float(np.std(refined[inner] - 3.3))
    predicted = float(np.median(sigma[inner]))
    # measured: spread 0.054 px, predicted 0.042 px (1.3x optimistic); a model off by more than 1.6x fails
    assert predicted / 1.6 < spread < predicted * 1.6
    # more noise, less precision; a blank window has none; no disparity, no precision
    assert np.median(disparity_precision(*_shifted_pair(3.3, noise=12.0), refined)[inner]) > 2 * predicted
    blank = np.full(left.shape, 50.0)
    assert np.isinf(disparity_precision(blank, blank, start)).all()
    assert np.isnan(disparity_precision(left, right, np.full(left.shape, np.nan))).all()
    with pytest.raises(ValueError, match="window must be an odd integer"):
        disparity_precision(left, right, start, window=8)
    with pytest.raises(ValueError, match="disparity must have the images' shape"):
        disparity_precision(left, right, start[:10])


def _cell_patch(ranges, sigmas, *, fixation=0):
    """Points along one direction (az 1.05 deg, el 0.55 deg: inside one 0.1 deg cell) at the given ranges."""
    d = directions_from_angles(np.array([1.05 * DEG]), np.array([0.55 * DEG]))[0]
    P = np.asarray(ranges, float)[:, None] * d
    return SurfacePatch(P, np.ones(len(P)), fixation, "stereo", LEFT, RIGHT, 0.0175, sigma_m=np.asarray(sigmas, float))


def _map(**kw):
    return sm.SurfaceMap(azimuth_range=(-5 * DEG, 5 * DEG), elevation_range=(-3 * DEG, 3 * DEG), **kw)


def test_inverse_variance_fusion_weights_by_precision_and_never_averages_a_gross_disagreement():
    m = _map(fusion="inverse_variance")
    m.add_patch(_cell_patch([2.000, 2.000, 2.000, 2.000], [1e-3] * 4))
    # four pixels of one patch share their windows: the cell is as precise as one of them
    assert m.weight_grid().max() == pytest.approx(1e6)
    report = m.add_patch(_cell_patch([2.001], [2e-3], fixation=1))       # 1 mm off: within 3 sigma, fused
    assert report.n_merged == 1
    expected = (2.000 / 1e-6 + 2.001 / 4e-6) / (1 / 1e-6 + 1 / 4e-6)
    assert np.nanmax(m.range_grid()) == pytest.approx(expected, abs=1e-9)
    assert m.weight_grid().max() == pytest.approx(1.25e6)
    gross = m.add_patch(_cell_patch([2.05], [2e-3], fixation=2))          # 5 cm off: the more precise cell stays
    assert gross.n_rejected == 1 and np.nanmax(m.range_grid()) == pytest.approx(expected, abs=1e-9)
    better = m.add_patch(_cell_patch([2.05], [1e-4], fixation=3))         # far more precise: it takes the cell
    assert better.n_replaced == 1 and np.nanmax(m.range_grid()) == pytest.approx(2.05)
    # the confidence map averages the first two in its 2 % tolerance, with equal weights per point
    c = _map()
    c.add_patch(_cell_patch([2.000], [1e-3]))
    c.add_patch(_cell_patch([2.001], [2e-3], fixation=1))
    assert np.nanmax(c.range_grid()) == pytest.approx(2.0005)


def test_inverse_variance_map_needs_sigmas_and_keeps_its_fusion_on_file(tmp_path):
    m = _map(fusion="inverse_variance")
    d = directions_from_angles(np.array([0.0]), np.array([0.0]))
    with pytest.raises(ValueError, match="needs sigma_m"):
        m.add_patch(SurfacePatch(2.0 * d, np.ones(1), 0, "stereo", LEFT, RIGHT, 0.0175))
    with pytest.raises(ValueError, match="fusion must be one of"):
        _map(fusion="mean")
    with pytest.raises(ValueError, match="sigma_m must be finite and > 0"):
        _cell_patch([2.0], [0.0])
    m.add_patch(_cell_patch([2.0], [1e-3]))
    loaded = load_map(save_map(m, tmp_path / "m.npz"))
    assert loaded.fusion == "inverse_variance" and loaded.weight_grid().max() == pytest.approx(1e6)


@pytest.fixture(scope="module")
def lab_runs(lab_scene):
    from vsrlib.world.render import VirtualHead
    calibration = LensCalibration.from_dict(json.loads(CALIBRATION.read_text()))
    runs = {}
    for fusion in sm.FUSIONS:
        world = VirtualHead(lab_scene, seed=1)
        runs[fusion] = world, reconstruct(world.device, calibration, fixations=2, mode="full_grid", fusion=fusion,
                                          progress=False)
    return runs


def test_range_sigma_tracks_the_true_error_on_the_lab(lab_runs):
    world, run = lab_runs["inverse_variance"]
    surface = run.surfaces[0]
    truth = surface_truth(surface, world)
    keep, _ = reliable_stereo_points(surface)
    sigma = range_sigma(surface)
    error = np.linalg.norm(surface.P_left, axis=2) * (surface.P_left[..., 2] - truth["depth"]) / truth["depth"]
    ok = keep & np.isfinite(error) & np.isfinite(sigma)
    z = np.abs(error[ok]) / sigma[ok]
    # calibrated would be a median |z| of 0.67; measured 0.79 and 0.85 on seed 0's two full-grid patches
    assert 0.5 < np.median(z) < 1.2
    # and the error grows with the predicted sigma: the least precise quarter errs more than the most precise
    q1, q3 = np.quantile(sigma[ok], [0.25, 0.75])
    assert np.median(np.abs(error[ok][sigma[ok] >= q3])) > 2 * np.median(np.abs(error[ok][sigma[ok] <= q1]))


def test_inverse_variance_fusion_on_the_lab_is_no_worse_than_confidence_fusion(lab_runs):
    from vsrlib.evaluate.reconstruction import reconstruction_metrics
    metrics = {fusion: reconstruction_metrics(world, run) for fusion, (world, run) in lab_runs.items()}
    iv, conf = metrics["inverse_variance"], metrics["confidence"]
    assert lab_runs["inverse_variance"][1].parameters["fusion"] == "inverse_variance"
    # measured on this seed (two fixations): coverage 0.3942 -> 0.3941, mean error 6.88e-4 -> 6.81e-4, gross
    # 0.0084 % both; on seed 0 over six fixations 6.24e-4 -> 5.88e-4 at the same coverage 0.7986
    assert iv["coverage"] >= conf["coverage"] - 0.01
    assert iv["field_mean_abs_rel_error"] <= conf["field_mean_abs_rel_error"] * 1.05
    assert iv["field_gross_error_fraction"] <= max(conf["field_gross_error_fraction"], 1e-4) * 1.5


def test_reconstruct_refuses_a_map_of_the_other_fusion(lab_world):
    calibration = LensCalibration.from_dict(json.loads(CALIBRATION.read_text()))
    with pytest.raises(ValueError, match="fusion='inverse_variance' but the surface_map given fuses by 'confidence'"):
        reconstruct(lab_world.device, calibration, fixations=1, fusion="inverse_variance",
                    surface_map=sm.SurfaceMap(), progress=False)
