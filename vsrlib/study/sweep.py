"""The ``sweep`` command: a grid of tasks on dask.distributed, one tidy row per task.

``python -m vsrlib sweep CONFIG`` (``make sweep``) reads a sweep file
(:mod:`vsrlib.study.sweep_config`), skips the tasks its store already holds, runs the
rest and writes the tables (:mod:`vsrlib.study.sweep_store`) into ``results/sweep/<name>/``.

* **Engine.** dask.distributed: a ``LocalCluster`` of one single-threaded worker process
  per core by default (``--workers``), or an existing cluster (``--scheduler ADDRESS``),
  used as it is. Scene and calibration files travel with each task as text, so workers
  need vsrlib only. ``--serial`` runs the tasks in this process, one after the other
  (the reference the parallel rows are compared with).
* **Resumable.** Each finished task is appended to the store as it completes; rerunning
  skips it. A sweep killed half-way keeps every task that finished.
* **Workers that die.** The scheduler runs a dead worker's task again elsewhere
  (dask's ``distributed.scheduler.allowed-failures``); the row is the same, since a row
  depends on the task alone.
* **Failures.** A task that raises is reported at once with its parameters and
  traceback, stored as failed, and the others go on; a rerun tries it again.
* **Progress.** A tqdm bar: tasks done / total and the time left.
* **Which code.** A task's identity is its parameters and the files it reads, not the code:
  after changing what the observer computes, rerun with ``--fresh`` (or give the sweep a new
  name). Each stored record carries ``code``, a hash of the vsrlib modules that computed it.

Exit status: 0 when every task has its row, 1 when a task failed, 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
import traceback
from dataclasses import dataclass, field

from vsrlib.study.sweep_config import SweepConfig, SweepConfigError, load_sweep_config
from vsrlib.study.sweep_stages import run_task
from vsrlib.study.sweep_store import SweepStore, write_tables

__all__ = ["SweepSummary", "pending_tasks", "run_sweep", "add_subparser", "main"]


@dataclass
class SweepSummary:
    """What a sweep run did: task counts, the failures and the tables written."""

    total: int
    skipped: int
    ran: int = 0
    failed: list = field(default_factory=list)
    seconds: float = 0.0
    tables: dict = field(default_factory=dict)
    interrupted: bool = False

    def describe(self) -> str:
        """One line for the console."""
        t = self.tables
        return (f"{self.total} tasks: {self.skipped} finished before, {self.ran} run now ({len(self.failed)} failed) "
                f"in {self.seconds:.0f} s; table: {t.get('rows', 0)} rows -> {t.get('table', '')}"
                + (f"; {t['missing']} not finished" if t.get("missing") else "")
                + ("; INTERRUPTED: rerun the same command to resume" if self.interrupted else ""))


def pending_tasks(config: SweepConfig, store: SweepStore, *, retry_failed: bool = True, fresh: bool = False) -> list:
    """``(task_id, task)`` of the tasks still to run: not in the store, or failed there (when retried).

    With ``fresh`` every task runs again (its new row replaces the stored one).
    """
    done = {} if fresh else store.load()
    return [(tid, task) for tid, task in zip(config.task_ids, config.tasks)
            if tid not in done or (retry_failed and done[tid]["status"] != "ok")]


def _lost_record(tid: str, task: dict, error: BaseException) -> dict:
    """The record of a task the engine gave up on (e.g. its workers kept dying)."""
    text = "".join(traceback.format_exception(type(error), error, error.__traceback__))
    return {"task_id": tid, "task": task, "status": "failed", "row": {}, "error": text, "seconds": 0.0,
            "worker": ""}


def _serial(todo, payloads):
    for tid, task in todo:
        yield run_task(tid, task, payloads[tid])


def _dask_client(scheduler, workers):
    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    n = workers or os.cpu_count() or 1
    # One task per core: OpenCV's own thread pool would only oversubscribe the cores (its
    # results do not depend on it), and dask's aggressive malloc trimming makes every large
    # array a fresh mmap (half the CPU time in the kernel here).
    dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                     "distributed.nanny.pre-spawn-environ.OPENCV_FOR_THREADS_NUM": 1})
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                           silence_logs=logging.ERROR)
    return Client(cluster), cluster


def _distributed(todo, payloads, client):
    from dask.distributed import as_completed

    futures = {client.submit(run_task, tid, task, payloads[tid], key=f"vsr-sweep-{tid}", pure=False): (tid, task)
               for tid, task in todo}
    for future in as_completed(futures):
        tid, task = futures[future]
        try:
            yield future.result()
        except Exception as error:     # KilledWorker and the like: the engine gave up on it
            yield _lost_record(tid, task, error)
        finally:
            future.release()


def _report_failure(record: dict, log) -> None:
    params = {k: v for k, v in record["task"].items() if v is not None}
    last = record["error"].strip().splitlines()[-1] if record["error"].strip() else "?"
    log(f"FAILED task {record['task_id']} {params}: {last}\n{record['error']}")


def run_sweep(config: SweepConfig, *, serial: bool = False, scheduler: str | None = None, workers: int | None = None,
              client=None, retry_failed: bool = True, fresh: bool = False, progress: bool = True, on_record=None,
              log=None) -> SweepSummary:
    """Run the configuration's unfinished tasks and write its tables.

    Parameters
    ----------
    config : SweepConfig
    serial : bool
        Run in this process, one task after another (no dask).
    scheduler : str, optional
        Address of an existing dask scheduler; default a new LocalCluster.
    workers : int, optional
        LocalCluster worker processes (default: the machine's cores).
    client : dask.distributed.Client, optional
        Use this client (and its cluster) as it is; the caller closes it.
    retry_failed : bool
        Run again the tasks the store holds as failed.
    fresh : bool
        Run every task again, finished or not (e.g. after the observer's code changed).
    on_record : callable, optional
        Called with each finished task's record, after it is stored.
    log : callable, optional
        Where messages go (default: print to stderr).
    """
    from tqdm import tqdm

    log = log or (lambda text: print(text, file=sys.stderr, flush=True))
    store = SweepStore(config.out_dir)
    todo = pending_tasks(config, store, retry_failed=retry_failed, fresh=fresh)
    summary = SweepSummary(total=len(config.tasks), skipped=len(config.tasks) - len(todo))
    log(f"sweep {config.name!r}: {summary.total} tasks, {summary.skipped} finished before, {len(todo)} to run"
        + ("" if serial or not todo else f" on {scheduler or f'a LocalCluster of {workers or os.cpu_count()}'}"))
    t0 = time.perf_counter()
    own = cluster = None
    bar = tqdm(total=len(todo), desc=f"sweep {config.name}", unit="task", disable=not progress or not todo)
    try:
        if serial or not todo:
            records = _serial(todo, config.payloads)
        else:
            if client is None:
                client, cluster = own = _dask_client(scheduler, workers)
            records = _distributed(todo, config.payloads, client)
        for record in records:
            store.append(record)
            summary.ran += 1
            if record["status"] != "ok":
                summary.failed.append(record)
                _report_failure(record, log)
            bar.update(1)
            if on_record is not None:
                on_record(record)
    except KeyboardInterrupt:
        summary.interrupted = True
    finally:
        bar.close()
        if own:
            client.close()
            if cluster is not None:
                cluster.close()
        summary.seconds = time.perf_counter() - t0
        summary.tables = write_tables(store, config.task_ids)
    log(summary.describe())
    return summary


# ---------------------------------------------------------------------- command line
def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Add the ``sweep`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "sweep", help="run a grid of tasks (scene x seed x noise x mode) on dask.distributed into results/sweep/",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
        epilog="Exit status: 0 when every task has its row, 1 when a task failed, 2 for a bad configuration.")
    p.add_argument("config", help="the sweep file (TOML), e.g. sweeps/gallery.toml")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="address of an existing dask scheduler (e.g. tcp://10.0.0.5:8786); default: a new "
                            "LocalCluster on this machine")
    where.add_argument("--serial", action="store_true", help="run the tasks in this process, one after the other")
    p.add_argument("--workers", type=_workers, default=None,
                   help="worker processes of the LocalCluster (default: one per core)")
    p.add_argument("--list", action="store_true", help="print the tasks and whether each is finished, then stop")
    p.add_argument("--no-retry-failed", action="store_true", help="skip the tasks stored as failed")
    p.add_argument("--fresh", action="store_true",
                   help="run every task again, even the finished ones (e.g. after the code changed)")
    p.add_argument("--no-progress", action="store_true", help="do not show the progress bar")
    p.set_defaults(func=run)
    return p


def _list(config: SweepConfig) -> int:
    done = SweepStore(config.out_dir).load()
    for tid, task in zip(config.task_ids, config.tasks):
        state = done[tid]["status"] if tid in done else "to run"
        print(tid, state, {k: v for k, v in task.items() if v is not None})
    print(f"{len(config.tasks)} tasks; results in {config.out_dir}")
    return 0


def run(args) -> int:
    """Run the ``sweep`` command from parsed arguments; returns the exit status."""
    try:
        config = load_sweep_config(args.config)
    except SweepConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.list:
        return _list(config)
    summary = run_sweep(config, serial=args.serial, scheduler=args.scheduler, workers=args.workers,
                        retry_failed=not args.no_retry_failed, fresh=args.fresh, progress=not args.no_progress)
    if summary.interrupted:
        return 130
    return 1 if summary.failed or summary.tables.get("missing") else 0


def main(argv=None) -> int:
    """``python -m vsrlib.study.sweep CONFIG ...`` (the same as ``python -m vsrlib sweep``)."""
    parser = argparse.ArgumentParser(prog="python -m vsrlib")
    add_subparser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["sweep", *(argv if argv is not None else sys.argv[1:])])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
