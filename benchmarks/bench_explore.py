"""Benchmark: slider to new images in the interactive head (notebook 00), kernel side.

Run from the repo root: ``.venv/bin/python benchmarks/bench_explore.py [--repeats N]``.

A slider's ``value`` is set exactly as a drag sets it (ipywidgets calls the same
observer). The explorer answers a move with the device's preview of both cameras (1/4 of
the resolution, :meth:`HeadDevice.grab_preview`), then the exact full frames; the clock
stops when the right image widget (drawn after the left) holds the preview's PNG, and
again when it holds the full frame's. In JupyterLab the full frames wait until the slider
has been still for ``refine_delay_s`` (0.25 s); here no event loop runs, so they follow at
once and the second time is the preview's plus the full pair's (the debounce is not
counted). Each repeat of the *new pose* case pans 0.5 deg further (a pose never rendered,
so both cameras ray cast and defocus); the *new focus* case moves the left focus motor by a
few steps at a cached pose (defocus only). The lens is the worst case, 17.5 mm f/1.4 (the
widest view, so the most surfaces, with the shallowest depth of field). The target is
100 ms to the preview: a slider that answers later does not feel live. The explorer built
without a preview (``preview_decimation=None``, the path before previews) is timed too.

Then the moves are taken apart, to say where the time goes: a preview pair (1/4) and a full
pair grabbed at a new pose (ray casting, stage 1, then defocus, stage 2, and read noise) and at
the same pose with the focus moved (stage 2 and noise only; the difference is the ray
casting), a coarser preview pair (1/8) at a new pose, the read noise of a full pair, and the
PNG encoding of the two images for the widgets.
Wall times are medians over the repeats; the CPU column is the process's CPU time (all
threads), steadier when other jobs share the machine.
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
from vsrlib.study.explore import ExploreHead, image_png, preview_png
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


def _explorer(scene, **options) -> ExploreHead:
    world = VirtualHead(scene, seed=0)
    return ExploreHead(world.device, LensCalibration.nominal((0.105, 0.0175)), use_pyvista=False, **options)


def slider_moves(explorer, name: str, values) -> dict:
    """Set a slider to each value; per move, (wall, CPU) seconds until the right image shows
    the preview and until it shows the full frame. Returns {what shown: [(wall, CPU), ...]}."""
    marks = []
    explorer.images["right"].observe(
        lambda change: marks.append((explorer.shown, time.perf_counter(), time.process_time())), names="value")
    slider = explorer.controls[name]
    out: dict = {}
    for value in values:
        marks.clear()
        wall, cpu = time.perf_counter(), time.process_time()
        slider.value = value
        for shown, t_wall, t_cpu in marks:
            key = "preview" if shown.startswith("preview") else shown
            out.setdefault(key, []).append((t_wall - wall, t_cpu - cpu))
    return out


def _row(name: str, times) -> tuple:
    walls, cpus = zip(*times)
    return name, statistics.median(walls), min(walls), statistics.median(cpus)


def slider_cases(scene, repeats: int) -> list:
    """(name, median, min, CPU) of the slider moves, through the widget tree."""
    rows = []
    pans = [(k + 1) * PAN_STEP_DEG for k in range(repeats)]
    focus = [500 + (k + 1) * (-1) ** k * 3 for k in range(repeats)]
    for case, control, values in (("pan, new pose", "pan", pans), ("focus L, same pose", "focus_left", focus)):
        moves = slider_moves(_explorer(scene), control, values)
        rows.append(_row(f"slider: {case} -> preview", moves["preview"]))
        rows.append(_row(f"slider: {case} -> full", moves["full"]))
    moves = slider_moves(_explorer(scene, preview_decimation=None), "pan", pans)
    rows.append(_row("slider: pan, no preview -> full", moves["full"]))
    return rows


def parts(scene, repeats: int) -> list:
    """The moves taken apart: (name, median, min, CPU)."""
    world = VirtualHead(scene, seed=0)
    device = world.device
    offset = iter(range(1, 10 ** 6))

    def new_pose(grab):
        device.move(pan=math.radians(next(offset) * PAN_STEP_DEG))
        grab()

    def new_focus(grab):
        device.move(focus_left=device.state.focus_left + 1, focus_right=device.state.focus_right + 1)
        grab()

    def previews():
        return [device.grab_preview(side) for side in SIDES]

    rows = []
    for label, grab in (("preview pair", previews), ("full pair", device.grab_pair)):
        pose = median_times([lambda: new_pose(grab)] * repeats)
        focus = median_times([lambda: new_focus(grab)] * repeats)
        rows += [(f"  {label}, new pose", *pose), (f"  {label}, same pose, new focus", *focus),
                 ("  = ray casting (the difference)", *(a - b for a, b in zip(pose, focus)))]
    coarse = median_times([lambda: new_pose(lambda: [device.grab_preview(side, decimation=8) for side in SIDES])]
                          * repeats)
    rows.append(("  preview pair 1/8, new pose", *coarse))
    rr = np.arange(512)
    noise = [lambda k=k: [pixel_noise(k, cam, rr, rr) for cam in (0, 1)] for k in range(repeats)]
    rows.append(("  read noise of a full pair", *median_times(noise)))
    window = (232, 232, 48, 48)
    shown = previews()
    rows.append(("  PNG, two previews", *median_times([lambda: [preview_png(p, window=window) for p in shown]]
                                                      * repeats)))
    image = device.grab("left")
    rows.append(("  PNG, two full frames", *median_times([lambda: [image_png(image, window=window)
                                                                    for _ in SIDES]] * repeats)))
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
    header = f"{'case':<40} {'median ms':>10} {'min ms':>8} {'CPU ms':>8} {'target ms':>10}  {'ok':<3}"
    print(header)
    print("-" * len(header))
    for name, median, best, cpu in slider_cases(scene, args.repeats) + parts(scene, args.repeats):
        preview = name.startswith("slider") and name.endswith("-> preview")
        ok = ("yes" if median * 1e3 <= TARGET_MS else "no") if preview else ""
        target = f"{TARGET_MS:.0f}" if preview else ""
        print(f"{name:<40} {median * 1e3:>10.1f} {best * 1e3:>8.1f} {cpu * 1e3:>8.1f} {target:>10}  {ok:<3}")


if __name__ == "__main__":
    main()
