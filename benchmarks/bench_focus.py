"""Benchmark: focus searches in the 48 x 48 centre window and one 10 x 10 focus grid.

Run from the repo root: ``.venv/bin/python benchmarks/bench_focus.py [--repeats N]``.
Prints a table: for each focus search (105 mm f/2.8 on the calibration target at a few
distances, and the lab scene's wall and barrel points) the frames grabbed, milliseconds
and relative depth error; then one 10 x 10 grid of full frames on the lab scene at
17.5 mm (frames, seconds, cells found, median error on cells that see one surface).
The focus calibration is measured once beforehand (not timed).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from vsrlib.evaluate.focus import focus_grid_truth, lab_focus_states
from vsrlib.world.rig import calibration_rig, calibration_target
from vsrlib.observer.cues.focus_calibration import calibrate_focus
from vsrlib.observer.cues.focus_grid import focus_grid
from vsrlib.observer.cues.focus_search import search_focus
from vsrlib.common.head import HeadState, command
from vsrlib.world.render import VirtualHead
from vsrlib.world.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="distances of the target searches")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "lab.toml"))
    args = parser.parse_args(argv)

    t0 = time.perf_counter()
    calibration = calibrate_focus(calibration_target(seed=0), [1.5, 2.0, 2.6, 3.3, 4.5])
    print(f"# focus calibration (not timed below): {time.perf_counter() - t0:.2f} s")
    print(f"{'benchmark':<34} {'frames':>6} {'pixels':>8} {'ms':>9} {'rel err':>9} {'found':>6}")

    for i, distance in enumerate(np.linspace(2.0, 3.6, max(args.repeats, 1))):
        world = calibration_rig(float(distance), seed=i, texture_seed=41,
                                state=command(HeadState(), zoom=0.105, f_number=2.8))
        t0 = time.perf_counter()
        res = search_focus(world.device, "left", calibration)
        ms = (time.perf_counter() - t0) * 1e3
        err = (res.depth_m - distance) / distance
        print(f"{f'search, target {distance:.2f} m':<34} {res.frames:>6} {world.device.pixels_grabbed:>8} "
              f"{ms:>9.1f} {err:>9.2e} {str(res.found):>6}")

    lab = VirtualHead(load_scene(args.scene), seed=0)
    for name, (state, depth) in lab_focus_states(lab).items():
        lab.device.set_state(state)
        p0 = lab.device.pixels_grabbed
        t0 = time.perf_counter()
        res = search_focus(lab.device, "left", calibration)
        ms = (time.perf_counter() - t0) * 1e3
        print(f"{f'search, lab {name} ({depth:.2f} m)':<34} {res.frames:>6} {lab.device.pixels_grabbed - p0:>8} "
              f"{ms:>9.1f} {(res.depth_m - depth) / depth:>9.2e} {str(res.found):>6}")

    lab.device.set_state(command(HeadState(), zoom=0.0175, f_number=1.4))
    p0 = lab.device.pixels_grabbed
    t0 = time.perf_counter()
    grid = focus_grid(lab.device, "left", calibration, grid=(10, 10))
    ms = (time.perf_counter() - t0) * 1e3
    truth = focus_grid_truth(grid, lab, "left")
    single = truth["found"] & (truth["depth_spread"] < 0.02)
    err = float(np.median(np.abs(truth["rel_error"][single])))
    found = f"{int(truth['found'].sum())}/100"
    print(f"{'grid 10 x 10, lab, 17.5 mm f/1.4':<34} {grid.frames:>6} {lab.device.pixels_grabbed - p0:>8} "
          f"{ms:>9.1f} {err:>9.2e} {found:>6}")


if __name__ == "__main__":
    main()
