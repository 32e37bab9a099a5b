"""The tables a figure is given, checked before drawing (one error that names the table and its source)."""

from __future__ import annotations

import pandas as pd

__all__ = ["check_table"]


def check_table(name: str, table, need, source: str) -> None:
    """A non-empty DataFrame with the columns ``need``, else a ValueError naming it and its source.

    Parameters
    ----------
    name : str
        The parameter's name, as the caller's signature spells it.
    table : object
        What was given.
    need : sequence of str
        The columns the figure draws.
    source : str
        The function that makes such a table (e.g. ``vsrlib.evaluate.budget.budget_curves``).
    """
    if not isinstance(table, pd.DataFrame) or not len(table):
        raise ValueError(f"{name} must be a non-empty table from {source}")
    missing = [c for c in need if c not in table.columns]
    if missing:
        raise ValueError(f"{name} lacks the column(s) {missing}")
