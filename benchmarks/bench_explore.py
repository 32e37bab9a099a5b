"""Benchmark: slider to new images in the interactive head (notebook 00), kernel side.

Run from the repo root: ``.venv/bin/python benchmarks/bench_explore.py [--repeats N]``.

A slider's ``value`` is set exactly as a drag sets it (ipywidgets calls the same
observer); the time runs until both image widgets hold their new PNGs. Each repeat of
the *new pose* case pans 0.5 deg further (a pose never rendered, so both cameras ray
cast and defocus a full 512 x 512 frame); the *new focus* case moves the left focus
motor by a few steps at a cached pose (defocus only). The lens is the worst case,
17.5 mm f/1.4 (the widest view, so the most surfaces, with the shallowest depth of
field). The target is 100 ms: a slider that answers later does not feel live.

Then the same move is taken apart, to say where the time goes: a pair grabbed at a new
pose (ray casting, stage 1, then defocus, stage 2, and read noise) and at the same pose
with the focus moved (stage 2 and noise only; the difference is the ray casting), the
read noise alone, and the PNG encoding of the two images for the widgets. Wall times are medians over the repeats; the CPU column
is the process's CPU time (all threads), steadier when other jobs share the machine.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from vsrlib.common.head import SIDES
from vsrlib.observer.cues.calibration import LensCalibration
from vsrlib.study.explore import ExploreHead, image_png
from vsrlib.world.render import VirtualHead, pixel_noise
from vsrlib.world.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
TARGET_MS = 100.0
PAN_STEP_DEG = 0.5


def timed(action) -> tuple[float, float]:
    """(wall, CPU) seconds of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    action()
    return time.perf_counter() - wall, time.process_time() - cpu


def median_times(actions) -> tuple[float, float, float]:
    """Median wall, min wall and median CPU seconds over a list of calls."""
    walls, cpus = zip(*(timed(a) for a in actions))
    return statistics.median(walls), min(walls), statistics.median(cpus)


def slider_cases(scene, repeats: int) -> list:
    """(name, median, min, CPU) of the slider moves, through the widget tree."""
    world = VirtualHead(scene, seed=0)
    explorer = ExploreHead(world.device, LensCalibration.nominal((0.105, 0.0175)), use_pyvista=False)
    pan = explorer.controls["pan"]
    focus = explorer.controls["focus_left"]
    new_pose = [lambda k=k: setattr(pan, "value", (k + 1) * PAN_STEP_DEG) for k in range(repeats)]
    rows = [("slider: pan to a new pose", *median_times(new_pose))]
    new_focus = [lambda k=k: setattr(focus, "value", 500 + (k + 1) * (-1) ** k * 3) for k in range(repeats)]
    rows.append(("slider: focus L, same pose", *median_times(new_focus)))
    return rows


def parts(scene, repeats: int) -> list:
    """The new-pose move taken apart: (name, median, min, CPU)."""
    world = VirtualHead(scene, seed=0)
    device = world.device
    grab_pair = device.grab_pair
    offset = iter(range(1, 10 ** 6))

    def new_pose():
        device.move(pan=math.radians(next(offset) * PAN_STEP_DEG))
        grab_pair()

    def new_focus():
        device.move(focus_left=device.state.focus_left + 1, focus_right=device.state.focus_right + 1)
        grab_pair()

    rows = [("  grab pair, new pose", *median_times([new_pose] * repeats)),
            ("  grab pair, same pose, new focus", *median_times([new_focus] * repeats))]
    rows.append(("  = ray casting (the difference)", *(a - b for a, b in zip(rows[0][1:], rows[1][1:]))))
    rr = np.arange(512)
    noise = [lambda k=k: [pixel_noise(k, cam, rr, rr) for cam in (0, 1)] for k in range(repeats)]
    rows.append(("  of a grab: read noise", *median_times(noise)))
    image = device.grab("left")
    png = [lambda: [image_png(image, window=(232, 232, 48, 48)) for _ in SIDES]] * repeats
    rows.append(("  PNG encoding, both images", *median_times(png)))
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="repeats per case (median reported)")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "lab.toml"))
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    scene = load_scene(args.scene)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# slider-to-image latency, 17.5 mm f/1.4, both cameras: {args.repeats} repeats, {os.cpu_count()} CPUs, "
          f"load average {load:.2f} at start (other jobs inflate wall times)")
    header = f"{'case':<34} {'median ms':>10} {'min ms':>8} {'CPU ms':>8} {'target ms':>10}  {'ok':<3}"
    print(header)
    print("-" * len(header))
    for name, median, best, cpu in slider_cases(scene, args.repeats) + parts(scene, args.repeats):
        slider = name.startswith("slider")
        ok = ("yes" if median * 1e3 <= TARGET_MS else "no") if slider else ""
        target = f"{TARGET_MS:.0f}" if slider else ""
        print(f"{name:<34} {median * 1e3:>10.1f} {best * 1e3:>8.1f} {cpu * 1e3:>8.1f} {target:>10}  {ok:<3}")


if __name__ == "__main__":
    main()
