"""Pose estimates in BOP's results CSV (``scene_id,im_id,obj_id,score,R,t,time``, t in millimetres)."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ssd6d.data.bop.format import MM_PER_M, BopFormatError
from ssd6d.geometry.rotation import check_rotation
from ssd6d.io import write_atomic

# How far a results CSV's R may be from a rotation: max |R^T R - I| and |det R - 1|. BOP files round R
# (LM-O's own ground truth reaches 0.002); a scaled matrix, a reflection or a typo is far above.
ROTATION_TOLERANCE = 0.01
_CSV_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """One pose estimate. R: (3, 3); t: (3,) metres; time: seconds for the image, -1 if unknown."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def write_results_csv(path: str | Path, estimates: Iterable[PoseEstimate]) -> None:
    """Write BOP's results CSV (``scene_id,im_id,obj_id,score,R,t,time``; R row-major and t in mm,
    space-separated), atomically."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(_CSV_HEADER)
    for e in estimates:
        R, t = np.asarray(e.R, dtype=np.float64), np.asarray(e.t, dtype=np.float64)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"estimate {e.scene_id}/{e.im_id}/{e.obj_id}: R must be (3, 3) and t (3,)")
        row = [e.scene_id, e.im_id, e.obj_id, repr(float(e.score))]
        row += [" ".join(map(repr, R.reshape(-1).tolist())), " ".join(map(repr, (t * MM_PER_M).tolist()))]
        writer.writerow([*row, repr(float(e.time))])
    write_atomic(Path(path), out.getvalue().encode())


def read_results_csv(path: str | Path) -> list[PoseEstimate]:
    """Read a BOP results CSV written by write_results_csv (or any BOP method)."""
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"{path}: file not found")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or [c.strip() for c in rows[0]] != _CSV_HEADER:
        raise BopFormatError(
            f"{path}: header must be {','.join(_CSV_HEADER)}, got {rows[0] if rows else 'nothing'}"
        )
    return [_parse_result_row(row, f"{path}: line {n}") for n, row in enumerate(rows[1:], start=2) if row]


def _parse_result_row(row: list[str], where: str) -> PoseEstimate:
    if len(row) != len(_CSV_HEADER):
        raise BopFormatError(f"{where}: {len(row)} columns, expected {len(_CSV_HEADER)}")
    try:
        scene_id, im_id, obj_id = (int(v) for v in row[:3])
        score, time = float(row[3]), float(row[6])
        R = np.array(row[4].split(), dtype=np.float64)
        t = np.array(row[5].split(), dtype=np.float64)
    except ValueError as err:
        raise BopFormatError(f"{where}: {err}") from err
    if R.size != 9 or t.size != 3:
        raise BopFormatError(f"{where}: 'R' has {R.size} values and 't' {t.size}, expected 9 and 3")
    for name, values in (("score", score), ("R", R), ("t", t), ("time", time)):
        if not np.isfinite(values).all():
            raise BopFormatError(f"{where}: '{name}' must be finite, got {row[_CSV_HEADER.index(name)]!r}")
    R = R.reshape(3, 3)
    try:
        check_rotation(torch.from_numpy(R), atol=ROTATION_TOLERANCE, name=f"{where}: 'R'")
    except ValueError as err:
        raise BopFormatError(str(err)) from err
    return PoseEstimate(scene_id, im_id, obj_id, score, R, t / MM_PER_M, time)
