"""The report's sweep columns (vsrlib.study.report) and the config's sweep selectors (reproduce.load_config).

A small sweep table is written here by hand in the sweep's format (lab seeds 0..3 and one
other scene, with known values), and the report is generated from it: the "holds in k
of N (lab seeds)" column, the per-scene table, the plain sentence for a claim that holds
for seed 0 only, and the note when the table is missing.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from vsrlib.study import report as rep
from vsrlib.study import reproduce as rp
from vsrlib.study.sweep_store import table_frame

PARAMS = dict(stage=None, scene=None, mode=None, fixations=None, seed=None, noise_sigma=1.0, quick=False)


def recon(seed, *, scene="scenes/lab.toml", mode="paper", **figures):
    row = {"coverage": 0.3, "field_mean_abs_rel_error": 1e-3, "mapped_fraction": 0.3, "successful_fixations": 6,
           "fixations": 6, "mode": mode, "first_fixation_object": "barrel", **figures}
    task = {**PARAMS, "stage": "reconstruct", "scene": scene, "mode": mode, "fixations": 6, "seed": seed}
    return {"task_id": f"{scene}-{mode}-{seed}", "task": task, "status": "ok", "row": row, "error": "",
            "seconds": 1.0, "worker": "w"}


def write_table(folder: Path) -> Path:
    """Lab paper: error fine on 0, 1, 3; seed 2 below the floor; first object the barrel on seed 0 only."""
    recs = [recon(0), recon(1, first_fixation_object="box"), recon(2, mapped_fraction=0.1,
                                                                   first_fixation_object="rear_wall"),
            recon(3, first_fixation_object="table")]
    recs += [recon(s, mode="full_grid", coverage=c) for s, c in enumerate((0.86, 0.84, 0.9, 0.88))]
    recs += [recon(s, scene="scenes/corridor.toml", field_mean_abs_rel_error=e, successful_fixations=d)
             for s, (e, d) in enumerate(((1e-3, 6), (3e-3, 5)))]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "table.csv"
    table_frame(recs).to_csv(path, index=False)
    return path


CONFIG_HEADER = '''
[notebooks.nb]
path = "{nb}"
outputs = ["metrics.json"]

[sweep]
table = "{table}"
'''

CONFIG = CONFIG_HEADER + '''
[[claims]]
statement = "The map is accurate."
section = "6.3"
notebook = "nb"
metric = "err"
comparison = "<="
threshold = 0.0015
kind = "accuracy"
coverage_metric = "kept"
coverage_min = 0.2
sweep = {{ stage = "reconstruct", mode = "paper", column = "field_mean_abs_rel_error", coverage_column = "mapped_fraction", gallery_modes = ["paper", "full_grid"] }}

[[claims]]
statement = "The first fixation lands on the barrel."
section = "6.3"
notebook = "nb"
metric = "first"
comparison = "=="
threshold = "barrel"
kind = "comparison"
sweep = {{ stage = "reconstruct", mode = "paper", column = "first_fixation_object" }}

[[claims]]
statement = "Full grid covers 85 %."
section = "4"
notebook = "nb"
metric = "full"
comparison = ">="
threshold = 0.85
kind = "coverage"
sweep = {{ stage = "reconstruct", mode = "full_grid", column = "coverage", gallery_modes = ["full_grid"] }}

[[claims]]
statement = "Real data."
section = "2.1"
notebook = "nb"
metric = "margin"
comparison = ">="
threshold = 0.0
not_swept = "real data, no seed"
'''


def config_for(tmp_path: Path, table: Path):
    path = tmp_path / "reproduce.toml"
    path.write_text(CONFIG.format(nb=tmp_path / "nb.ipynb", table=table))
    return rp.load_config(path)


def test_report_counts_each_claim_on_the_lab_seeds_and_every_scene(tmp_path):
    config = config_for(tmp_path, write_table(tmp_path / "sweep"))
    results = tmp_path / "results"
    (results / "nb").mkdir(parents=True)
    (results / "nb" / "metrics.json").write_text(json.dumps({"err": 1e-3, "kept": 0.3, "first": "barrel",
                                                            "full": 0.8, "margin": -0.1}))
    text = rep.write_report(config, results).read_text()
    claims = text.split("## The claims on every scene")[0]
    assert "| holds | holds in k of N (lab seeds) | figure |" in claims
    assert "| <= 0.0015, coverage >= 0.2 | yes | 3 of 4 (1 below the coverage floor) |" in claims
    # holds for the single run (seed 0) and on 1 of 4 seeds: said plainly, in the cell and below the table
    assert "| == barrel | yes | **1 of 4: holds for seed 0, not for most seeds** |" in claims
    assert "but not for most seeds of the lab scene:**" in claims
    assert "- 6.3: `first` == barrel: holds on 1 of 4 seeds\n" in claims
    assert "| >= 0.85 | **no** | 3 of 4 |" in claims
    assert "| >= 0 | **no** | not swept: real data, no seed |" in claims
    gallery = text.split("## The claims on every scene of the sweep")[1].split("## Notebooks")[0]
    header = ("| scene | mode | `field_mean_abs_rel_error` <= 0.0015, `mapped_fraction` >= 0.2 | `coverage` >= 0.85 "
              "| `all_fixations_succeeded` == true |")
    assert header in gallery
    assert ("| lab | paper | 3 of 4 (1 below the coverage floor); median 0.001, worst 0.001 (seed 0) | — "
            "| 4 of 4 |") in gallery
    assert "| lab | full_grid | 4 of 4; median 0.001, worst 0.001 (seed 0) | 3 of 4; median 0.87, worst 0.84 (seed 1) |" \
        in gallery
    seed_0_only = "**1 of 2: holds for seed 0, not for most seeds**"
    assert f"| corridor | paper | {seed_0_only}; median 0.002, worst 0.003 (seed 1) | — | {seed_0_only} |" in gallery
    assert "**Holds for seed 0 but not for most seeds:** corridor / paper: `field_mean_abs_rel_error`" in gallery
    # the same counts as frames (the notebook's tables)
    table, failures, missing = rep.load_sweep(config)
    frame = rep.sweep_claim_counts(config, table, failures).set_index("metric")
    assert (frame.loc["err", "k"], frame.loc["err", "n"], frame.loc["first", "holds_for_seed_0"]) == (3, 4, True)
    assert frame.loc["margin", "note"] == "not swept: real data, no seed" and missing == ""
    per_scene = rep.gallery_claim_counts(config, table, failures)
    assert len(per_scene) == 3 * 3      # lab paper, lab full grid, corridor paper; three criteria each
    assert rep.gallery_limits(config) == {"field_mean_abs_rel_error": 0.0015, "coverage": 0.85}


def test_report_without_the_table_says_run_make_sweep(tmp_path):
    config = config_for(tmp_path, tmp_path / "not_made" / "table.csv")
    text = rep.write_report(config, tmp_path / "results").read_text()
    assert "| no sweep table |" in text
    assert "No sweep table: run `make sweep`" in text and "not_made/table.csv is missing" in text


@pytest.mark.parametrize("selector, message", [
    ('{ stage = "reconstruct", column = "coverage", colour = 1 }', r"claims\[0\].sweep: unknown key\(s\) \['colour'\]"),
    ('{ stage = "reconstruct" }', r"claims\[0\].sweep: needs column"),
    ('{ stage = "mapping", column = "coverage" }', r"stage = 'mapping': expected one of ablation, fixation, focus"),
    ('{ stage = "focus", column = "x", mode = "paper" }', r"mode: stage 'focus' takes no mode"),
    ('{ stage = "reconstruct", column = "x", mode = "grid" }', r"modes are 'paper' or 'full_grid'"),
    ('{ stage = "reconstruct", column = "x", gallery_modes = "paper" }', r"gallery_modes a list"),
    ('{ stage = "reconstruct", column = "x", fixations = 0 }', r"fixations = 0: expected an integer >= 1"),
    ('{ stage = "reconstruct", column = "x", scan = "full" }', r"scan: stage 'reconstruct' takes no scan"),
    ('{ stage = "ablation", column = "x", scan = "wide" }', r"scan = 'wide': expected one of paper, full"),
    ('"coverage"', r"sweep = 'coverage': expected a table"),
])
def test_bad_sweep_selector_is_refused(tmp_path, selector, message):
    path = tmp_path / "bad.toml"
    path.write_text(f'[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
                    f'metric = "m"\ncomparison = "<="\nthreshold = 1\nsweep = {selector}\n')
    with pytest.raises(rp.ReproduceError, match=message):
        rp.load_config(path)


@pytest.mark.parametrize("extra, message", [
    ('kind = "accuracy"\ncoverage_metric = "kept"\ncoverage_min = 0.2\n'
     'sweep = { stage = "reconstruct", column = "err" }\n', r"coverage floor: name its column \(coverage_column\)"),
    ('sweep = { stage = "reconstruct", column = "err" }\nnot_swept = "why"\n', r"sweep and not_swept exclude"),
    ('not_swept = ""\n', r"not_swept = '': expected the reason"),
])
def test_claim_sweep_keys_go_together(tmp_path, extra, message):
    path = tmp_path / "bad.toml"
    path.write_text('[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
                    'metric = "err"\ncomparison = "<="\nthreshold = 1\n' + extra)
    with pytest.raises(rp.ReproduceError, match=message):
        rp.load_config(path)


@pytest.mark.parametrize("table, message", [
    ('[sweep]\ntable = "t.csv"\ncolour = 1\n', r"\[sweep\]: needs keys \['table'\].*unknown \['colour'\]"),
    ('[sweep]\nscene = "scenes/lab.toml"\n', r"\[sweep\]: needs keys \['table'\].*missing \['table'\]"),
    ('[sweep]\ntable = "t.csv"\nnoise_sigma = "one"\n', r"noise_sigma = 'one': expected grey levels"),
    ('[sweep]\ntable = "t.csv"\nreference_seed = -1\n', r"reference_seed = -1: expected an integer >= 0"),
])
def test_bad_sweep_table_is_refused(tmp_path, table, message):
    path = tmp_path / "bad.toml"
    path.write_text('[notebooks.a]\npath = "a.ipynb"\n' + table)
    with pytest.raises(rp.ReproduceError, match=message):
        rp.load_config(path)


def test_the_study_config_maps_every_claim_the_sweep_measures():
    """Every claim of notebooks 02, 03, 05 and 07 (the ablation stage) and 04's patch claims has a selector;
    the others say why not."""
    config = rp.load_config(rp.DEFAULT_CONFIG)
    assert config.sweep is not None and config.sweep.table.name == "table.csv"
    for claim in config.claims:
        measured = claim.notebook in ("02_focus_search", "03_fixation", "05_six_fixation_map",
                                      "07_integration_ablation") or claim.metric.startswith("patch_")
        if claim.notebook == "07_integration_ablation":
            assert claim.sweep["stage"] == "ablation", claim.metric
        assert bool(claim.sweep) is measured, claim.metric
        assert bool(claim.sweep) != bool(claim.not_swept), claim.metric
    gallery = {c.metric: c.sweep["gallery_modes"] for c in config.claims if c.sweep.get("gallery_modes")}
    assert gallery == {"field_mean_abs_rel_error": ["paper", "full_grid"],
                       "field_gross_error_fraction": ["paper", "full_grid"], "full_grid_coverage": ["full_grid"]}


def test_report_says_per_scene_whether_the_abstracts_claim_holds(tmp_path):
    """A notebook whose metrics carry a ``gallery`` (notebook 07's) gets its own section; an ablation claim is
    counted on the ablation rows of the lab seeds."""
    recs = [{"task_id": f"abl-{seed}", "status": "ok", "error": "", "seconds": 1.0, "worker": "w",
             "task": {**PARAMS, "stage": "ablation", "scene": "scenes/lab.toml", "fixations": 6, "seed": seed},
             "row": {"integrated_full_grid.claim_holds": holds}} for seed, holds in ((0, True), (1, False), (2, True))]
    folder = tmp_path / "sweep"
    folder.mkdir()
    table_frame(recs).to_csv(folder / "table.csv", index=False)
    path = tmp_path / "reproduce.toml"
    path.write_text(CONFIG_HEADER.format(nb=tmp_path / "nb.ipynb", table=folder / "table.csv") + '''
[[claims]]
statement = "The integrated system is superior to each of its components."
section = "Abstract"
notebook = "nb"
metric = "integrated_full_grid_claim_holds"
comparison = "=="
threshold = true
kind = "comparison"
sweep = { stage = "ablation", column = "integrated_full_grid.claim_holds" }
''')
    config = rp.load_config(path)
    gallery = {"lab": {"integrated_full_grid": {"seeds": 3, "claim_holds": 2, "coverage_holds": 3, "shared_holds": 2,
                                                "coverage_median": 0.8, "best_single_cue": "focus_only_fine",
                                                "best_single_cue_coverage_median": 0.52,
                                                "worse_on_shared_cells": "stereo_uniform 1/3"}}}
    results = tmp_path / "results"
    (results / "nb").mkdir(parents=True)
    (results / "nb" / "metrics.json").write_text(json.dumps({"integrated_full_grid_claim_holds": True,
                                                            "gallery": gallery}))
    text = rep.write_report(config, results).read_text()
    assert "| == true | yes | 2 of 3 |" in text
    section = text.split("## The abstract's claim on every scene")[1].split("## Set-up facts")[0]
    assert ("- **lab**: full-grid mode holds on 2 of 3 seeds (no worse on shared cells on 2; worse than "
            "stereo_uniform 1/3).") in section
