"""What the map as the home origin sees it costs: one full-grid local surface with and without.

Usage::

    python benchmarks/bench_visibility.py [--repeats N]

For the lab and the thin-occluders scenes, the first full-grid view at 17.5 mm (pan -2.3 deg,
surface continuation on, a quick calibration) is estimated with the paper's merge and with
``visibility = "home"`` (the fine focus lattice as one more stereo hypothesis,
``fine_grid=FINE_GRID``, and ``MergeFilterOptions(home_visibility=True)``). Printed per scene and
variant: frames grabbed (the lattice uses the coarse grid's own frames, so none more), the
median wall seconds of ``estimate_local_surface`` and of ``reliable_stereo_points`` over the
repeats, and the points kept. The whole loop's seconds and frames per run are in the sweep
(notebook 08's visibility section compares frames; timings are not committed).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vsrlib.evaluate.fixation import calibrate_for_fixation  # noqa: E402
from vsrlib.observer.estimate.merge_filter import MergeFilterOptions, reliable_stereo_points  # noqa: E402
from vsrlib.observer.estimate.seed_hypotheses import FINE_GRID  # noqa: E402
from vsrlib.observer.estimate.stereo import estimate_local_surface  # noqa: E402
from vsrlib.world.render import VirtualHead  # noqa: E402
from vsrlib.world.scene import load_scene  # noqa: E402

SCENES = ("lab", "thin_occluders")
VARIANTS = {"none": (None, MergeFilterOptions()), "home": (FINE_GRID, MergeFilterOptions(home_visibility=True))}


def one_view(scene, calibration, fine_grid, options):
    """(frames, seconds of the estimate, seconds of the filter, points kept) of one view."""
    world = VirtualHead(scene, seed=0)
    world.device.move(pan=math.radians(-2.3), zoom=0.0175, vergence=0.0)
    frames0 = world.device.frames_grabbed
    t0 = time.perf_counter()
    surface = estimate_local_surface(world.device, calibration, mode="full_grid", continuation=8,
                                     fine_grid=fine_grid)
    t1 = time.perf_counter()
    keep, _ = reliable_stereo_points(surface, options=options)
    t2 = time.perf_counter()
    return world.device.frames_grabbed - frames0, t1 - t0, t2 - t1, int(keep.sum())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="views timed per scene and variant (default 3)")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    calibration = calibrate_for_fixation(seed=0, quick=True)
    print(f"{'scene':16s} {'visibility':10s} {'frames':>6s} {'estimate s':>10s} {'filter s':>9s} {'kept':>8s}")
    for name in SCENES:
        scene = load_scene(ROOT / "scenes" / f"{name}.toml")
        for variant, (fine_grid, options) in VARIANTS.items():
            runs = [one_view(scene, calibration, fine_grid, options) for _ in range(args.repeats)]
            frames, estimate, filtering, kept = zip(*runs)
            print(f"{name:16s} {variant:10s} {frames[0]:6d} {statistics.median(estimate):10.2f} "
                  f"{statistics.median(filtering):9.2f} {kept[0]:8d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
