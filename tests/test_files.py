"""Writing results (vsrlib.common.files): atomic, deterministic, readable by everyone.

The same parameters must give the same bytes (the reproduction's determinism checks
compare ``metrics.json`` files byte for byte), an interrupted write must leave the old
file as it was, and what is written must read back as what was given.
"""

from __future__ import annotations

import json
import math
import os
import stat

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from vsrlib.common import files  # noqa: E402


def test_metrics_are_sorted_rounded_and_plain_json(tmp_path):
    metrics = {"b": np.float64(1 / 3), "a": {"z": np.int64(7), "y": [np.float32(0.5), np.bool_(True)]},
               "nan": float("nan"), "inf": np.inf, "array": np.arange(3), "text": "barrel", "flag": False}
    path = files.write_metrics(tmp_path, metrics)
    assert path == tmp_path / "metrics.json"
    text = path.read_text()
    data = json.loads(text)
    assert list(data) == sorted(data) and list(data["a"]) == ["y", "z"]
    assert data["b"] == 0.3333333333                     # ten significant digits
    assert data["a"] == {"y": [0.5, True], "z": 7} and isinstance(data["a"]["z"], int)
    assert data["nan"] is None and data["inf"] is None   # non-finite floats become null
    assert data["array"] == [0, 1, 2] and data["text"] == "barrel" and data["flag"] is False
    assert text.endswith("}\n") and files.read_metrics(tmp_path) == data


def test_the_same_metrics_give_the_same_bytes_whatever_their_order(tmp_path):
    one = {"x": 0.1 + 0.2, "y": {"b": 2, "a": 1}}
    other = {"y": {"a": 1, "b": 2}, "x": 0.30000000000000004}
    a = files.write_metrics(tmp_path / "a", one).read_bytes()
    b = files.write_metrics(tmp_path / "b", other).read_bytes()
    assert a == b
    # and a difference past the tenth digit is not a difference
    c = files.write_metrics(tmp_path / "c", {"x": 0.3 + 1e-13, "y": {"a": 1, "b": 2}}).read_bytes()
    assert c == a
    d = files.write_metrics(tmp_path / "d", {"x": 0.3 + 1e-6, "y": {"a": 1, "b": 2}}).read_bytes()
    assert d != a


def test_atomic_write_leaves_the_old_file_when_interrupted(tmp_path, monkeypatch):
    path = tmp_path / "out" / "value.txt"
    files.atomic_write_text(path, "old")
    assert path.read_text() == "old"

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(files.os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        files.atomic_write_text(path, "new")
    monkeypatch.undo()
    assert path.read_text() == "old"
    assert [p.name for p in path.parent.iterdir()] == ["value.txt"]   # no temporary file left behind


def test_written_files_are_readable_by_everyone_the_umask_allows(tmp_path):
    old = os.umask(0o022)
    try:
        path = files.atomic_write_bytes(tmp_path / "x.bin", b"\x00\x01")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert path.read_bytes() == b"\x00\x01"


def test_figures_are_png_and_reproducible(tmp_path):
    def figure():
        fig, ax = plt.subplots(figsize=(2, 1))
        ax.plot([0, 1], [0, 1])
        return fig

    first = files.save_figure(figure(), tmp_path, "line", dpi=50)
    data = first.read_bytes()
    assert first == tmp_path / "line.png" and data[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "again").mkdir()
    second = files.save_figure(figure(), tmp_path / "again", "line", dpi=50)
    assert second.read_bytes() == data                    # no time stamp or software tag in the file
    plt.close("all")


def test_arrays_and_json_read_back(tmp_path):
    path = files.save_array(tmp_path, "maps", depth=np.linspace(0, 1, 6).reshape(2, 3), ids=np.array([1, -1]))
    with np.load(path) as npz:
        np.testing.assert_array_equal(npz["depth"], np.linspace(0, 1, 6).reshape(2, 3))
        np.testing.assert_array_equal(npz["ids"], [1, -1])
    path = files.save_json(tmp_path, "rows", [{"b": math.pi, "a": np.float64(2.5)}, {"c": float("nan")}])
    assert json.loads(path.read_text()) == [{"a": 2.5, "b": 3.14159265359}, {"c": None}]   # twelve digits
    assert files.output_dir(tmp_path / "a" / "b").is_dir()
