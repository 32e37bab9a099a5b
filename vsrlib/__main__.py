"""The study's command line: ``python -m vsrlib COMMAND ...``.

Commands are argparse subcommands, each added by its module's ``add_subparser``:

* ``reproduce``: run the notebooks headless into ``results/`` and write the report
  (:mod:`vsrlib.study.reproduce`);
* ``reconstruct``: the active reconstruction of Section 5 on a scene (:mod:`vsrlib.study.cli_reconstruct`);
* ``sweep``: a grid of tasks on dask.distributed into ``results/sweep/`` (:mod:`vsrlib.study.sweep`).
"""

from __future__ import annotations

import argparse
import sys

from vsrlib.study import cli_reconstruct
from vsrlib.study import reproduce
from vsrlib.study import sweep


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m vsrlib`` parser with one subparser per command."""
    parser = argparse.ArgumentParser(
        prog="python -m vsrlib",
        description="vsr: a reproduction of Abbott & Ahuja (ICCV 1988) on a virtual stereo head.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    reproduce.add_subparser(sub)
    cli_reconstruct.add_subparser(sub)
    sweep.add_subparser(sub)
    return parser


def main(argv=None) -> int:
    """Parse ``argv`` and run the command; returns the exit status."""
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
