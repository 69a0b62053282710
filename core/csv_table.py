"""Writing the analysis CSV tables: one formatting of cells (empty for a missing value, never
"nan"), quoted where a cell needs it, written atomically so a reader never sees half a file."""
from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .footage.take import write_atomic


def cell(value, digits: int = 6) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return ""
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.{digits}f}" if math.isfinite(value) else ""
    return str(value)


def write_csv(path: Path, columns: list[str], rows: list[list]) -> Path:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")   # quotes the cells that need it (statuses with commas)
    writer.writerow(columns)
    writer.writerows([cell(v) for v in row] for row in rows)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, text.getvalue())
    return path
