"""Files in and out: atomic writes, and the image, depth and camera readers every entry point shares.

Every output (checkpoints, caches, result CSVs, datasets, pictures) is written to a temporary name in
its folder and renamed when complete, so a reader sees the old file or the whole new one, never a part.
``cache_file`` names a file in the cache folder (``CACHE_DIR``). Readers raise ``ValueError`` naming the file and what was expected. Images are (H, W, 3) uint8 RGB here;
``read_depth_png`` returns a depth PNG's raw values, ``read_depth_metres`` converts them with BOP's depth scale
(value * depth_scale = millimetres), the one place a depth image becomes metres. Units: BOP camera.json is pixels.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
MM_PER_M = 1000.0  # BOP files are in millimetres, the code in metres
# Where rendered view banks, reference tables and refinement templates are kept, each named by a hash of what
# it was built from. conf/paths/default.yaml repeats it for the CLIs (paths.cache_dir; a test keeps them equal).
CACHE_DIR = "~/.cache/ssd6d"


def cache_file(cache_dir: str | Path | None, name: str) -> Path | None:
    """The path of the cached file ``name`` in ``cache_dir`` (``~`` expanded); None when ``cache_dir`` is None
    (no cache: build every time). The folder is created when a file is written (``atomic_path``)."""
    return None if cache_dir is None else Path(cache_dir).expanduser() / name


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path next to ``path`` to write to; renamed to ``path`` when the block ends without an
    error, removed when it raises. ``with atomic_path(p) as tmp: torch.save(obj, tmp)``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")  # suffix kept: writers infer formats
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, then rename."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not encode a {rgb.shape} {rgb.dtype} image as PNG")
    return data.tobytes()


def write_png(path: str | Path, rgb: np.ndarray) -> None:
    """Atomic PNG write of an (H, W, 3) uint8 RGB image."""
    write_atomic(path, encode_png(rgb))


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file (grey images repeated); ValueError naming the file when it is
    missing or cannot be decoded."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: image file not found")
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)  # BGR uint8
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth_png(path: str | Path) -> np.ndarray:
    """(H, W) raw values of a single-channel (16-bit) depth PNG; ValueError naming the file otherwise."""
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None or depth.ndim != 2:
        raise ValueError(f"{path}: expected a single-channel depth PNG")
    return depth


def read_depth_metres(path: str | Path, depth_scale: float, dtype: type = np.float64) -> np.ndarray:
    """(H, W) ``dtype`` metres of a BOP depth PNG (value * ``depth_scale`` = mm; 0 = no measurement)."""
    return read_depth_png(path).astype(dtype) * (depth_scale / MM_PER_M)


def read_camera_json(path: str | Path) -> tuple[np.ndarray, int, int]:
    """K (3, 3) and (width, height) from a BOP camera.json (fx, fy, cx, cy, width, height); ValueError naming
    the file and the key that is missing or not a number."""
    try:
        cam = dict(json.loads(Path(path).read_text()))  # a JSON list or number is no camera either
    except (OSError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: expected a BOP camera.json with fx, fy, cx, cy, width, height ({err})") from err
    return camera_from_fields(cam, path)


def camera_from_fields(cam: Mapping, where) -> tuple[np.ndarray, int, int]:
    """K (3, 3) and (width, height) of a camera.json's fields (a mapping with fx, fy, cx, cy, width, height,
    e.g. a ``data.camera`` setting); ValueError naming ``where`` and the key that is missing or not a number."""
    fx, fy, cx, cy, width, height = (camera_number(cam, key, where) for key in CAMERA_KEYS)
    if fx <= 0 or fy <= 0 or width < 1 or height < 1 or width != int(width) or height != int(height):
        raise ValueError(f"{where}: fx, fy must be positive and width, height positive integers, got fx={fx}, "
                         f"fy={fy}, width={width}, height={height}")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), int(width), int(height)


CAMERA_KEYS = ("fx", "fy", "cx", "cy", "width", "height")


def write_camera_json(path: str | Path, K: np.ndarray, width: int, height: int) -> None:
    """Atomic BOP camera.json of intrinsics K (3, 3) for ``width x height`` images (``read_camera_json``'s
    inverse; depth_scale 1: depth PNGs in millimetres)."""
    (fx, _, cx), (_, fy, cy) = np.asarray(K, dtype=np.float64)[:2].tolist()
    fields = {"cx": cx, "cy": cy, "depth_scale": 1.0, "fx": fx, "fy": fy, "height": int(height), "width": int(width)}
    write_atomic(path, json.dumps(fields, indent=2).encode())


def camera_number(cam: Mapping, key: str, path) -> float:
    """``cam[key]`` as a finite number (JSON's true/false and strings are not)."""
    if key not in cam:
        raise ValueError(f"{path}: the key {key!r} is missing; a BOP camera.json has {', '.join(CAMERA_KEYS)}")
    value = cam[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ValueError(f"{path}: {key} must be a number (pixels), got {value!r}")
    return float(value)
