"""2D detections in BOP's detection results JSON (the COCO format extended with scene ids).

Boxes there are COCO's ``xywh``, ``w = x2 - x1`` (not ``scene_gt_info.json``'s ``w = last column - first``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ssd6d.data.bop.format import BopFormatError, compact, numbers, read_json, require, write_json

_DETECTION_KEYS = ("scene_id", "image_id", "category_id", "score", "bbox")


@dataclass(frozen=True, eq=False)
class Detection2D:
    """One 2D detection. box: (4,) float64 xyxy pixel edges (x2 = last column + 1); time: seconds for the
    image, -1 if unknown."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    box: np.ndarray
    time: float = -1.0


def write_detections_json(path: str | Path, detections: Iterable[Detection2D]) -> None:
    """Write BOP's 2D detection results (a JSON list of ``{"scene_id", "image_id", "category_id", "score",
    "bbox": [x, y, w, h], "time"}``), atomically. ``bbox`` is COCO's, as BOP's 2D detection task takes it:
    top-left corner and size, ``w = x2 - x1`` (not ``scene_gt_info.json``'s ``w = last column - first``)."""
    entries = []
    for d in detections:
        box = np.asarray(d.box, dtype=np.float64)
        if box.shape != (4,) or not np.isfinite(box).all() or (box[2:] < box[:2]).any():
            raise ValueError(f"detection {d.scene_id}/{d.im_id}/{d.obj_id}: box must be 4 finite xyxy numbers "
                             f"with x2 >= x1, y2 >= y1, got {box.tolist()}")
        x1, y1, x2, y2 = box.tolist()
        entries.append({"scene_id": int(d.scene_id), "image_id": int(d.im_id), "category_id": int(d.obj_id),
                        "score": float(d.score), "bbox": [compact(v) for v in (x1, y1, x2 - x1, y2 - y1)],
                        "time": float(d.time)})
    write_json(Path(path), entries)


def read_detections_json(path: str | Path) -> list[Detection2D]:
    """Read BOP's 2D detection results (``write_detections_json``'s format, or any method's: extra keys such
    as ``segmentation`` are ignored, a missing ``time`` is -1). BopFormatError naming the file and the entry."""
    path = Path(path)
    entries = read_json(path)
    if not isinstance(entries, list):
        raise BopFormatError(f"{path}: expected a JSON list of detections, got {type(entries).__name__}")
    return [_parse_detection(entry, f"{path}: detection {i}") for i, entry in enumerate(entries)]


def _parse_detection(entry: Any, where: str) -> Detection2D:
    scene_id, im_id, obj_id, score, bbox = (require(entry, k, where) for k in _DETECTION_KEYS)
    for key, value in (("scene_id", scene_id), ("image_id", im_id), ("category_id", obj_id)):
        if not isinstance(value, int) or isinstance(value, bool):
            raise BopFormatError(f"{where}: '{key}' must be an integer, got {value!r}")
    time = entry.get("time", -1.0)
    for key, value in (("score", score), ("time", time)):
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise BopFormatError(f"{where}: '{key}' must be a finite number, got {value!r}")
    x, y, w, h = numbers(bbox, 4, "bbox", where)
    if not np.isfinite([x, y, w, h]).all() or w < 0 or h < 0:
        raise BopFormatError(f"{where}: 'bbox' must be [x, y, width, height] with finite values and "
                             f"width, height >= 0, got {bbox!r}")
    return Detection2D(scene_id, im_id, obj_id, float(score), np.array([x, y, x + w, y + h]), float(time))
