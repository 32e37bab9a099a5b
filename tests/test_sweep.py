"""The sweep engine (vsrlib.study.sweep): configuration, resume, a killed worker, serial == parallel, failures.

Quick mode: focus-search tasks with ``quick = true`` (about 3 s each) on small LocalClusters.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from vsrlib.study.sweep import pending_tasks, run_sweep
from vsrlib.study.sweep_config import STAGE_PARAMETERS, SweepConfigError, load_sweep_config
from vsrlib.study.sweep_store import SweepStore

REPO = Path(__file__).resolve().parents[1]
CALIBRATION = REPO / "results" / "02_focus_search" / "focus_calibration.json"


def _config(tmp_path: Path, body: str, *, name: str = "t") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'[sweep]\nname = "{name}"\nout_dir = "{tmp_path / "out" / name}"\n'
                    f'calibration = "{CALIBRATION}"\n\n{body}', encoding="utf-8")
    return path


FOCUS4 = '[[grid]]\nstage = "focus"\nseed = { first = 0, count = 4 }\nquick = true\n'


@pytest.fixture(scope="module")
def serial_reference(tmp_path_factory):
    """The four quick focus tasks run serially: the reference table (bytes)."""
    tmp = tmp_path_factory.mktemp("serial")
    config = load_sweep_config(_config(tmp, FOCUS4))
    summary = run_sweep(config, serial=True, progress=False, log=lambda _: None)
    assert summary.ran == 4 and not summary.failed
    return summary.tables["table"].read_bytes()


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("dask.distributed")
    import logging
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR) as c, distributed.Client(c) as client:
        yield client


# ------------------------------------------------------------------- configuration
def test_grid_expands_to_the_product_with_stage_defaults(tmp_path):
    config = load_sweep_config(_config(tmp_path, '[[grid]]\nstage = "reconstruct"\nscene = "%s"\n'
                                                 'seed = [0, 1, 2]\nmode = ["paper", "full_grid"]\n'
                                                 % (REPO / "scenes" / "lab.toml")))
    assert len(config.tasks) == 6
    assert {t["mode"] for t in config.tasks} == {"paper", "full_grid"}
    assert all(t["fixations"] == 6 and t["noise_sigma"] == 1.0 for t in config.tasks)
    assert len(set(config.task_ids)) == 6
    assert "calibration_text" in config.payloads[config.task_ids[0]]


@pytest.mark.parametrize("body, match", [
    ('[[grid]]\nstage = "focuss"\n', r"stage must be one of .*'focus'"),
    ('[[grid]]\nstage = "focus"\nmode = "paper"\n', r"stage 'focus' takes .* not \['mode'\]"),
    ('[[grid]]\nstage = "focus"\nseed = -1\n', r"seed must be an integer >= 0, got -1"),
    ('[[grid]]\nstage = "focus"\nseed = { first = 0 }\n', r"exactly 'first' and 'count'"),
    ('[[grid]]\nstage = "focus"\nnoise_sigma = "loud"\n', r"noise_sigma must be a number of grey levels"),
    ('[[grid]]\nstage = "reconstruct"\nscene = "no/such/scene.toml"\n', r"cannot read the scene file 'no/such"),
    ('[[grid]]\nstage = "reconstruct"\nmode = "stereo"\n', r"mode must be one of \['paper', 'full_grid'\]"),
    ('[[grid]]\nstage = "reconstruct"\nstereo = "crossed"\n',
     r"stereo must be one of \['reset', 'verged', 'verged_near'\]"),
    ('[[grid]]\nstage = "focus"\nstereo = "verged"\n', r"stage 'focus' takes .* not \['stereo'\]"),
    ('[[grid]]\nstage = "reconstruct"\ntargets = "texture"\n', r"targets must be one of \['geometry', 'image'\]"),
    ('[[grid]]\nstage = "reconstruct"\nestimation = 1\n', r"estimation must be one of \['two_step', 'joint'\]"),
    ('[[grid]]\nstage = "reconstruct"\nfusion = "mean"\n', r"fusion must be one of \['confidence', 'inverse_variance'\]"),
    ('[[grid]]\nstage = "reconstruct"\ncontinuation = "spline"\n', r"continuation must be one of \['none', 'planes'\]"),
    ('[[grid]]\nstage = "reconstruct"\nvisibility = "left"\n', r"visibility must be one of \['none', 'home'\]"),
    ('[[grid]]\nstage = "ablation"\nvisibility = "home"\n', r"stage 'ablation' takes .* not \['visibility'\]"),
    ('[[grid]\nstage = "focus"\n', r"not valid TOML"),
    ('', r"needs at least one \[\[grid\]\] block"),
])
def test_a_bad_configuration_names_the_file_and_the_key(tmp_path, body, match):
    with pytest.raises(SweepConfigError, match=match):
        load_sweep_config(_config(tmp_path, body))


def test_a_changed_scene_file_makes_new_tasks(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text((REPO / "scenes" / "lab.toml").read_text())
    path = _config(tmp_path, f'[[grid]]\nstage = "fixation"\nscene = "{scene}"\n')
    before = load_sweep_config(path).task_ids
    scene.write_text(scene.read_text() + "\n# edited\n")
    assert load_sweep_config(path).task_ids != before


def test_a_later_parameter_at_its_default_keeps_the_old_task_ids(tmp_path):
    """``stereo`` came after the gallery sweep had run: at its default ('reset') a task keeps the id it had."""
    from vsrlib.study.sweep_config import complete_task, task_id
    block = '[[grid]]\nstage = "reconstruct"\nscene = "%s"\n' % (REPO / "scenes" / "lab.toml")
    plain = load_sweep_config(_config(tmp_path, block))
    both = load_sweep_config(_config(tmp_path, block + 'stereo = ["reset", "verged"]\n', name="u"))
    assert both.task_ids[0] == plain.task_ids[0] and both.task_ids[1] != plain.task_ids[0]
    old_task = {k: v for k, v in plain.tasks[0].items() if k != "stereo"}        # a row written before
    assert task_id(old_task, plain.payloads[plain.task_ids[0]]) == plain.task_ids[0]
    assert complete_task(old_task)["stereo"] == "reset"
    assert complete_task({"stage": "focus", "seed": 0})["stereo"] is None
    # so do the later variants, and each one off its default is a new task; the summaries' paper values
    # are the sweep's defaults
    from vsrlib.evaluate.sweep_summary import PAPER_FIXATIONS, VARIANT_DEFAULTS
    from vsrlib.study.sweep_config import LATER_PARAMETERS
    assert VARIANT_DEFAULTS == {name: STAGE_PARAMETERS["reconstruct"][name] for name in LATER_PARAMETERS
                                if name in STAGE_PARAMETERS["reconstruct"]}
    assert PAPER_FIXATIONS == STAGE_PARAMETERS["reconstruct"]["fixations"]
    # the ablation's scan: the old ablation rows ran on the paper-mode scan and keep their ids
    ablation = '[[grid]]\nstage = "ablation"\nscene = "%s"\n' % (REPO / "scenes" / "lab.toml")
    old_ablation = load_sweep_config(_config(tmp_path, ablation, name="a0"))
    scans = load_sweep_config(_config(tmp_path, ablation + 'scan = ["full", "paper"]\n', name="a1"))
    assert scans.task_ids[1] == old_ablation.task_ids[0] and scans.task_ids[0] not in old_ablation.task_ids
    assert complete_task({k: v for k, v in old_ablation.tasks[0].items() if k != "scan"})["scan"] == "paper"
    from vsrlib.observer.ablation import SCANS
    from vsrlib.study.sweep_config import SCANS as SWEEP_SCANS
    assert SWEEP_SCANS == SCANS
    from vsrlib.evaluate.budget import AFTER_FAILURE_LOOPS
    from vsrlib.study.sweep_config import AFTER_FAILURE
    assert AFTER_FAILURE_LOOPS == AFTER_FAILURE
    with pytest.raises(SweepConfigError, match="scan must be one of"):
        load_sweep_config(_config(tmp_path, ablation + 'scan = "wide"\n', name="a2"))
    with pytest.raises(SweepConfigError, match="takes .* not \\['scan'\\]"):
        load_sweep_config(_config(tmp_path, block + 'scan = "full"\n', name="a3"))
    for name, value in (("targets", "image"), ("estimation", "joint"), ("fusion", "inverse_variance"),
                        ("continuation", "planes"), ("after_failure", "retry"),
                        ("after_failure", "retry_registration")):
        paper = STAGE_PARAMETERS["reconstruct"][name]
        two = load_sweep_config(_config(tmp_path, block + f'{name} = ["{value}", "{paper}"]\n', name=f"v{name}"))
        assert two.task_ids[1] == plain.task_ids[0] and two.task_ids[0] not in plain.task_ids
        assert complete_task(old_task)[name] == paper


# --------------------------------------------------------------------- the engine
def test_parallel_rows_equal_serial_rows(tmp_path, serial_reference, cluster):
    config = load_sweep_config(_config(tmp_path, FOCUS4))
    summary = run_sweep(config, client=cluster, progress=False, log=lambda _: None)
    assert summary.ran == 4 and not summary.failed
    assert summary.tables["table"].read_bytes() == serial_reference
    workers = {json.loads(line)["worker"] for line in SweepStore(config.out_dir).path.read_text().splitlines()}
    assert len(workers) == 2, "both workers should have taken tasks"


def test_an_existing_cluster_is_used_by_its_address(tmp_path, serial_reference, cluster):
    """``--scheduler ADDRESS``: the sweep connects to a running scheduler and leaves it running."""
    config = load_sweep_config(_config(tmp_path, FOCUS4))
    summary = run_sweep(config, scheduler=cluster.scheduler.address, progress=False, log=lambda _: None)
    assert summary.ran == 4 and summary.tables["table"].read_bytes() == serial_reference
    assert len(cluster.scheduler_info()["workers"]) == 2, "the cluster must still be there"


def test_a_killed_worker_is_survived_with_the_same_table(tmp_path, serial_reference, cluster):
    config = load_sweep_config(_config(tmp_path, FOCUS4))
    killed = []

    def kill_a_busy_worker(record):
        if killed:
            return
        busy = [w for w, keys in cluster.processing().items() if keys]
        pids = cluster.run(os.getpid, workers=busy[:1])
        for pid in pids.values():
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    summary = run_sweep(config, client=cluster, progress=False, log=lambda _: None, on_record=kill_a_busy_worker)
    assert killed, "a worker must have been processing a task when the first one finished"
    with pytest.raises(ProcessLookupError):
        os.kill(killed[0], 0)
    assert summary.ran == 4 and not summary.failed
    assert summary.tables["table"].read_bytes() == serial_reference


def test_an_interrupted_sweep_resumes_without_rerunning_finished_tasks(tmp_path, serial_reference):
    path = _config(tmp_path, FOCUS4)
    config = load_sweep_config(path)
    store = SweepStore(config.out_dir)
    proc = subprocess.Popen([sys.executable, "-m", "vsrlib", "sweep", str(path), "--serial", "--no-progress"],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600         # generous: a loaded machine runs the quick tasks slowly
    while time.monotonic() < deadline and len(store.load()) < 2:
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    finished = store.load()
    assert 2 <= len(finished) < 4, "the kill should land half-way"
    with open(store.path, "a") as fh:          # a line torn by the kill
        fh.write('{"task_id": "abc", "sta')
    assert len(pending_tasks(config, store)) == 4 - len(finished)
    summary = run_sweep(config, serial=True, progress=False, log=lambda _: None)
    assert summary.skipped == len(finished) and summary.ran == 4 - len(finished)
    after = store.load()
    assert all(after[t]["seconds"] == r["seconds"] for t, r in finished.items()), "finished tasks were rerun"
    assert summary.tables["table"].read_bytes() == serial_reference


def test_a_failing_task_is_reported_with_its_parameters_and_the_rest_go_on(tmp_path, capfd):
    bad = tmp_path / "bad_scene.toml"
    bad.write_text('[scene]\nname = "bad"\n\n[[objects]]\nname = "x"\ntype = "sphere"\n')
    path = _config(tmp_path, f'[[grid]]\nstage = "fixation"\nscene = "{bad}"\nseed = 3\n\n'
                             '[[grid]]\nstage = "focus"\nseed = 0\nquick = true\n')
    status = subprocess.run([sys.executable, "-m", "vsrlib", "sweep", str(path), "--serial", "--no-progress"],
                            cwd=REPO, capture_output=True, text=True)
    assert status.returncode == 1
    assert "FAILED task" in status.stderr and "'seed': 3" in status.stderr and "bad_scene.toml" in status.stderr
    assert "SceneError" in status.stderr and "Traceback" in status.stderr
    out = tmp_path / "out" / "t"
    failures = pd.read_csv(out / "failures.csv")
    assert failures["stage"].tolist() == ["fixation"] and failures["seed"].tolist() == [3]
    assert "sphere" in failures["error"].iloc[0]
    table = pd.read_csv(out / "table.csv")
    assert table["stage"].tolist() == ["focus"]
    assert table["found_fraction_105mm_held_out"].iloc[0] > 0.5
