"""Paths as CSV: one waypoint a row with columns x, y, z (metres, map frame); other columns are ignored."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["read_path_csv"]

MAX_WAYPOINTS = 1_000_000
"""More rows than this is not a path but a mistake (or a hostile file)."""


def read_path_csv(path: str | os.PathLike) -> NDArray[np.float64]:
    """(N, 3) waypoints (x, y, z) of a path CSV with a header naming the columns x, y and z.

    Raises:
        ValueError: a missing or unreadable file, no header or no x / y / z column, a value that is not a
            finite number (naming the line), no rows, or more than `MAX_WAYPOINTS`.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as handle:
            reader = csv.DictReader(handle)
            fields = [name.strip().lower() for name in reader.fieldnames or []]
            missing = [name for name in ("x", "y", "z") if name not in fields]
            if missing:
                raise ValueError(f"{p}: needs a header with columns x, y, z (missing: {', '.join(missing)})")
            reader.fieldnames = fields
            rows = []
            for line, row in enumerate(reader, start=2):
                if len(rows) >= MAX_WAYPOINTS:
                    raise ValueError(f"{p}: more than {MAX_WAYPOINTS:,} waypoints")
                rows.append([_number(row[name], p, line, name) for name in ("x", "y", "z")])
    except FileNotFoundError as exc:
        raise ValueError(f"{p}: path file not found") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a text CSV file ({exc.reason})") from exc
    except csv.Error as exc:
        raise ValueError(f"{p}: malformed CSV ({exc})") from exc
    if not rows:
        raise ValueError(f"{p}: holds no waypoints")
    return np.array(rows, dtype=np.float64)


def _number(text: str | None, path: Path, line: int, column: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: line {line}: {column} is not a number ({text!r})") from None
    if not math.isfinite(value):
        raise ValueError(f"{path}: line {line}: {column} is not finite ({text!r})")
    return value
