"""Benchmark: one full exploratory fixation on the lab scene (frames and seconds).

Run from the repo root: ``.venv/bin/python benchmarks/bench_fixation.py [--repeats N]``.
Prints one table row per run: the paper's start (left centre, occlusion by the barrel,
re-aim, NCC registration, lenses back to 17.5 mm). The focus calibration is measured
once beforehand (not timed) with the card rig of vsrlib.evaluate.fixation.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from vsrlib.evaluate.fixation import calibrate_for_fixation, fixation_metrics
from vsrlib.observer.fixate.fixation import fixate
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="fixations to time (different seeds)")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "lab.toml"))
    args = parser.parse_args(argv)
    scene = load_scene(args.scene)
    t0 = time.perf_counter()
    calibration = calibrate_for_fixation(seed=0)
    t_cal = time.perf_counter() - t0
    print(f"# focus calibration (not part of the fixation): {t_cal:.2f} s")
    print(f"{'benchmark':<24} {'seed':>4} {'attempts':>8} {'occl.':>5} {'frames':>6} {'pixels':>9} "
          f"{'seconds':>8} {'range err':>9} {'success':>7}")
    for seed in range(args.repeats):
        world = VirtualHead(scene, seed=seed)
        t0 = time.perf_counter()
        record = fixate(world.device, "left_centre", calibration)
        seconds = time.perf_counter() - t0
        m = fixation_metrics(world, record)
        print(f"{'fixation (lab, 6.3)':<24} {seed:>4} {len(record.attempts):>8} {len(record.occlusions):>5} "
              f"{record.frames:>6} {world.device.pixels_grabbed:>9} {seconds:>8.3f} "
              f"{m['fixation_range_rel_error']:>9.2e} {str(record.success):>7}")


if __name__ == "__main__":
    main()
