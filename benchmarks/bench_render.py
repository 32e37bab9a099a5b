"""Benchmark: rendering speed of the virtual head (frames, windows, focus sweeps).

Run from the repo root: ``.venv/bin/python benchmarks/bench_render.py [--repeats N]``.
Prints one table row per case: the median and minimum wall-clock time over the
repeats, the median CPU time of the process (all threads; steadier than wall time
when other jobs share the machine), and the issue's target.

* cold: a pose not rendered before (the pinhole ray casting of stage 1 runs), with
  the lens focused on the surface at the image centre (its true in-focus step);
  warm: the pose is cached and only the focus step changes, by a few steps (stage 2
  only);
* a sweep grabs one 48 x 48 centre window at 20 focus steps from a new pose (so
  its first grab is cold), either 2 steps apart around the in-focus step (a fine
  search pass) or spread over the whole range 0..1000 (a coarse pass, where most
  steps blur the window by tens of pixels and the render must reach that far out).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from pathlib import Path

import numpy as np

from vsrlib.common.head import left_cam2home
from vsrlib.world.render import VirtualHead, centre_window
from vsrlib.world.scene import load_scene

ROOT = Path(__file__).resolve().parents[1]
TARGET_FRAME_MS, TARGET_WINDOW_MS, TARGET_SWEEP_MS = 150.0, 5.0, 100.0
PAN_STEP = math.radians(0.01)       # each cold repeat pans 10 motor steps further: a new pose


def timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def run_case(setup, action, repeats):
    """Median/min wall and median CPU seconds of ``action(setup(k))`` over the repeats."""
    walls, cpus = [], []
    for k in range(repeats):
        arg = setup(k)
        wall, cpu = timed(lambda: action(arg))
        walls.append(wall)
        cpus.append(cpu)
    return statistics.median(walls), min(walls), statistics.median(cpus)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7, help="repeats per case (median reported)")
    parser.add_argument("--scene", default=str(ROOT / "scenes" / "lab.toml"))
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be at least 1, got {args.repeats}")
    scene = load_scene(args.scene)
    world = VirtualHead(scene, seed=0)
    device = world.device
    lenses = {"17.5 mm f/1.4": dict(zoom=0.0175, f_number=1.4), "105 mm f/2.8": dict(zoom=0.105, f_number=2.8)}
    pose_counter = iter(range(1, 10 ** 6))

    def focused_step():
        """The true in-focus step for the left centre pixel's surface (cast apart from the
        renderer's cache, so the pose stays cold)."""
        cam2home = left_cam2home(device.state)
        hit = world.truth.raycast(cam2home[:3, 3], cam2home[:3, 2][None])
        return world.truth.best_focus_step(float(hit.t[0]), device.state.zoom)

    def move_to_new_pose(lens):
        device.move(pan=next(pose_counter) * PAN_STEP, **lenses[lens])
        device.move(focus=focused_step())

    def new_pose(lens):
        return lambda k: move_to_new_pose(lens)

    def new_focus(lens, window):
        def setup(k):
            if k == 0:
                move_to_new_pose(lens)
                device.grab("left", window)            # make the pose warm
            device.move(focus=device.state.focus_left + (1 if k % 2 else -1) * (k + 1))
        return setup

    def grab(window):
        return lambda _: device.grab("left", window)

    def sweep(lens, spacing):
        def setup(k):
            move_to_new_pose(lens)
            if spacing == "fine":
                return [int(s) for s in np.clip(device.state.focus_left + 2 * (np.arange(20) - 10), 0, 1000)]
            return [int(s) for s in np.linspace(0, 1000, 20).round()]

        def action(steps):
            for s in steps:
                device.move(focus=s)
                device.grab("left", centre_window(48))
        return setup, action

    win = centre_window(48)
    cases = [
        ("frame 512x512 17.5 mm f/1.4", "cold", new_pose("17.5 mm f/1.4"), grab(None), TARGET_FRAME_MS),
        ("frame 512x512 17.5 mm f/1.4", "warm", new_focus("17.5 mm f/1.4", None), grab(None), TARGET_FRAME_MS),
        ("frame 512x512 105 mm f/2.8", "cold", new_pose("105 mm f/2.8"), grab(None), TARGET_FRAME_MS),
        ("frame 512x512 105 mm f/2.8", "warm", new_focus("105 mm f/2.8", None), grab(None), TARGET_FRAME_MS),
        ("  of which ray casting only", "cold", new_pose("17.5 mm f/1.4"),
         lambda _: world.truth.maps("left"), float("nan")),
        ("window 48x48 105 mm f/2.8", "cold", new_pose("105 mm f/2.8"), grab(win), TARGET_WINDOW_MS),
        ("window 48x48 105 mm f/2.8", "warm", new_focus("105 mm f/2.8", win), grab(win), TARGET_WINDOW_MS),
        ("window 48x48 17.5 mm f/1.4", "cold", new_pose("17.5 mm f/1.4"), grab(win), TARGET_WINDOW_MS),
        ("window 48x48 17.5 mm f/1.4", "warm", new_focus("17.5 mm f/1.4", win), grab(win), TARGET_WINDOW_MS),
        ("sweep 20 x 48x48, 2 steps apart", "new pose", *sweep("105 mm f/2.8", "fine"), TARGET_SWEEP_MS),
        ("sweep 20 x 48x48, 0..1000", "new pose", *sweep("105 mm f/2.8", "coarse"), TARGET_SWEEP_MS),
    ]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"# render benchmark: {args.repeats} repeats per case, {os.cpu_count()} CPUs, "
          f"load average {load:.2f} at start (other jobs inflate wall times)")
    header = f"{'case':<34} {'pose':<9} {'median ms':>10} {'min ms':>8} {'CPU ms':>8} {'target ms':>10}  {'ok':<3}"
    print(header)
    print("-" * len(header))
    device.grab("left", win)          # imports, caches of kernels and texture tiles
    for name, pose, setup, action, target in cases:
        median, best, cpu = run_case(setup, action, args.repeats)
        ok = "" if math.isnan(target) else ("yes" if median * 1e3 <= target else "no")
        target_text = "" if math.isnan(target) else f"{target:.0f}"
        print(f"{name:<34} {pose:<9} {median * 1e3:>10.1f} {best * 1e3:>8.1f} {cpu * 1e3:>8.1f} "
              f"{target_text:>10}  {ok:<3}")


if __name__ == "__main__":
    main()
