"""``eval.csv``, the periodic evaluations of a training run: reading it back safely."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

#: Columns every row has, with the type each parses as.
NUMERIC_COLUMNS = {"samples": int, "wall_s": float}


def read_eval_rows(path: Path, numeric: tuple[str, ...] = ()) -> list[dict[str, str]]:
    """The rows of an ``eval.csv``, up to the first incomplete one (a file damaged outside
    srb-train, which writes it atomically): that row and those after it are dropped, with
    a message on stderr naming the line.

    Args:
        path: the file.
        numeric: columns besides ``NUMERIC_COLUMNS`` that must parse as numbers.
    """
    rows = []
    with path.open(newline="") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            complete = None not in row.values() and None not in row
            try:
                for name, kind in {**NUMERIC_COLUMNS, **dict.fromkeys(numeric, float)}.items():
                    kind(row[name])
            except (KeyError, TypeError, ValueError):
                complete = False
            if not complete:
                print(
                    f"{path}: line {line} is incomplete; it and any later rows are dropped",
                    file=sys.stderr,
                )
                break
            rows.append(row)
    return rows
