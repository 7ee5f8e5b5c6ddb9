"""Per-object result tables like the paper's (F1, AP; IoU, VSS, ADD, ADD-S; BOP recalls) as Markdown and CSV.

A table is ``rows: {object name or id: {column: value}}`` with values in [0, 1] (shown as percentages in
Markdown, as fractions in CSV) or None for "not computed" (``n/a`` in Markdown, empty in CSV; never 0).
The mean row averages each column over the objects that have a value.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from ssd6d.io import write_atomic

BOP_COLUMNS = ("AR_VSD", "AR_MSSD", "AR_MSPD", "AR")
PAPER_COLUMNS = ("F1", "AP", "IoU", "VSS", "ADD", "ADD-S")

# LM-O object names (BOP ids), for readable tables.
LMO_NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}


def _value(row: Mapping, column: str) -> float | None:
    value = row.get(column)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return None
    return float(value)


def _with_mean(rows: Mapping, columns: Sequence[str]) -> dict:
    if not rows:
        raise ValueError("table has no rows")
    table = {str(name): {c: _value(row, c) for c in columns} for name, row in rows.items()}
    mean = {}
    for c in columns:
        values = [row[c] for row in table.values() if row[c] is not None]
        mean[c] = sum(values) / len(values) if values else None
    table["mean"] = mean
    return table


def format_markdown(rows: Mapping, columns: Sequence[str], *, digits: int = 1, title: str = "object") -> str:
    """Markdown table (values x 100, ``digits`` decimals) with a final mean row."""
    table = _with_mean(rows, columns)
    lines = ["| " + " | ".join([title, *columns]) + " |", "|" + "---|" * (len(columns) + 1)]
    for name, row in table.items():
        cells = ["n/a" if row[c] is None else f"{100 * row[c]:.{digits}f}" for c in columns]
        lines.append("| " + " | ".join([f"**{name}**" if name == "mean" else name, *cells]) + " |")
    return "\n".join(lines) + "\n"


def format_csv(rows: Mapping, columns: Sequence[str], *, title: str = "object") -> str:
    """CSV with a header, one line per object and a final mean line; fractions, empty = not computed."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([title, *columns])
    for name, row in _with_mean(rows, columns).items():
        writer.writerow([name, *("" if row[c] is None else repr(row[c]) for c in columns)])
    return buffer.getvalue()


def bop_rows(result: Mapping, names: Mapping[int, str] | None = None) -> dict[str, dict]:
    """Per-object BOP rows (AR_VSD, AR_MSSD, AR_MSPD, AR) from :func:`ssd6d.eval.bop.evaluate_bop`'s result.

    A per-object AR is the mean of the available recalls, as the overall AR (see the result's notes).
    """
    rows = {}
    for obj_id, obj in result["per_object"].items():
        recalls = [obj[c] for c in ("AR_VSD", "AR_MSSD", "AR_MSPD") if obj.get(c) is not None]
        name = (names or {}).get(obj_id, str(obj_id))
        rows[name] = {**{c: obj.get(c) for c in BOP_COLUMNS[:3]}, "AR": sum(recalls) / len(recalls)}
    return rows


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    write_atomic(path, text.encode("utf-8"))
    return path
