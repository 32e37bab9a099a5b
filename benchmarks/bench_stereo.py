"""Seeded stereo matcher against full-range OpenCV StereoSGBM.

Usage::

    python benchmarks/bench_stereo.py [--repeats N] [--no-lab]

Prints two tables.

1. The matchers: for a synthetic 512 x 512 slanted-plane pair (disparity
   40..70 px, prior from a 10 x 10 grid rounded to 8 px, ``half_width=6``) and
   for Middlebury 2014 Motorcycle (500 x 741, shipped with scikit-image, same
   kind of prior, ``half_width`` 15, the default of
   ``vsrlib.evaluate.motorcycle.compare_on_motorcycle``), both backends of
   ``match_seeded`` (the default, OpenCV StereoSGBM per constant-prior
   rectangle with the lattice evidence test, and the numpy reference) against
   full-range StereoSGBM: the median wall-clock and process CPU seconds over
   the repeats, the wall time relative to SGBM's (the ratio of medians, and
   the median of the per-repeat ratios), bad-2.0 (missing pixels count as
   bad), density and matching-cost evaluations.  Within each repeat the
   methods run in turn, in an order rotated from repeat to repeat, so that
   other load on the machine hits them alike.  All three run single-threaded
   (StereoSGBM's default mode has no parallel loop), so CPU time is close to
   wall time and less disturbed by other load.
2. The whole of step 3 on the lab scene (``vsrlib.observer.estimate.stereo.estimate_local_surface``
   in paper mode after a quick calibration and the fixation of Section 6.3):
   frames grabbed, wall-clock seconds, and the patch's valid fraction.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from vsrlib.observer.cues.matching.seeded import match_seeded  # noqa: E402
from vsrlib.evaluate.motorcycle import (bad_pixel_rate, coarse_prior_from_truth,  # noqa: E402
                             density, load_motorcycle, sgbm_full_range)


def synthetic_slanted_pair(size=512, seed=0):
    """Band-limited texture pair for disparity 40..70 px across the columns.

    Returns left, right (uint8) and the truth (px; inf where the left pixel
    has no match inside the right image).
    """
    rng = np.random.default_rng(seed)
    margin = 160
    fine = cv2.GaussianBlur(rng.normal(size=(size, size + margin)).astype(np.float32), (0, 0), 1.5)
    coarse = cv2.GaussianBlur(rng.normal(size=(size, size + margin)).astype(np.float32), (0, 0), 6)
    texture = fine / fine.std() + 0.5 * coarse / coarse.std()
    texture = 128 + 35 * texture / texture.std()
    cols = np.arange(size, dtype=np.float32)
    truth = np.broadcast_to(40 + 30 * cols / (size - 1), (size, size)).astype(np.float32)
    rows, grid_cols = np.mgrid[0:size, 0:size].astype(np.float32)
    left = cv2.remap(texture, grid_cols - truth + margin, rows, cv2.INTER_CUBIC)
    right = texture[:, margin:margin + size]

    def to_uint8(image):
        return np.clip(np.rint(image + rng.normal(0, 1.0, image.shape)), 0, 255).astype(np.uint8)

    # Left pixels whose match (r, c - d) falls off the right image have no truth.
    truth = np.where(grid_cols - truth >= 0, truth, np.inf).astype(np.float32)
    return to_uint8(left), to_uint8(right), truth


def median_time(run, repeats):
    """Median wall-clock and process CPU seconds of ``run()`` over repeats."""
    wall, cpu = [], []
    for _ in range(repeats):
        start_wall, start_cpu = time.perf_counter(), time.process_time()
        out = run()
        wall.append(time.perf_counter() - start_wall)
        cpu.append(time.process_time() - start_cpu)
    return float(np.median(wall)), float(np.median(cpu)), out


def scene_rows(scene, left, right, truth, half_widths, repeats):
    prior = coarse_prior_from_truth(truth, grid=(10, 10), bin_px=8)
    known = truth[np.isfinite(truth)]
    num_disparities = 16 * int(np.ceil((known.max() + 1) / 16))
    runs = {}
    for half_width in half_widths:
        for backend in ("opencv", "numpy"):
            runs[f"seeded {backend} h={half_width} ({2 * half_width + 1} labels)"] = (
                lambda half_width=half_width, backend=backend: match_seeded(
                    left, right, prior, half_width=half_width, backend=backend))
        # with the sub-pixel refinement the lab pipeline adds (vsrlib.observer.estimate.stereo.REFINE_WINDOW_PX)
        runs[f"seeded opencv h={half_width} + refine_window=9"] = (
            lambda half_width=half_width: match_seeded(left, right, prior, half_width=half_width,
                                                       refine_window=9))
    sgbm = f"sgbm full ({num_disparities} labels)"
    runs[sgbm] = lambda: sgbm_full_range(left, right, num_disparities=num_disparities)
    names = list(runs)
    wall = {name: [] for name in runs}
    cpu = {name: [] for name in runs}
    outputs = {}
    for repeat in range(repeats):
        for name in names[repeat % len(names):] + names[:repeat % len(names)]:
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            outputs[name] = runs[name]()
            wall[name].append(time.perf_counter() - start_wall)
            cpu[name].append(time.process_time() - start_cpu)
    rows = []
    for name in names:
        out = outputs[name]
        disparity = out if isinstance(out, np.ndarray) else out.disparity
        evaluations = left.size * num_disparities if isinstance(out, np.ndarray) else out.evaluations
        rows.append({"scene": scene, "method": name, "bad2": bad_pixel_rate(disparity, truth),
                     "density": density(disparity, truth), "evaluations": evaluations,
                     "seconds": float(np.median(wall[name])), "cpu_seconds": float(np.median(cpu[name])),
                     "vs_sgbm": float(np.median(wall[name]) / np.median(wall[sgbm])),
                     "vs_sgbm_paired": float(np.median(np.array(wall[name]) / np.array(wall[sgbm])))})
    return rows


def lab_rows(repeats):
    """Step 3 in paper mode on the lab scene: frames and seconds of estimate_local_surface."""
    from vsrlib.observer.fixate import fixation
    from vsrlib.observer.estimate import stereo
    from vsrlib.evaluate.fixation import calibrate_for_fixation
    from vsrlib.world.render import VirtualHead
    from vsrlib.world.scene import load_scene

    calibration = calibrate_for_fixation(seed=0, quick=True)
    world = VirtualHead(load_scene(Path(__file__).resolve().parents[1] / "scenes" / "lab.toml"), seed=0)
    record = fixation.fixate(world.device, "left_centre", calibration)
    rows = []
    for mode, backend in (("paper", "opencv"), ("paper", "numpy"), ("frontal", "opencv")):
        wall, cpu, frames, valid = [], [], [], []
        for _ in range(repeats):
            world.device.set_state(record.final_state)
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            ls = stereo.estimate_local_surface(world.device, calibration,
                                               fixation_point_home=record.fixation_point_home, mode=mode,
                                               backend=backend)
            wall.append(time.perf_counter() - start_wall)
            cpu.append(time.process_time() - start_cpu)
            frames.append(ls.frames)
            valid.append(ls.valid_fraction)
        rows.append({"step": f"estimate_local_surface mode={mode} backend={backend} (lab, 512x512)",
                     "frames": int(np.median(frames)),
                     "valid_fraction": float(np.median(valid)), "seconds": float(np.median(wall)),
                     "cpu_seconds": float(np.median(cpu))})
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--no-lab", action="store_true", help="skip the lab-scene table (it calibrates first)")
    args = parser.parse_args(argv)

    rows = scene_rows("synthetic 512x512", *synthetic_slanted_pair(), [6], args.repeats)
    rows += scene_rows("Motorcycle 500x741", *load_motorcycle(), [15], args.repeats)
    print(f"cores: {os.cpu_count()}, OpenCV threads: {cv2.getNumThreads()}, "
          f"numpy {np.__version__}, OpenCV {cv2.__version__}, repeats: {args.repeats} "
          "(medians)")
    print(pd.DataFrame(rows).to_string(index=False, float_format=lambda v: f"{v:.4f}"))
    if args.no_lab:
        return
    print()
    print(pd.DataFrame(lab_rows(max(1, min(args.repeats, 3)))).to_string(
        index=False, float_format=lambda v: f"{v:.4f}"))


if __name__ == "__main__":
    main()
