"""The pieces of the BOP format every BOP file shares: the error, the unit, JSON fields and boxes.

Boxes: ``xyxy`` pixel edges in the code (``x2`` = last column + 1), BOP ``xywh`` in the files, where ``w`` =
last column - first (the BOP toolkit's ``calc_2d_bbox``); BOP's "no visible pixel" box ``[-1, -1, -1, -1]`` is
kept as it is in both forms.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ssd6d.io import MM_PER_M, write_atomic

__all__ = ["MM_PER_M", "BopFormatError"]

NO_BOX = (-1.0, -1.0, -1.0, -1.0)  # BOP's box for an instance without visible pixels


class BopFormatError(ValueError):
    """A BOP file is missing or does not hold what the format prescribes."""


def read_json(path: Path) -> Any:
    if not path.is_file():
        raise BopFormatError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise BopFormatError(f"{path}: not valid JSON ({err})") from err


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=1).encode())


def require(mapping: Any, key: str, where: str) -> Any:
    if not isinstance(mapping, dict):
        raise BopFormatError(f"{where}: expected a JSON object, got {type(mapping).__name__}")
    if key not in mapping:
        raise BopFormatError(f"{where}: missing key '{key}'")
    return mapping[key]


def numbers(value: Any, count: int, key: str, where: str) -> np.ndarray:
    """``value`` as a float64 array of ``count`` numbers, or an error naming ``where`` and ``key``."""
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        raise BopFormatError(f"{where}: '{key}' must be a list of {count} numbers, got {value!r}")
    if len(value) != count:
        raise BopFormatError(f"{where}: '{key}' has {len(value)} values, expected {count}")
    return np.asarray(value, dtype=np.float64)


def int_keys(table: Any, path: Path) -> dict[int, Any]:
    """A JSON object keyed by image/object ids (strings in the file) as a dict keyed by int."""
    if not isinstance(table, dict):
        raise BopFormatError(f"{path}: expected a JSON object keyed by id, got {type(table).__name__}")
    try:
        return {int(k): v for k, v in table.items()}
    except ValueError as err:
        raise BopFormatError(f"{path}: keys must be integer ids ({err})") from err


def box_xyxy(value: Any, key: str, where: str) -> np.ndarray:
    """BOP ``xywh`` (w = last column - first) as an xyxy pixel-edge box (x2 = last column + 1)."""
    x, y, w, h = numbers(value, 4, key, where)
    if (x, y, w, h) == NO_BOX:
        return np.array(NO_BOX)
    return np.array([x, y, x + w + 1, y + h + 1])


def box_xywh(box: np.ndarray) -> list[float]:
    """An xyxy pixel-edge box as BOP ``xywh`` (w = last column - first), the inverse of ``box_xyxy``."""
    x1, y1, x2, y2 = (float(v) for v in box)
    if (x1, y1, x2, y2) == NO_BOX:
        return list(NO_BOX)
    return [compact(v) for v in (x1, y1, x2 - x1 - 1, y2 - y1 - 1)]


def compact(value: float) -> int | float:
    """Integral floats written as JSON integers, as BOP's own files do."""
    return int(value) if float(value).is_integer() else float(value)
