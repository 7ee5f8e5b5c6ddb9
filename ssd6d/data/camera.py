"""The camera training renders with: the dataset's own, scaled to the render size.

A BOP dataset keeps its camera in ``<root>/camera.json`` (fx, fy, cx, cy, width, height; pixels; read by
``ssd6d.io.read_camera_json``). A dataset with several sensors keeps one file each (T-LESS's
``camera_primesense.json``, ...), which the ``camera`` setting names; a camera with no file is given by its
fields. Training renders at ``width x height`` (conf/data's), so the camera is scaled to that size
(``scale_intrinsics``), and the checkpoint's meta keeps the result: detection scales it to each image.
A camera without a camera.json may come from a photo it took (``camera_from_photo``: its Exif focal length).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from PIL import ExifTags, Image, UnidentifiedImageError

from ssd6d.io import camera_from_fields, read_camera_json

CAMERA_FILE = "camera.json"
# A 35 mm equivalent focal length is for the 36 x 24 mm frame's diagonal (Exif's FocalLengthIn35mmFilm, CIPA DC-008)
FILM_DIAGONAL_MM = math.hypot(36.0, 24.0)
RESOLUTION_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}  # Exif FocalPlaneResolutionUnit: inch, cm, mm, um
QUARTER_TURNS = {5, 6, 7, 8}  # Exif Orientation values that show the photo turned by 90 deg (width and height swap)


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K (3, 3) of an image resized by ``sx`` across and ``sy`` down: fx and cx times sx, fy and cy times sy
    (the principal point keeps its relative place)."""
    return np.asarray(K, dtype=np.float64) * np.array([[sx], [sy], [1.0]])


def dataset_camera(root: str | Path, camera: str | Path | Mapping | None = None) -> tuple[np.ndarray, int, int]:
    """K (3, 3) and (width, height) of dataset ``root``'s camera.

    ``camera``: None = ``root/camera.json``; a path = that camera.json (relative to ``root`` unless
    absolute), or a photo (any other suffix) whose Exif gives the focal length (``camera_from_photo``); a
    mapping = the fields of one (fx, fy, cx, cy, width, height). A missing file is a FileNotFoundError that
    says how to give the camera; a malformed one a ValueError naming file and key.
    """
    if isinstance(camera, Mapping):
        return camera_from_fields(camera, f"data.camera={dict(camera)}")
    path = Path(root) / (CAMERA_FILE if camera is None else camera)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} not found: training renders with the dataset's camera; give data.camera=<its camera.json "
            "or a photo it took, relative to the dataset root or absolute> or data.camera={fx: ..., fy: ..., "
            "cx: ..., cy: ..., width: ..., height: ...} (pixels); with +exp=custom: camera=<camera.json or "
            "photo, from where you type> or camera.fx=... camera.fy=... ...")
    if path.suffix.lower() != ".json":
        return camera_from_photo(path)
    return read_camera_json(path)


def camera_from_photo(path: str | Path) -> tuple[np.ndarray, int, int]:
    """K (3, 3) and (width, height) of the camera that took a photo, from its Exif: the focal length in pixels
    from ``FocalLengthIn35mmFilm`` (that many mm on the 35 mm frame's 43.3 mm diagonal is the image diagonal),
    else ``FocalLength`` (mm) times ``FocalPlaneXResolution`` (sensor pixels per ``FocalPlaneResolutionUnit``);
    square pixels, the principal point at the image centre; the size as the photo is shown (after its Exif
    Orientation, as OpenCV reads it). ValueError naming the file and the tags it lacks when neither is there."""
    try:
        with Image.open(path) as image:
            width, height = image.size
            exif = image.getexif()
    except (OSError, UnidentifiedImageError) as err:
        raise ValueError(f"{path}: expected a camera.json or a photo with Exif ({err})") from err
    if exif.get(ExifTags.Base.Orientation) in QUARTER_TURNS:
        width, height = height, width
    tags = {**exif, **exif.get_ifd(ExifTags.IFD.Exif)}
    f35, f_mm = _positive(tags, ExifTags.Base.FocalLengthIn35mmFilm), _positive(tags, ExifTags.Base.FocalLength)
    per_unit = _positive(tags, ExifTags.Base.FocalPlaneXResolution)
    unit_mm = RESOLUTION_UNIT_MM.get(tags.get(ExifTags.Base.FocalPlaneResolutionUnit, 2))
    if f35 is not None:
        focal = f35 * math.hypot(width, height) / FILM_DIAGONAL_MM
    elif f_mm is not None and per_unit is not None and unit_mm is not None:
        focal = f_mm * per_unit / unit_mm
    else:
        have = f"FocalLength {f_mm:g} mm but no sensor size (FocalPlaneXResolution)" if f_mm else "no focal length"
        raise ValueError(f"{path}: its Exif has {have}: the focal length in pixels is unknown; give "
                         "FocalLengthIn35mmFilm in the photo, a camera.json, or the camera's fields (fx, fy, cx, cy, "
                         "width, height in pixels, e.g. from OpenCV's calibrateCamera)")
    K = np.array([[focal, 0.0, (width - 1) / 2], [0.0, focal, (height - 1) / 2], [0.0, 0.0, 1.0]])
    return K, int(width), int(height)


def _positive(tags: Mapping, tag: int) -> float | None:
    """An Exif number as a float; None when missing or not positive (0 is Exif's 'unknown')."""
    try:
        value = float(tags[tag])
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return None
    return value if value > 0 else None


def training_intrinsics(root: str | Path, camera: str | Path | Mapping | None, width: int, height: int) -> np.ndarray:
    """K (3, 3) of dataset ``root``'s camera (``dataset_camera``) scaled to ``width x height`` renders."""
    K, camera_width, camera_height = dataset_camera(root, camera)
    return scale_intrinsics(K, width / camera_width, height / camera_height)
