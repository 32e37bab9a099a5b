"""Where a sweep keeps its finished tasks, and the tables made from them.

The store is ``<out_dir>/rows.jsonl``: one JSON record per finished task (see
:func:`vsrlib.study.sweep_stages.run_task`), appended and flushed to disk as the task
completes, so a sweep killed half-way loses nothing already finished; a line torn by the
kill is ignored when the store is read. From the store, :func:`write_tables` writes (each
atomically):

* ``table.csv``: one row per finished task of the configuration, in its order; the
  task's id and parameters, then its figures (the ``metrics.json`` names, nested names
  joined by dots; a figure named like a parameter gets the suffix ``_run``). No timing is in it: the same tasks give the same bytes.
* ``failures.csv``: the tasks that failed, with their parameters and traceback.
* ``timings.csv``: seconds and worker of every finished task (not figures).
* ``rows.jsonl`` again, sorted by the configuration's order, keeping only its tasks.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pandas as pd

from vsrlib.common.files import atomic_write_text
from vsrlib.study.sweep_config import PARAMETER_COLUMNS, complete_task

__all__ = ["SweepStore", "table_frame", "write_tables"]


class SweepStore:
    """The append-only record of a sweep's finished tasks (``<out_dir>/rows.jsonl``)."""

    def __init__(self, out_dir):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / "rows.jsonl"
        self.torn = 0

    def load(self) -> dict:
        """task id -> its latest record; a torn or unreadable line is skipped (counted in ``torn``)."""
        self.torn = 0
        records = {}
        if not self.path.is_file():
            return records
        for line in self.path.read_text(encoding="utf-8").splitlines():
            try:
                record = json.loads(line)
                records[record["task_id"]] = record
            except (json.JSONDecodeError, KeyError, TypeError):
                self.torn += 1
        return records

    def append(self, record: dict) -> None:
        """Add one finished task's record and flush it to disk before returning."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        line = json.dumps(record, sort_keys=True, allow_nan=True) + "\n"
        with open(self.path, "a+b") as fh:
            fh.seek(0, os.SEEK_END)
            if fh.tell():
                fh.seek(-1, os.SEEK_END)
                if fh.read(1) != b"\n":     # a line torn by a kill: start on a fresh line
                    line = "\n" + line
            fh.write(line.encode("utf-8"))
            fh.flush()
            os.fsync(fh.fileno())


def _figure_name(name: str) -> str:
    """A figure named like a parameter (the reconstruct stage's ``fixations`` and ``mode``: what the
    run did) is written as ``<name>_run``, so the parameter (what the task asked for) is kept."""
    return f"{name}_run" if name in PARAMETER_COLUMNS or name == "task_id" else name


def table_frame(records: list) -> pd.DataFrame:
    """The tidy table of ok records: ``task_id``, the parameters, then the figures (sorted names).

    A figure with a parameter's name gets the suffix ``_run`` (``fixations_run``: the
    fixations the run made; the ``fixations`` column is the number asked for).
    """
    rows = [{"task_id": r["task_id"], **{k: complete_task(r["task"]).get(k) for k in PARAMETER_COLUMNS},
             **{_figure_name(k): v for k, v in r["row"].items()}} for r in records if r["status"] == "ok"]
    figures = sorted({_figure_name(k) for r in records if r["status"] == "ok" for k in r["row"]})
    return _typed(pd.DataFrame(rows, columns=["task_id", *PARAMETER_COLUMNS, *figures]))


def _typed(frame: pd.DataFrame) -> pd.DataFrame:
    """Integer parameters stay integers beside the stages that do not take them (empty cells)."""
    return frame.astype({"fixations": "Int64", "seed": "Int64"})


def _failures_frame(records: list) -> pd.DataFrame:
    rows = [{"task_id": r["task_id"], **{k: complete_task(r["task"]).get(k) for k in PARAMETER_COLUMNS}, "error": r["error"]}
            for r in records if r["status"] != "ok"]
    return _typed(pd.DataFrame(rows, columns=["task_id", *PARAMETER_COLUMNS, "error"]))


def _timings_frame(records: list) -> pd.DataFrame:
    rows = [{"task_id": r["task_id"], **{k: complete_task(r["task"]).get(k) for k in PARAMETER_COLUMNS},
             "status": r["status"], "seconds": r["seconds"], "worker": r["worker"]} for r in records]
    return _typed(pd.DataFrame(rows, columns=["task_id", *PARAMETER_COLUMNS, "status", "seconds", "worker"]))


def write_tables(store: SweepStore, task_ids: list) -> dict:
    """Write the tables of the tasks in ``task_ids`` (in that order) from the store.

    Records of tasks not in ``task_ids`` (an older configuration's) are dropped from the
    rewritten store. Returns ``{"table": path, "failures": path, "timings": path,
    "rows": n ok, "failed": n failed, "missing": n not finished, "dropped": n}``.
    """
    records = store.load()
    ordered = [records[t] for t in task_ids if t in records]
    out = store.out_dir
    paths = {"table": out / "table.csv", "failures": out / "failures.csv", "timings": out / "timings.csv"}
    atomic_write_text(paths["table"], table_frame(ordered).to_csv(index=False, lineterminator="\n"))
    atomic_write_text(paths["failures"], _failures_frame(ordered).to_csv(index=False, lineterminator="\n"))
    atomic_write_text(paths["timings"], _timings_frame(ordered).to_csv(index=False, lineterminator="\n"))
    atomic_write_text(store.path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in ordered))
    failed = sum(r["status"] != "ok" for r in ordered)
    return {**paths, "rows": len(ordered) - failed, "failed": failed, "missing": len(task_ids) - len(ordered),
            "dropped": len(records) - len(ordered)}
