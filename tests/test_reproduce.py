"""The reproduction runner (vsrlib.study.reproduce): config, order, parameters, failures, report.

Most runner behaviour is tested on tiny notebooks written into a temporary folder
with a temporary config; the failure and determinism checks use the real notebook 01
in quick mode.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import nbformat
import pytest
from papermill.cli import _resolve_type

from vsrlib.study import report as rep
from vsrlib.study import reproduce as rp
from vsrlib.__main__ import main

NB01 = "01_imaging_system"


# ------------------------------------------------------------------------- helpers
def write_notebook(path: Path, parameters: str, body: str) -> Path:
    nb = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell(parameters)
    cell.metadata["tags"] = ["parameters"]
    nb.cells = [cell, nbformat.v4.new_code_cell(body)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, str(path))
    return path


PRODUCER = 'OUT_DIR = "out"\nVALUE = 1\n'
PRODUCER_BODY = '''
import json, pathlib
pathlib.Path(OUT_DIR, "value.json").write_text(json.dumps({"value": VALUE}))
pathlib.Path(OUT_DIR, "metrics.json").write_text(json.dumps({"value": VALUE, "ok": VALUE > 0}))
'''
CONSUMER = 'OUT_DIR = "out"\nVALUE_FILE = "missing.json"\n'
CONSUMER_BODY = '''
import json, pathlib
v = json.loads(pathlib.Path(VALUE_FILE).read_text())["value"]
pathlib.Path(OUT_DIR, "metrics.json").write_text(json.dumps({"doubled": 2 * v}))
'''


def tiny_config(tmp: Path, *, consumer_first: bool = True, with_missing: bool = True, extra: str = "") -> Path:
    """A config whose consumer is listed before its producer (so order must come from inputs)."""
    write_notebook(tmp / "producer.ipynb", PRODUCER, PRODUCER_BODY)
    write_notebook(tmp / "consumer.ipynb", CONSUMER, CONSUMER_BODY)
    consumer = f'''
[notebooks.consumer]
path = "{tmp / 'consumer.ipynb'}"
inputs = {{ VALUE_FILE = "producer/value.json" }}
outputs = ["metrics.json"]
'''
    producer = f'''
[notebooks.producer]
path = "{tmp / 'producer.ipynb'}"
parameters = {{ VALUE = 21 }}
quick_parameters = {{ VALUE = 2 }}
outputs = ["metrics.json", "value.json"]
'''
    missing = f'''
[notebooks.later]
path = "{tmp / 'not_written_yet.ipynb'}"
inputs = {{ X = "producer/value.json" }}
'''
    text = (consumer + producer) if consumer_first else (producer + consumer)
    if with_missing:
        text += missing
    text += extra
    text += '''
[[claims]]
statement = "The value doubles."
section = "0"
notebook = "consumer"
metric = "doubled"
comparison = "=="
threshold = 42
measured_over = "the consumer's doubling"
'''
    path = tmp / "reproduce.toml"
    path.write_text(text)
    return path


# ------------------------------------------------------------ small pure functions
@pytest.mark.parametrize("text", ["True", "False", "None", "3", "-7", "0.25", "1e-3", "oops", "3.1.2", ""])
def test_parse_value_matches_papermill(text):
    assert rp.parse_value(text) == _resolve_type(text)
    assert type(rp.parse_value(text)) is type(_resolve_type(text))


def test_config_order_follows_inputs_not_file_order(tmp_path):
    config = rp.load_config(tiny_config(tmp_path, consumer_first=True))
    assert list(config.notebooks) == ["consumer", "producer", "later"]
    assert rp.run_order(config) == ["producer", "consumer", "later"]
    assert rp.run_order(config, ["consumer"]) == ["consumer"]


@pytest.mark.parametrize("snippet, message", [
    ('[notebooks.a]\npath = "a.ipynb"\ncolour = 1\n', r"\[notebooks.a\]: unknown key\(s\) \['colour'\]"),
    ('[notebooks.a]\npath = "a.ipynb"\ninputs = { X = "b/x.json" }\n', r"no notebook named 'b'"),
    ('[notebooks.a]\npath = "a.ipynb"\noutputs = ["x.json"]\ninputs = { Y = "b/y.json" }\n'
     '[notebooks.b]\npath = "b.ipynb"\noutputs = ["y.json"]\ninputs = { X = "a/x.json" }\n', r"cycle: a -> b -> a"),
    ('[notebooks.a]\npath = "a.ipynb"\noutputs = ["x.json"]\n'
     '[notebooks.b]\npath = "b.ipynb"\ninputs = { X = "a/y.json" }\n', r"'a/y.json' is not among the outputs of a"),
    ('[notebooks.a]\npath = "a.ipynb"\nparameters = { OUT_DIR = "x" }\n', r"runner sets itself"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metric = "m"\ncomparison = "~"\nthreshold = 1\n', r"comparison = '~': expected one of"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metric = "err"\ncomparison = "<="\nthreshold = 0.1\nkind = "accuracy"\n',
     r"an accuracy claim \('err'\) needs coverage_metric and coverage_min"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metric = "err"\ncomparison = "<="\nthreshold = 0.1\nkind = "precise"\n', r"kind = 'precise': expected one of"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metric = "err"\ncomparison = "<="\nthreshold = 0.1\ncoverage_metric = "kept"\n',
     r"coverage_metric and coverage_min go together"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[claims]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metric = "err"\ncomparison = "<="\nthreshold = 0.1\nquick = { floor = 1 }\n', r"quick = \{'floor': 1\}"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[facts]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metrics = []\nset_by = "x"\n', r"facts\[0\]: metrics = \[\]: expected a non-empty list"),
    ('[notebooks.a]\npath = "a.ipynb"\n[[facts]]\nstatement = "s"\nsection = "1"\nnotebook = "a"\n'
     'metrics = ["m"]\nset_by = "x"\nthreshold = 1\n', r"comparison and threshold go together"),
])
def test_bad_config_is_refused_with_a_precise_message(tmp_path, snippet, message):
    path = tmp_path / "bad.toml"
    path.write_text(snippet)
    with pytest.raises(rp.ReproduceError, match=message):
        rp.load_config(path)


def test_evaluate_claim():
    claim = rp.Claim("s", "1", "nb", "a.b", "<=", 0.1)
    assert rep.evaluate_claim(claim, {"a": {"b": 0.05}}) == (0.05, True)
    assert rep.evaluate_claim(claim, {"a": {"b": 0.5}}) == (0.5, False)
    assert rep.evaluate_claim(claim, {"a": {}}) == (None, None)
    assert rep.evaluate_claim(claim, None) == (None, None)
    assert rep.evaluate_claim(rp.Claim("s", "1", "nb", "x", "==", True), {"x": True}) == (True, True)


def test_an_accuracy_claim_fails_when_it_keeps_too_little():
    """The error alone would pass; keeping less than the floor fails the claim, whatever the error."""
    claim = rp.Claim("s", "1", "nb", "err", "<=", 0.01, kind="accuracy", coverage_metric="kept",
                     coverage_min=0.2, quick={"coverage_min": 0.1})
    assert rep.evaluate_claim(claim, {"err": 0.005, "kept": 0.25}) == (0.005, True)
    assert rep.evaluate_claim(claim, {"err": 0.001, "kept": 0.15}) == (0.001, False)     # better error, too little
    assert rep.evaluate_claim(claim, {"err": 0.02, "kept": 0.9}) == (0.02, False)
    assert rep.evaluate_claim(claim, {"err": 0.005}) == (0.005, None)                    # coverage not measured
    # a quick run (fewer fixations) is held to its own floor, and says so
    assert rep.evaluate_claim(claim, {"err": 0.005, "kept": 0.15, "quick": True}) == (0.005, True)
    assert rep.claim_criterion(claim, {"quick": True}) == (0.01, 0.1, True)
    assert rep.claim_criterion(claim, {"quick": False}) == (0.01, 0.2, False)


def test_report_separates_facts_from_measured_claims_and_shows_coverage(tmp_path):
    extra = '''
[[claims]]
statement = "The value is accurate."
section = "2"
notebook = "producer"
metric = "value"
comparison = "<="
threshold = 30
kind = "accuracy"
measured_over = "what was kept"
coverage_metric = "kept"
coverage_min = 0.5
quick = { coverage_min = 0.2 }

[[facts]]
statement = "The producer was built to say ok."
section = "0"
notebook = "producer"
metrics = ["ok", "value"]
set_by = "the producer notebook"
comparison = "=="
threshold = true
'''
    config = rp.load_config(tiny_config(tmp_path, with_missing=False, extra=extra))
    results = tmp_path / "results"
    (results / "producer").mkdir(parents=True)
    (results / "producer" / "metrics.json").write_text(json.dumps({"value": 21, "ok": True, "kept": 0.3}))
    report = rep.write_report(config, results).read_text()
    claims, facts = report.split("## Set-up facts (1; not claims)")
    assert "## Measured claims (2: 0 hold, 1 do not, 1 not decided)" in claims
    assert ("| 2 | The value is accurate. | accuracy | `value` = 21 | what was kept; `kept` = 0.3 | "
            "<= 30, coverage >= 0.5 | **no** |") in claims
    assert "The producer was built to say ok." not in claims
    assert ("| 0 | The producer was built to say ok. | `ok` = true, `value` = 21 (== true: as described) | "
            "the producer notebook |") in facts.split("## Notebooks")[0]
    (results / "producer" / "metrics.json").write_text(json.dumps({"value": 21, "ok": False, "kept": 0.3,
                                                                   "quick": True}))
    report = rep.write_report(config, results).read_text()
    assert "<= 30, coverage >= 0.2 (quick run) | yes |" in report
    assert "(== true: **not as described**)" in report


# ---------------------------------------------------------------- running notebooks
def test_run_in_dependency_order_writes_results_and_report(tmp_path, capsys):
    config = tiny_config(tmp_path)
    results = tmp_path / "results"
    assert main(["reproduce", "--config", str(config), "--results", str(results)]) == 0
    out = capsys.readouterr().out
    assert out.index("producer ...") < out.index("consumer ...")
    assert "[skip] later" in out and "does not exist yet" in out
    assert json.loads((results / "consumer" / "metrics.json").read_text()) == {"doubled": 42}
    assert (results / "producer" / "producer.ipynb").is_file()
    assert not list(results.glob(".tmp-*"))
    report = (results / "README.md").read_text()
    assert "| 0 | The value doubles. | estimate | `doubled` = 42 | the consumer's doubling | == 42 | yes |" in report
    assert "## Measured claims (1: 1 hold, 0 do not, 0 not decided)" in report
    assert "Not available yet: `not_written_yet.ipynb` does not exist." in report
    # --quick adds quick_parameters, -p overrides them, and the executed copy records them
    assert main(["reproduce", "--config", str(config), "--results", str(results), "--quick",
                 "--only", "producer", "-p", "VALUE", "5"]) == 0
    assert json.loads((results / "producer" / "metrics.json").read_text())["value"] == 5
    assert "`VALUE = 5`" in (results / "README.md").read_text()
    assert "`doubled` = 42" in (results / "README.md").read_text()   # consumer's results kept
    assert json.loads((results / "producer" / "parameters.json").read_text()) == {"VALUE": 5}


def test_the_report_reads_what_is_committed_not_the_executed_notebook(tmp_path):
    """On a fresh checkout the executed notebooks are missing (not committed): the report is the same."""
    config = tiny_config(tmp_path, with_missing=False)
    results = tmp_path / "results"
    rp.reproduce(config, results=results)
    report = (results / "README.md").read_text()
    assert "Executed notebook: `producer/producer.ipynb`" in report and "`VALUE = 21`" in report
    assert "OUT_DIR" not in report
    for executed in results.glob("*/*.ipynb"):
        executed.unlink()
    assert rep.write_report(rp.load_config(config), results).read_text() == report


def test_executed_notebook_carries_no_run_metadata(tmp_path):
    """Two runs with the same parameters give the same executed notebook, byte for byte."""
    config = tiny_config(tmp_path, with_missing=False)
    results = tmp_path / "results"
    rp.reproduce(config, results=results, only=["producer"])
    executed = results / "producer" / "producer.ipynb"
    first = executed.read_bytes()
    rp.reproduce(config, results=results, only=["producer"])
    assert executed.read_bytes() == first
    nb = json.loads(first)
    papermill_meta = nb["metadata"]["papermill"]
    assert not rp.RUN_METADATA & set(papermill_meta)
    assert papermill_meta["parameters"]["VALUE"] == 21           # what the report reads is kept
    for cell in nb["cells"]:
        assert "execution" not in cell["metadata"]
        assert not {"start_time", "end_time", "duration"} & set(cell["metadata"].get("papermill", {}))
        assert cell["metadata"].get("papermill", {}).get("status", "completed") == "completed"
    # and it is still a notebook Jupyter reads
    nbformat.validate(nbformat.reads(first.decode(), as_version=4))


def test_parallel_jobs_respect_inputs(tmp_path, capsys):
    """With two jobs a notebook still starts only after the notebook it reads from is done."""
    config = tiny_config(tmp_path)
    results = tmp_path / "results"
    assert main(["reproduce", "--config", str(config), "--results", str(results), "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert out.index("producer done") < out.index("consumer ...")
    assert json.loads((results / "consumer" / "metrics.json").read_text()) == {"doubled": 42}
    assert not list(results.glob(".tmp-*"))
    with pytest.raises(rp.ReproduceError, match="jobs must be a positive integer"):
        rp.reproduce(config, results=results, jobs=0)


def test_only_with_missing_inputs_names_them(tmp_path, capsys):
    config = tiny_config(tmp_path)
    results = tmp_path / "results"
    assert main(["reproduce", "--config", str(config), "--results", str(results), "--only", "consumer"]) == 2
    err = capsys.readouterr().err
    assert "notebook consumer needs input file(s) that are missing" in err
    assert str(results / "producer" / "value.json") in err and "run notebook producer first" in err
    assert not (results / "consumer").exists()
    with pytest.raises(rp.ReproduceError, match=r"--only: notebook file\(s\) missing: later"):
        rp.reproduce(config, results=results, only=["later"])
    with pytest.raises(rp.ReproduceError, match=r"--only: no notebook named 'nope'.*notebooks: consumer, producer"):
        rp.reproduce(config, results=results, only=["nope"])


def test_unknown_parameter_lists_the_allowed_ones(tmp_path, capsys):
    config = tiny_config(tmp_path)
    results = tmp_path / "results"
    assert main(["reproduce", "--config", str(config), "--results", str(results), "-p", "VALEU", "3"]) == 2
    err = capsys.readouterr().err
    assert "-p VALEU: unknown parameter" in err and "take: VALUE, VALUE_FILE" in err
    with pytest.raises(rp.ReproduceError, match=r"-p OUT_DIR: OUT_DIR is set by the runner"):
        rp.reproduce(config, results=results, overrides={"OUT_DIR": "x"})
    assert not results.exists() or not any(results.iterdir())   # nothing ran


def test_missing_declared_output_fails_and_keeps_old_results(tmp_path):
    extra = f'''
[notebooks.liar]
path = "{write_notebook(tmp_path / 'liar.ipynb', 'OUT_DIR = "out"', 'x = 1')}"
outputs = ["promised.json"]
'''
    config = tiny_config(tmp_path, with_missing=False, extra=extra)
    results = tmp_path / "results"
    (results / "liar").mkdir(parents=True)
    (results / "liar" / "promised.json").write_text("old")
    with pytest.raises(rp.NotebookFailed, match=r"liar ran but did not write its declared outputs \['promised.json'\]"):
        rp.reproduce(config, results=results, only=["liar"])
    assert (results / "liar" / "promised.json").read_text() == "old"


# ------------------------------------------------------------------ the real notebook
def _snapshot(folder: Path) -> dict:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def nb01_results(tmp_path_factory):
    results = tmp_path_factory.mktemp("results_a")
    assert main(["reproduce", "--quick", "--only", NB01, "--results", str(results)]) == 0
    return results


@pytest.mark.notebooks
def test_bad_parameter_fails_clearly_and_leaves_earlier_results(nb01_results, tmp_path, capsys):
    results = tmp_path / "results"
    shutil.copytree(nb01_results, results)
    before = _snapshot(results / NB01)
    status = main(["reproduce", "--quick", "--only", NB01, "--results", str(results), "-p", "SEED", "oops"])
    err = capsys.readouterr().err
    assert status == 1
    assert f"notebook {NB01} failed" in err
    assert "in cell 2 (`import matplotlib`), line" in err and "check_parameters(" in err
    assert "TypeError: notebook parameter SEED must be int, got str 'oops'" in err
    assert _snapshot(results / NB01) == before
    # the partial run is kept aside for inspection, and cleaned by the next run
    assert (results / f".tmp-{NB01}" / f"{NB01}.ipynb").is_file()


@pytest.mark.notebooks
def test_running_twice_gives_identical_metrics(nb01_results, tmp_path):
    results = tmp_path / "results_b"
    assert main(["reproduce", "--quick", "--only", NB01, "--results", str(results)]) == 0
    first = (nb01_results / NB01 / "metrics.json").read_bytes()
    assert (results / NB01 / "metrics.json").read_bytes() == first
    assert json.loads(first)["left_centre_hidden_from_right"] is True
