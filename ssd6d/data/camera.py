"""The camera training renders with: the dataset's own, scaled to the render size.

A BOP dataset keeps its camera in ``<root>/camera.json`` (fx, fy, cx, cy, width, height; pixels; read by
``ssd6d.io.read_camera_json``). A dataset with several sensors keeps one file each (T-LESS's
``camera_primesense.json``, ...), which the ``camera`` setting names; a camera with no file is given by its
fields. Training renders at ``width x height`` (conf/data's), so the camera is scaled to that size
(``scale_intrinsics``), and the checkpoint's meta keeps the result: detection scales it to each image.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ssd6d.io import camera_from_fields, read_camera_json

CAMERA_FILE = "camera.json"


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K (3, 3) of an image resized by ``sx`` across and ``sy`` down: fx and cx times sx, fy and cy times sy
    (the principal point keeps its relative place)."""
    return np.asarray(K, dtype=np.float64) * np.array([[sx], [sy], [1.0]])


def dataset_camera(root: str | Path, camera: str | Path | Mapping | None = None) -> tuple[np.ndarray, int, int]:
    """K (3, 3) and (width, height) of dataset ``root``'s camera.

    ``camera``: None = ``root/camera.json``; a path = that camera.json (relative to ``root`` unless
    absolute); a mapping = the fields of one (fx, fy, cx, cy, width, height). A missing file is a
    FileNotFoundError that says how to give the camera; a malformed one a ValueError naming file and key.
    """
    if isinstance(camera, Mapping):
        return camera_from_fields(camera, f"data.camera={dict(camera)}")
    path = Path(root) / (CAMERA_FILE if camera is None else camera)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: training renders with the dataset's camera; give data.camera=<its camera.json, "
            "relative to the dataset root or absolute> or data.camera={fx: ..., fy: ..., cx: ..., cy: ..., "
            "width: ..., height: ...} (pixels)")
    return read_camera_json(path)


def training_intrinsics(root: str | Path, camera: str | Path | Mapping | None, width: int, height: int) -> np.ndarray:
    """K (3, 3) of dataset ``root``'s camera (``dataset_camera``) scaled to ``width x height`` renders."""
    K, camera_width, camera_height = dataset_camera(root, camera)
    return scale_intrinsics(K, width / camera_width, height / camera_height)
