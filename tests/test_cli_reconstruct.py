"""The ``reconstruct`` command line (vsrlib.study.cli_reconstruct)."""

from __future__ import annotations

import argparse
import json

import pytest

from vsrlib.study import cli_reconstruct as cli
from vsrlib.observer.map.io import load_map

OPTIONS = ("--scene", "--fixations", "--out", "--mode", "--seed", "--calibration", "--k1", "--k2", "--k3",
           "--k4", "--k5", "--k6", "--verged", "--joint", "--fusion", "--continuation", "--retry-after-failure",
           "--step-deg", "--quick", "--no-progress", "--home-visibility", "--monocular", "--monocular-zoom",
           "--near-fixation")


def test_help_documents_every_option(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for option in OPTIONS:
        assert option in text
    assert "paper" in text and "full_grid" in text and "metrics.json" in text


def test_subcommand_plugs_into_a_parent_parser(capsys):
    parser = argparse.ArgumentParser(prog="python -m vsrlib")
    cli.add_subparser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["reconstruct", "--out", "x", "--fixations", "3", "--mode", "full_grid"])
    assert args.func is cli.run and args.fixations == 3 and args.mode == "full_grid"
    with pytest.raises(SystemExit) as exc:
        parser.parse_args(["reconstruct", "--help"])
    assert exc.value.code == 0 and "--step-deg" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--fixations", "0"], "must be an integer >= 1"),
    (["--fixations", "two"], "must be an integer >= 1"),
    (["--mode", "frontal"], "invalid choice: 'frontal'"),
    (["--k1", "-1"], "must be a finite number >= 0"),
    (["--k5", "-0.5"], "must be a finite number >= 0"),
    (["--step-deg", "45"], "0 < step <= 20"),
    (["--seed", "-3"], "must be an integer >= 0"),
    (["--monocular", "-1"], "must be an integer >= 0"),
    (["--monocular-zoom", "10"], "must be a focal length in mm, 17.5..105, got '10'"),
])
def test_bad_option_values_exit_2(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        cli.main(["--out", str(out)] + argv)
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_bad_paths_exit_2_without_writing(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["--scene", str(tmp_path / "nope.toml"), "--out", str(out)]) == 2
    assert "no such scene file" in capsys.readouterr().err
    bad_scene = tmp_path / "bad.toml"
    bad_scene.write_text("[scene]\nname = 1\n")
    assert cli.main(["--scene", str(bad_scene), "--out", str(out)]) == 2
    assert "--scene" in capsys.readouterr().err
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    assert cli.main(["--out", str(a_file)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err
    assert a_file.read_text() == "keep me"
    assert cli.main(["--out", str(out), "--calibration", str(tmp_path / "missing.json")]) == 2
    assert "--calibration" in capsys.readouterr().err
    assert cli.main(["--out", str(out), "--k1", "0", "--k2", "0", "--k3", "0"]) == 2
    assert "all zero" in capsys.readouterr().err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "bad.toml"]


def test_one_fixation_run_writes_everything(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "stale.txt").write_text("from an earlier run")
    assert cli.main(["--fixations", "1", "--out", str(out), "--quick", "--no-progress", "--seed", "1"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"surface_map.npz", "surface_map.ply", "map_after_fixation_1.npz", "fixation_log.csv",
            "occlusion_log.csv", "evaluation_by_fixation.csv", "metrics.json", "figure3_occlusion_prediction.png",
            "figure10_final_map.png", "coverage_by_fixation.png", "fixation_order_top_view.png",
            "map_3d.png"} <= names
    assert "stale.txt" not in names                          # the folder was replaced as a whole
    assert [p.name for p in tmp_path.iterdir()] == ["run"]   # no temporary folder left behind
    m = json.loads((out / "metrics.json").read_text())
    for key in ("fixations", "mean_abs_rel_error", "gross_error_fraction", "coverage_by_fixation",
                "occlusion_predicted_from_map", "per_object", "fixation_order"):
        assert key in m
    assert m["fixations"] == 1 and len(m["coverage_by_fixation"]) == 1
    assert m["fixation_order"] == ["barrel"] and m["occlusions_by_focus"] == 1
    assert m["occlusion_predicted_from_map"] is False          # one fixation: no map to predict from yet
    assert m["mean_abs_rel_error"] < 0.0015 and m["gross_error_fraction"] <= 0.001
    assert load_map(out / "surface_map.npz").n_mapped == m["map_cells"] > 1000
    assert "1 fixation(s)" in capsys.readouterr().out


def test_monocular_views_fill_the_map_and_say_what_they_added(tmp_path, capsys):
    """--monocular 1 --monocular-zoom 35: the loop's products as without it, and the filled map in monocular/."""
    out = tmp_path / "run"
    assert cli.main(["--fixations", "1", "--mode", "full_grid", "--out", str(out), "--quick", "--no-progress",
                     "--monocular", "1", "--monocular-zoom", "35"]) == 0
    assert {"map.npz", "fill_log.csv"} <= {p.name for p in (out / "monocular").iterdir()}
    m = json.loads((out / "metrics.json").read_text())
    mono = m["monocular"]
    loop_map, filled = load_map(out / "surface_map.npz"), load_map(out / "monocular" / "map.npz")
    assert loop_map.n_mapped == m["map_cells"] and filled.n_mapped == m["map_cells"] + mono["cells_new"]
    assert mono["views"] == 1 and mono["frames"] > 0 and mono["coverage_before"] == pytest.approx(m["coverage"])
    # against truth: what the view added is accurate (measured on the lab, seed 0, at 105 mm: all within 1 %)
    assert mono["added"]["cells"] > 100 and mono["added"]["within_1pct"] >= 0.95
    assert mono["coverage_after"] > mono["coverage_before"]
    assert mono["zoom_mm"] == 35.0 and "monocular views: 1 at 35 mm" in capsys.readouterr().out


def _loop_options(monkeypatch, tmp_path, *flags_list) -> list:
    """The options the command line gives the loop for each list of flags (the loop itself is not run)."""
    from vsrlib.observer import loop

    seen = []

    class Stop(Exception):
        pass

    def fake_reconstruct(device, calibration, **options):
        seen.append(options)
        raise Stop

    monkeypatch.setattr(loop, "reconstruct", fake_reconstruct)
    for flags in flags_list:
        with pytest.raises(Stop):
            cli.main(["--out", str(tmp_path / "run"), "--calibration", str(cli.DEFAULT_CALIBRATION),
                      "--no-progress", *flags])
    return seen


def test_retry_after_failure_reaches_the_loop(tmp_path, monkeypatch):
    """--retry-after-failure gives the loop a failed fixation's radius of the tried directions; without it
    the loop keeps the unproductive radius (failed_radius None)."""
    from vsrlib.observer import loop

    seen = [options["selection"] for options in _loop_options(
        monkeypatch, tmp_path, [], ["--retry-after-failure"], ["--retry-after-failure", "registration"])]
    assert seen[0].failed_radius is None
    assert seen[1].failed_radius == loop.SelectionOptions().exclude_radius and seen[1].failed_causes == "any"
    assert seen[2].failed_radius == seen[1].failed_radius and seen[2].failed_causes == "registration"


def test_home_visibility_and_the_stereo_pair_reach_the_loop(tmp_path, monkeypatch, capsys):
    """--home-visibility gives the loop the fine focus lattice and the home-visibility merge filter
    (the sweep's visibility = home); without it neither; with --verged the filter but no lattice (it is
    measured on the parallel pair only); --verged-near the verged pair at a near fixation only (the
    sweep's stereo = verged_near); --verged with --verged-near is an error (exit 2)."""
    from vsrlib.observer.estimate.seed_hypotheses import FINE_GRID
    from vsrlib.observer.estimate.stereo import NEAR_OVERLAP

    seen = _loop_options(monkeypatch, tmp_path, [], ["--home-visibility"], ["--home-visibility", "--verged"],
                         ["--verged-near"])
    assert "fine_grid" not in seen[0]["stereo_options"] and not seen[0]["merge_filter"].home_visibility
    assert seen[1]["stereo_options"]["fine_grid"] == FINE_GRID and seen[1]["merge_filter"].home_visibility
    assert "fine_grid" not in seen[2]["stereo_options"] and seen[2]["merge_filter"].home_visibility
    assert seen[2]["stereo_options"]["vergence_reset"] is False
    assert seen[3]["stereo_options"] == {"vergence_reset": True, "continuation": 0,
                                         "verge_below_overlap": NEAR_OVERLAP}
    assert "verge_below_overlap" not in seen[0]["stereo_options"]
    assert cli.main(["--out", str(tmp_path / "run"), "--verged", "--verged-near"]) == 2
    assert "--verged and --verged-near" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_near_fixation_reaches_the_fixation(tmp_path, monkeypatch):
    """--near-fixation gives every fixation near_fixation=True (the sweep's near = stereo); without it the
    loop gets no fixation options (the paper's fixation)."""
    seen = _loop_options(monkeypatch, tmp_path, [], ["--near-fixation"])
    assert seen[0]["fixation_options"] is None and seen[1]["fixation_options"] == {"near_fixation": True}
