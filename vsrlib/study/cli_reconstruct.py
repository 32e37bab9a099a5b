"""The ``reconstruct`` command: the six-fixation run of Section 6.3 from the command line.

``python -m vsrlib reconstruct --scene scenes/lab.toml --fixations 6 --out DIR`` builds
the virtual head on the scene, runs :func:`vsrlib.observer.loop.reconstruct` and writes
into ``DIR``:

* ``surface_map.npz`` and ``surface_map.ply`` (the final composite map), and
  ``map_after_fixation_<k>.npz`` for every fixation;
* ``fixation_log.csv`` (one row per fixation) and ``occlusion_log.csv``;
* ``evaluation_by_fixation.csv`` (coverage and depth errors after each fixation, against
  ground truth) and ``metrics.json`` (the names of notebook 05);
* the figures (Figures 3, 9 and 10, coverage, the fixation order, a 3-D view).

Everything is written into a temporary folder beside ``DIR`` and moved into place at
the end, so an interrupted run leaves ``DIR`` as it was. Bad options give a clear
message and exit status 2 before anything is written.

This module is a driver, like a notebook: it builds the world, runs the observer and
hands both to the evaluation (:mod:`vsrlib.evaluate.reconstruction`, shared with
notebook 05, so the two write the same ``metrics.json`` names); it reads no truth itself.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic integration of
   focus, camera vergence, and stereo", ICCV 1988, Sections 5 and 6.3.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

from vsrlib.common.head import ZOOM_MAX_M, ZOOM_MIN_M
from vsrlib.evaluate.reconstruction import evaluate_reconstruction, reconstruction_metrics
from vsrlib.observer.fill import MonocularOptions
from vsrlib.observer.loop import FAILED_CAUSES
from vsrlib.observer.map.surface_map import FUSIONS

__all__ = ["DEFAULT_CALIBRATION", "FIGURE_NAMES", "save_reconstruction_figures", "write_reconstruction",
           "add_subparser", "build_parser", "main"]

DEFAULT_CALIBRATION = Path("results/02_focus_search/focus_calibration.json")
"""The focus calibration notebook 02 writes (used when it exists and none is given)."""

FIGURE_NAMES = ("figure3_occlusion_prediction", "figure9_map_after_2", "figure10_final_map", "coverage_by_fixation",
                "fixation_order_top_view", "map_3d")
"""Figures written by :func:`save_reconstruction_figures` (``.png``; Figure 9 needs two fixations)."""


# ------------------------------------------------------------------------- figures
def save_reconstruction_figures(reconstruction, out_dir, *, tables: dict | None = None, scene=None,
                                prefix: str = "", pyvista: bool = True) -> list:
    """Write the figures of :data:`FIGURE_NAMES` (with ``prefix``) into ``out_dir``.

    ``tables`` maps a label to the :func:`vsrlib.evaluate.reconstruction.evaluate_reconstruction` table of a run (for
    the coverage plot); ``scene``, if given, draws the objects' outlines in the top
    view. With ``pyvista`` False the 3-D view is drawn with matplotlib only.

    Returns
    -------
    list of Path
    """
    import matplotlib.pyplot as plt

    from vsrlib.figures import mapping as figs
    from vsrlib.common.files import save_figure

    out = Path(out_dir)
    written = []

    def save(fig, name):
        written.append(save_figure(fig, out, prefix + name))
        plt.close(fig)

    if reconstruction.surfaces and reconstruction.surfaces[0] is not None:
        view = reconstruction.occlusion_view(0)
        save(figs.plot_figure3(view["prediction"], view["surface_map"], view["left_cam2home"],
                               view["right_cam2home"], left_image=view["left_image"],
                               right_image=view["right_image"]), "figure3_occlusion_prediction")
    n = len(reconstruction.maps)
    if n >= 2:
        save(figs.plot_map_after(reconstruction, 2, title="Figure 9: the map after the second fixation"),
             "figure9_map_after_2")
    if n >= 1:
        save(figs.plot_map_after(reconstruction, n, title=f"Figure 10: the map after {n} fixations"),
             "figure10_final_map")
    if tables:
        save(figs.plot_coverage(tables), "coverage_by_fixation")
    drawer = None
    if scene is not None:
        from functools import partial

        from vsrlib.figures.fixation import draw_scene_top

        drawer = partial(draw_scene_top, scene=scene)   # drawer(ax)
    save(figs.plot_fixation_top_view(reconstruction, scene_drawer=drawer), "fixation_order_top_view")
    if reconstruction.map is not None:
        if pyvista:
            fig, _ = figs.plot_map_3d_view(reconstruction.map, fixation_points=reconstruction.fixation_points())
        else:
            fig = figs.plot_map_3d(reconstruction.map, fixation_points=reconstruction.fixation_points())
        save(fig, "map_3d")
    return written


def write_reconstruction(world, reconstruction, out_dir, *, extra_metrics: dict | None = None,
                         figures: bool = True, pyvista: bool = True, scene=None) -> dict:
    """Write a reconstruction's products into ``out_dir`` (existing files are replaced).

    Map (npz, PLY, per-fixation npz), logs (CSV), ``evaluation_by_fixation.csv``,
    ``metrics.json`` (:func:`vsrlib.evaluate.reconstruction.reconstruction_metrics` plus ``extra_metrics``) and the
    figures. Returns the metrics.
    """
    from vsrlib.common.files import atomic_write_bytes, write_metrics

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    reconstruction.save(out)
    table = evaluate_reconstruction(world, reconstruction)
    atomic_write_bytes(out / "evaluation_by_fixation.csv", table.to_csv(index=False, float_format="%.6g").encode())
    metrics = reconstruction_metrics(world, reconstruction, table=table)
    metrics.update(extra_metrics or {})
    if figures:
        save_reconstruction_figures(reconstruction, out, tables={reconstruction.parameters["mode"]: table},
                                    scene=scene, pyvista=pyvista)
    write_metrics(out, metrics)
    return metrics


def write_monocular_fill(world, calibration, reconstruction, out_dir, *, views: int, zoom_mm: float | None = None,
                         progress: bool = False) -> dict:
    """Fill the reconstruction's final map by monocular views and write the result into ``out_dir``.

    ``views`` views at ``zoom_mm`` (mm; default :class:`vsrlib.observer.fill.MonocularOptions`'s);
    ``map.npz`` (the filled map), ``fill_log.csv`` (one row per view); returns the fill's
    figures against truth (:func:`vsrlib.evaluate.monocular.fill_metrics`).
    """
    from vsrlib.common.files import atomic_write_bytes
    from vsrlib.evaluate.monocular import fill_metrics
    from vsrlib.observer.fill import fill_by_monocular_focus
    from vsrlib.observer.map.io import save_map

    options = MonocularOptions(aims=views) if zoom_mm is None else MonocularOptions(aims=views, zoom_m=zoom_mm / 1e3)
    fill = fill_by_monocular_focus(world.device, calibration, reconstruction.map, options=options, progress=progress)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_map(fill.map, out / "map.npz")
    atomic_write_bytes(out / "fill_log.csv", fill.log.to_csv(index=False, float_format="%.6g").encode())
    return {**fill_metrics(world, reconstruction.map, fill, field=tuple(reconstruction.parameters["field_rad"])),
            "zoom_mm": options.zoom_m * 1e3}


# ---------------------------------------------------------------------- command line
def _at_least(minimum, cast):
    """An argparse type: ``cast`` of the text, finite and >= ``minimum``."""
    what = "an integer" if cast is int else "a finite number"

    def parse(text: str):
        try:
            value = cast(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what} >= {minimum}, got {text!r}") from None
        if not math.isfinite(value) or value < minimum:
            raise argparse.ArgumentTypeError(f"must be {what} >= {minimum}, got {text!r}")
        return value

    parse.__name__ = f"{cast.__name__} >= {minimum}"
    return parse


_positive_int = _at_least(1, int)
_non_negative_int = _at_least(0, int)
_weight = _at_least(0, float)


def _focal_length_mm(text: str) -> float:
    """An argparse type: a focal length of the zoom lens in mm (17.5..105)."""
    lo, hi = ZOOM_MIN_M * 1e3, ZOOM_MAX_M * 1e3
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and lo <= value <= hi):
        raise argparse.ArgumentTypeError(f"must be a focal length in mm, {lo:g}..{hi:g}, got {text!r}")
    return value


def _step_deg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an angle in degrees, 0 < step <= 20, got {text!r}") from None
    if not (math.isfinite(value) and 0 < value <= 20):
        raise argparse.ArgumentTypeError(f"must be an angle in degrees, 0 < step <= 20, got {text!r}")
    return value


_DESCRIPTION = (
    "Run the surface-reconstruction algorithm of Abbott & Ahuja (ICCV 1988, Section 5) on the virtual head: the "
    "paper's first fixation (the left image centre, an occlusion found by focus), then targets chosen on the map's "
    "border by f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0), checked against the map before the right camera is "
    "focused, fixated, and mapped by seeded stereo. Writes into --out: surface_map.npz and surface_map.ply, "
    "map_after_fixation_<k>.npz, fixation_log.csv, occlusion_log.csv, evaluation_by_fixation.csv and "
    "metrics.json (against ground truth; the names of notebook 05) and the figures (Figures 3, 9, 10, coverage, "
    "fixation order, 3-D view). Output goes to a temporary folder beside --out and is moved into place at the end.")
_EPILOG = "Exit status: 0 on success, 2 for bad options (nothing is written), 1 if the run fails."


def _add_loop_variants(p: argparse.ArgumentParser) -> None:
    """The loop's variants (the paper's future work and the extensions), each off by default."""
    p.add_argument("--verged", action="store_true",
                   help="stereo on the verged pair the fixation registered (the paper's future work, Section "
                        "6.2) instead of the pair at zero vergence")
    p.add_argument("--verged-near", action="store_true",
                   help="stereo on the verged pair only at a near fixation, where the pair at zero vergence "
                        "would share less than half its columns at the fixation depth (nearer than 1.48 m at "
                        "17.5 mm), and on the pair at zero vergence otherwise (an extension; the sweep's "
                        "stereo = verged_near)")
    p.add_argument("--joint", action="store_true",
                   help="choose the fixation point and the local surface together by the criterion of Section "
                        "4.2.2 (the paper's future work) instead of fixating, then estimating")
    p.add_argument("--fusion", choices=FUSIONS, default="confidence",
                   help="how the map fuses the estimates of a cell: by the merge filter's confidence (default) "
                        "or by inverse variance, each stereo point carrying its range's standard deviation")
    p.add_argument("--continuation", action="store_true",
                   help="also match the continuation of the planes the seeded matching found, along each plane, "
                        "on the same pair (the surface-smoothness criterion of Section 4.1.2, an extension; "
                        "no frame is added)")
    p.add_argument("--home-visibility", action="store_true",
                   help="merge only the points the home origin (the map's viewpoint) sees: a point the left "
                        "camera sees beside a nearer surface that hides it from home is left out, and a fine "
                        "lattice of focus windows (16 px every 8 px, on the focus grid's own frames) seeds "
                        "stereo on surfaces too thin for the 10 x 10 grid, so that they are seen to hide "
                        "(an extension; the sweep's visibility = home; with --verged, no lattice: it is "
                        "measured on the parallel pair only)")
    p.add_argument("--near-fixation", action="store_true",
                   help="fixate a target nearer than the lenses focus (about 1 m): its left image centre ranged "
                        "by stereo on one pair at 17.5 mm, then registered by vergence there (an extension; the "
                        "sweep's near = stereo)")
    p.add_argument("--monocular", type=_at_least(0, int), default=0, metavar="VIEWS",
                   help="after the fixations, this many views of the map's holes by monocular focus "
                        "(an extension; the sweep's monocular): the filled map goes to OUT/monocular/, what the "
                        "views cost and added to metrics.json's 'monocular' (default 0: none)")
    p.add_argument("--monocular-zoom", type=_focal_length_mm, default=MonocularOptions().zoom_m * 1e3, metavar="MM",
                   help="the focal length of those views, mm, 17.5..105 (default %(default)g; the sweep's "
                        "monocular_zoom)")
    p.add_argument("--retry-after-failure", nargs="?", const="any", default=None, choices=FAILED_CAUSES,
                   metavar="CAUSES",
                   help="a fixation that fails leaves only the directions it tried, not their whole "
                        "neighbourhood as an unproductive fixation does: after any failure (no value, or 'any': "
                        "the sweep's after_failure = retry) or only after a failed vergence registration "
                        "('registration': after_failure = retry_registration)")


def _add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    from vsrlib.observer.loop import MODES
    from vsrlib.observer.select.targets import DEFAULT_K1_PER_M, DEFAULT_K2_PER_RAD, DEFAULT_K3_PER_RAD, DEFAULT_K4

    p.add_argument("--scene", type=Path, default=Path("scenes/lab.toml"),
                   help="scene file (TOML) to reconstruct (default: scenes/lab.toml)")
    p.add_argument("--fixations", type=_positive_int, default=6,
                   help="number of fixations to perform, >= 1 (default 6, as in Section 6.3); a failed "
                        "fixation counts and is logged")
    p.add_argument("--out", type=Path, required=True,
                   help="output folder (created; its previous contents are replaced when the run succeeds)")
    p.add_argument("--mode", choices=MODES, default="paper",
                   help="stereo seeds: 'paper' = the largest same-depth rectangle of the focus grid round the "
                        "fixation cell (Section 6.3), 'full_grid' = every confident focus-grid cell "
                        "(default: paper)")
    p.add_argument("--seed", type=_non_negative_int, default=0,
                   help="seed of the virtual head's image noise (default 0); the same seed and options give "
                        "the same metrics.json")
    p.add_argument("--calibration", type=Path, default=None,
                   help="focus calibration JSON (default: results/02_focus_search/focus_calibration.json if it "
                        "exists, else the lenses are calibrated first, Section 6.1)")
    p.add_argument("--k1", type=_weight, default=DEFAULT_K1_PER_M,
                   help=f"weight of the range R(P) in f, 1/m (default {DEFAULT_K1_PER_M})")
    p.add_argument("--k2", type=_weight, default=DEFAULT_K2_PER_RAD,
                   help=f"weight of the angle from the current fixation A(P, Pi), 1/rad "
                        f"(default {DEFAULT_K2_PER_RAD})")
    p.add_argument("--k3", type=_weight, default=DEFAULT_K3_PER_RAD,
                   help=f"weight of the angle from the first fixation A(P, P0), 1/rad (default {DEFAULT_K3_PER_RAD})")
    p.add_argument("--step-deg", type=_step_deg, default=None,
                   help="how far past the map's border a new target lies, degrees, 0 < step <= 20 "
                        "(default: 1 in the paper mode, Section 6.3; half the view at 17.5 mm, 10.7, in the "
                        "full-grid mode)")
    p.add_argument("--k4", type=_weight, default=DEFAULT_K4,
                   help=f"weight of criterion 8 (Section 4.1.2), dimensionless: candidates are ranked by "
                        f"f + k4 (1 - U), U the unmapped share of the field in the view at 17.5 mm about the new "
                        f"direction; 0 ranks by f alone (default {DEFAULT_K4})")
    p.add_argument("--k5", type=_weight, default=0.0,
                   help="weight of criterion 2 (image structure, Section 4.1.2: the texture the last wide image "
                        "shows about a candidate), dimensionless; 0, the default, is the paper's choice")
    p.add_argument("--k6", type=_weight, default=0.0,
                   help="weight of criterion 5 (object boundaries of the map, Section 4.1.2: the nearer side "
                        "first), dimensionless; 0, the default, is the paper's choice")
    _add_loop_variants(p)
    p.add_argument("--quick", action="store_true",
                   help="quick mode: calibrate with three distances when calibrating, and draw the 3-D view "
                        "with matplotlib instead of pyvista")
    p.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    p.set_defaults(func=run)
    return p


def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Add the ``reconstruct`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "reconstruct", help="run the active surface reconstruction (Section 5) on a scene and write the map",
        description=_DESCRIPTION, epilog=_EPILOG)
    return _add_arguments(p)


def build_parser() -> argparse.ArgumentParser:
    """A stand-alone parser for the command's options (``python -m vsrlib.study.cli_reconstruct``)."""
    return _add_arguments(argparse.ArgumentParser(prog="python -m vsrlib reconstruct", description=_DESCRIPTION,
                                                  epilog=_EPILOG))


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _check_arguments(args):
    """Every check of the command's options before anything is written.

    Returns
    -------
    tuple or int
        (scene_path, scene, out, weights, calibration, calibration_source), or the exit
        status 2 after printing the error.
    """
    from vsrlib.observer.cues.calibration import CalibrationError, LensCalibration
    from vsrlib.observer.select.targets import TargetWeights
    from vsrlib.world.scene import SceneError, load_scene

    if args.verged and args.verged_near:
        return _fail("--verged and --verged-near are two choices of the stereo pair: give one")
    scene_path = Path(args.scene)
    if not scene_path.is_file():
        return _fail(f"--scene {str(scene_path)!r}: no such scene file")
    try:
        scene = load_scene(scene_path)
    except SceneError as e:
        return _fail(f"--scene: {e}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        return _fail(f"--out {str(out)!r} is a file, not a folder")
    try:
        weights = TargetWeights(k1=args.k1, k2=args.k2, k3=args.k3, k4=args.k4, k5=args.k5, k6=args.k6)
    except (TypeError, ValueError) as e:
        return _fail(f"--k1 .. --k6: {e}")
    calibration = None
    calibration_source = "calibrated by the command (Section 6.1)"
    cal_path = args.calibration if args.calibration is not None else (DEFAULT_CALIBRATION if
                                                                      DEFAULT_CALIBRATION.is_file() else None)
    if cal_path is not None:
        try:
            calibration = LensCalibration.load(cal_path)
        except (FileNotFoundError, CalibrationError) as e:
            return _fail(f"--calibration: {e}")
        calibration_source = str(cal_path)
    return scene_path, scene, out, weights, calibration, calibration_source


def _move_into_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` by the finished folder ``tmp`` (the old one is removed last)."""
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
        out.replace(old / out.name)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)          # mkdtemp makes an owner-only folder
    tmp.replace(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _print_summary(metrics: dict, rec, out: Path) -> None:
    print(f"{metrics['fixations']} fixation(s) ({metrics['successful_fixations']} successful, order: "
          f"{', '.join(o or '-' for o in metrics['fixation_order'])}); {rec.stop_reason}")
    print(f"map: {metrics['map_cells']} cells, mean |rel. error| {100 * metrics['mean_abs_rel_error']:.3f} %, "
          f"gross {100 * metrics['gross_error_fraction']:.3f} %, coverage {100 * metrics['coverage']:.1f} % of "
          f"the field; occlusion predicted from the map: {metrics['occlusion_predicted_from_map']}")
    if "monocular" in metrics:
        m = metrics["monocular"]
        print(f"monocular views: {m['views']} at {m['zoom_mm']:g} mm ({m['frames']} frames), {m['cells_new']} cells "
              f"added, coverage "
              f"{100 * m['coverage_before']:.1f} -> {100 * m['coverage_after']:.1f} % (the filled map: monocular/)")
    print(f"written to {out}")


def run(args) -> int:
    """Run the ``reconstruct`` command from parsed arguments; returns the exit status."""
    checked = _check_arguments(args)
    if isinstance(checked, int):
        return checked
    scene_path, scene, out, weights, calibration, calibration_source = checked

    from vsrlib.evaluate.fixation import calibrate_for_fixation
    from vsrlib.observer.estimate.continuation import CONTINUATION_PLANES
    from vsrlib.observer.estimate.merge_filter import MergeFilterOptions
    from vsrlib.observer.estimate.seed_hypotheses import FINE_GRID
    from vsrlib.observer.estimate.stereo import NEAR_OVERLAP
    from vsrlib.observer.loop import SelectionOptions, reconstruct
    from vsrlib.world.render import VirtualHead

    if calibration is None:
        calibration = calibrate_for_fixation(seed=args.seed, quick=args.quick)
    world = VirtualHead(scene, seed=args.seed)
    selection = SelectionOptions(step=None if args.step_deg is None else math.radians(args.step_deg))
    if args.retry_after_failure is not None:
        selection = selection.retrying_after_failure(args.retry_after_failure)
    rec = reconstruct(world.device, calibration, fixations=args.fixations, mode=args.mode, weights=weights,
                      selection=selection,
                      stereo_options={"vergence_reset": not args.verged,
                                      "continuation": CONTINUATION_PLANES if args.continuation else 0,
                                      # the fine focus lattice is measured on the parallel pair only
                                      **({"fine_grid": FINE_GRID} if args.home_visibility and not args.verged
                                         else {}),
                                      **({"verge_below_overlap": NEAR_OVERLAP} if args.verged_near else {})},
                      merge_filter=MergeFilterOptions(home_visibility=args.home_visibility),
                      fixation_options={"near_fixation": True} if args.near_fixation else None,
                      estimation="joint" if args.joint else "two_step", fusion=args.fusion,
                      progress=not args.no_progress)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        extra = {"seed": args.seed, "scene": str(scene_path), "quick": bool(args.quick),
                 "calibration_source": calibration_source}
        if args.monocular and rec.map is not None:
            extra["monocular"] = write_monocular_fill(world, calibration, rec, tmp / "monocular", views=args.monocular,
                                                      zoom_mm=args.monocular_zoom, progress=not args.no_progress)
        metrics = write_reconstruction(world, rec, tmp, scene=scene, pyvista=not args.quick, extra_metrics=extra)
        _move_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _print_summary(metrics, rec, out)
    return 0


def main(argv=None) -> int:
    """Parse the command's options (without the ``reconstruct`` word) and run it; returns the exit status."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
