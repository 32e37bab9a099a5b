"""Benchmark: the six-fixation reconstruction of Section 6.3 on the lab scene, 512 x 512 frames.

Run from the repo root: ``.venv/bin/python benchmarks/bench_reconstruct.py [--modes paper full_grid]
[--fixations 6] [--seeds 0]``. Prints one table row per run (target: at most 30 s for six
fixations on the project's 2-core machine) and, per fixation, where the time goes: target
selection with the map check (step 1), exploratory fixation (step 2), and local surface
estimation with the merge (step 3). The focus calibration is measured once beforehand (not
timed) with the card rig of vsrlib.evaluate.fixation, as in bench_fixation.py.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from vsrlib import evaluate
from vsrlib.evaluate.fixation import calibrate_for_fixation
from vsrlib.observer.loop import MODES, SelectionOptions, reconstruct
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
TARGET_SECONDS = 30.0


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--modes", nargs="+", choices=MODES, default=["paper", "full_grid"])
    parser.add_argument("--fixations", type=int, default=6)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "lab.toml"))
    parser.add_argument("--step-deg", type=float, default=None,
                        help="step past the border (deg); default the mode's (1 deg paper, 10.7 deg full grid)")
    parser.add_argument("--per-fixation", action="store_true", help="also print a row per fixation")
    args = parser.parse_args(argv)
    scene = load_scene(args.scene)
    t0 = time.perf_counter()
    calibration = calibrate_for_fixation(seed=0)
    print(f"# focus calibration (not part of the run): {time.perf_counter() - t0:.2f} s")
    print(f"{'benchmark':<30} {'seed':>4} {'fix.':>4} {'ok':>3} {'frames':>6} {'Mpixels':>8} {'seconds':>8} "
          f"{'s/fix':>6} {'coverage':>8} {'mean err':>9} {'gross':>8} {'<= 30 s':>7}")
    for mode in args.modes:
        for seed in args.seeds:
            world = VirtualHead(scene, seed=seed)
            t0 = time.perf_counter()
            step = None if args.step_deg is None else math.radians(args.step_deg)
            run = reconstruct(world.device, calibration, fixations=args.fixations, mode=mode,
                              selection=SelectionOptions(step=step), progress=False)
            seconds = time.perf_counter() - t0
            e = evaluate.depth_errors(run.map, world.truth)
            cov = evaluate.coverage(run.map, world.truth)
            n = len(run.log)
            print(f"{f'reconstruct ({mode}, 512x512)':<30} {seed:>4} {n:>4} {int(run.log.success.sum()):>3} "
                  f"{int(run.log.frames.sum()):>6} {world.device.pixels_grabbed / 1e6:>8.1f} {seconds:>8.2f} "
                  f"{seconds / max(n, 1):>6.2f} {cov:>8.3f} {e['mean_abs_rel_error']:>9.2e} "
                  f"{e['gross_error_fraction']:>8.1e} {str(seconds <= TARGET_SECONDS):>7}")
            if args.per_fixation:
                for _, row in run.log.iterrows():
                    print(f"    fixation {row.fixation}: {row.seconds:6.2f} s, frames {row.frames} (map check "
                          f"{row.frames_map_check}, fixation {row.frames_fixation}, stereo {row.frames_stereo}), "
                          f"occlusion by {row.occlusion_detected_by or '-'}, {row.patch_points} points")


if __name__ == "__main__":
    main()
