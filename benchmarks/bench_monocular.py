"""What one monocular view of a hole costs: frames and seconds of its parts.

Usage::

    python benchmarks/bench_monocular.py [--repeats N] [--zoom MM]

On the thin-occluders scene the left camera is aimed beside pole_4 (the wall behind it at
3.5 m) and :func:`vsrlib.observer.estimate.monocular.monocular_view` sweeps 3.0 to 4.2 m at
105 mm (or ``--zoom``, its calibration modelled between the calibrated zooms), then the same pose at 17.5 mm
(a quick calibration). Printed: the frames of the view
(the 105 mm sweep, the 17.5 mm grid), the median wall seconds of the whole view and of the
line-of-sight tests alone over the repeats, the pixels kept and those dropped as hidden from
home. What the views add over a whole run (coverage, frames per point) is in the sweep
(notebook 08's monocular section; timings are not committed).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vsrlib.common.head import ZOOM_MAX_M, ZOOM_MIN_M, camera2home  # noqa: E402
from vsrlib.common.optics import pixel_directions  # noqa: E402
from vsrlib.common.transforms import transform_points  # noqa: E402
from vsrlib.evaluate.fixation import calibrate_for_fixation  # noqa: E402
from vsrlib.observer.estimate import monocular as mono  # noqa: E402
from vsrlib.world.render import VirtualHead  # noqa: E402
from vsrlib.world.scene import load_scene  # noqa: E402

TARGET_HOME = (1.24, 0.0, 3.5)
RANGE_M = (3.0, 4.2)


def one_view(scene, calibration, zoom_m: float) -> dict:
    world = VirtualHead(scene, seed=3)
    t0 = time.perf_counter()
    view = mono.monocular_view(world.device, calibration, TARGET_HOME, range_m=RANGE_M, zoom_m=zoom_m)
    seconds = time.perf_counter() - t0
    # the two line-of-sight tests again on the kept points (about the size monocular_view tests): their cost
    depth = view.P_left[..., 2].copy()
    rows, cols = np.nonzero(np.isfinite(depth))
    points = pixel_directions(view.state.zoom, rows, cols) * depth[rows, cols][:, None]
    left2home = camera2home(view.state, "left")
    t1 = time.perf_counter()
    mono.hidden_from_home_by_view(points, [(depth, view.state.zoom, mono.OWN_MARGIN)], left2home)
    mono.hidden_behind(transform_points(left2home, points), transform_points(left2home, points[::7]))
    tests = time.perf_counter() - t1
    return {"frames": view.frames, "seconds": seconds, "tests_s": tests, "kept": int(rows.size),
            "hidden": view.pixels_hidden}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    lo, hi = ZOOM_MIN_M * 1e3, ZOOM_MAX_M * 1e3
    parser.add_argument("--zoom", type=float, default=hi, help=f"focal length of the view, mm ({lo:g}..{hi:g})")
    args = parser.parse_args(argv)
    if not lo <= args.zoom <= hi:
        parser.error(f"--zoom must be a focal length in mm, {lo:g}..{hi:g}, got {args.zoom:g}")
    scene = load_scene(ROOT / "scenes" / "thin_occluders.toml")
    zoom_m = args.zoom / 1e3
    calibration = calibrate_for_fixation(seed=0, quick=True).with_zoom(zoom_m)
    runs = [one_view(scene, calibration, zoom_m) for _ in range(max(args.repeats, 1))]
    first = runs[0]
    print(f"monocular view beside pole_4 (thin_occluders), {args.zoom:g} mm sweep 3.0..4.2 m + 17.5 mm grid")
    print(f"{'frames':>7} {'view s':>8} {'tests s':>8} {'kept px':>8} {'hidden px':>10}")
    print(f"{first['frames']:>7d} {statistics.median(r['seconds'] for r in runs):>8.2f} "
          f"{statistics.median(r['tests_s'] for r in runs):>8.2f} {first['kept']:>8d} {first['hidden']:>10d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
