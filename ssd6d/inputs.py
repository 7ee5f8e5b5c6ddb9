"""Inputs checked where they enter: one function per kind, used by every door (``python -m ssd6d.detect`` and
the Python API), so the same image, depth map, K or output folder cannot mean two things.

Each raises ``ValueError`` naming ``source`` (a file, or the argument) and what was expected. What they return
follows the package's conventions: images (H, W, 3) uint8 RGB, depth (H, W) float64 metres (0 = no reading),
K (3, 3) float64 pixels. The resolver ``${ssd6d_writable_dir:${out_dir}}`` (registered on import) is the
folder check where a Hydra config's run directory is an output folder: Hydra opens its log file there before
the program runs, and would fail deep inside its logging setup.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from ssd6d.io import read_rgb

# The network resizes any image to its input size, but fewer pixels than this hold no object to find.
MIN_IMAGE_SIDE = 16
# Depth in metres: no camera of these datasets sees a scene whose median is farther; in millimetres every
# indoor scene's is (0.02 m would be a scene 2 cm away).
MAX_MEDIAN_DEPTH_M = 20.0


def checked_image(image, source: str = "image") -> np.ndarray:
    """(H, W, 3) uint8 RGB from an image path, an (H, W, 3) uint8 array, or a (3, H, W) tensor: uint8 is read
    as 0-255 (``torchvision.io.read_image``), floating point must be in [0, 1]. Smaller than
    ``MIN_IMAGE_SIDE`` on a side is refused."""
    if isinstance(image, (str, Path)):
        rgb = read_rgb(image)
        source = str(image)
    elif isinstance(image, torch.Tensor):
        rgb = tensor_to_rgb(image.detach().cpu(), source)
    else:
        rgb = np.asarray(image)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"{source}: an image array must be (H, W, 3) uint8 RGB, got {rgb.shape} {rgb.dtype}")
    height, width = rgb.shape[:2]
    if min(height, width) < MIN_IMAGE_SIDE:
        raise ValueError(f"{source}: the image is {width} x {height} pixels; at least {MIN_IMAGE_SIDE} x "
                         f"{MIN_IMAGE_SIDE} is needed")
    return rgb


def tensor_to_rgb(image: torch.Tensor, source: str) -> np.ndarray:
    """(H, W, 3) uint8 of a (3, H, W) tensor: uint8 as it is, floating point in [0, 1] scaled by 255."""
    if image.dim() != 3 or image.shape[0] != 3:
        raise ValueError(f"{source}: an image tensor must be (3, H, W), got {tuple(image.shape)}")
    if image.dtype == torch.uint8:
        return image.permute(1, 2, 0).contiguous().numpy()
    if not image.is_floating_point():
        raise ValueError(f"{source}: an image tensor must be uint8 (0-255) or floating point in [0, 1], "
                         f"got {image.dtype}")
    if image.numel() and not (torch.isfinite(image).all() and 0.0 <= image.min() and image.max() <= 1.0):
        raise ValueError(f"{source}: a floating-point image tensor must be finite and in [0, 1], got "
                         f"[{image.min().item():.3g}, {image.max().item():.3g}] (0-255 values: divide by 255, "
                         f"or pass it as uint8)")
    return (image.permute(1, 2, 0) * 255).round().byte().numpy()


def checked_depth(depth, image_size: tuple[int, int], source: str = "depth") -> torch.Tensor:
    """(H, W) float64 metres of ``depth`` (an array or tensor, 0 where there is no reading) for an image of
    ``image_size`` (W, H): the same size, finite, not negative, and a median of its readings that is metres
    (above ``MAX_MEDIAN_DEPTH_M`` it is refused as millimetres)."""
    values = torch.as_tensor(np.asarray(depth.detach().cpu() if isinstance(depth, torch.Tensor) else depth,
                                        dtype=np.float64))
    width, height = image_size
    if tuple(values.shape) != (height, width):
        shown = " x ".join(map(str, reversed(values.shape))) if values.dim() == 2 else f"shaped {tuple(values.shape)}"
        raise ValueError(f"{source}: depth is {shown}, the image {width} x {height}; give (H, W) = "
                         f"({height}, {width}) metres, pixel for pixel with the image")
    if not torch.isfinite(values).all() or (values < 0).any():
        raise ValueError(f"{source}: depth holds non-finite or negative values; use 0 where there is no reading")
    readings = values[values > 0]
    if len(readings) and readings.median() > MAX_MEDIAN_DEPTH_M:
        raise ValueError(f"{source}: the median depth is {readings.median():.4g}, more than {MAX_MEDIAN_DEPTH_M:g} "
                         "m: millimetres? Depth is metres here (divide by 1000; for detect's PNGs, depth_scale makes their "
                         "values millimetres)")
    return values


def checked_intrinsics(K, source: str = "K") -> np.ndarray:
    """(3, 3) float64 pixel intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``: numbers, finite, positive
    focal lengths."""
    try:
        matrix = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{source}: K must be a (3, 3) matrix of numbers, got {K!r}") from err
    if matrix.shape != (3, 3) or not np.isfinite(matrix).all():
        raise ValueError(f"{source}: K must be a finite (3, 3) matrix, got shape {matrix.shape}: {matrix.tolist()}")
    fx, fy = matrix[0, 0], matrix[1, 1]
    if fx <= 0 or fy <= 0:
        raise ValueError(f"{source}: the focal lengths fx = {fx:g}, fy = {fy:g} must be positive pixels")
    return matrix


def check_writable_folder(folder: str | Path, key: str = "out_dir") -> Path:
    """``folder`` made (with its parents) and checked writable, before any work is done in it."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"{key}={folder}: cannot create the output folder ({err.strerror}); give "
                         f"{key}=<a folder you can write>") from err
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"{key}={folder}: the output folder is not writable; give {key}=<a folder you can "
                         "write> or change its permissions")
    return folder


def writable_dir_or_exit(folder: str) -> str:
    """The ``ssd6d_writable_dir`` resolver: ``folder``, checked; a usage error (``SystemExit`` with the message
    alone, as argparse's) when it cannot be written, since Hydra would print its own traceback around it."""
    try:
        return str(check_writable_folder(folder))
    except ValueError as err:
        raise SystemExit(f"error: {err}") from err


OmegaConf.register_new_resolver("ssd6d_writable_dir", writable_dir_or_exit, replace=True)
