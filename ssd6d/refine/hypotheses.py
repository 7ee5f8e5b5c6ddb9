"""The pose hypotheses the refiners take and give back: input checks, per-hypothesis status flags and results,
the renders (silhouette, depth) of each hypothesis, and putting failed ones back. Their silhouettes' contours
are ``ssd6d.refine.silhouette``'s, the 6-DoF pose update ``ssd6d.refine.pose_update``'s.

Conventions (as everywhere in ssd6d): metres; pose ``x_cam = R @ x_model + t``; OpenCV camera with pixel
centres at integer coordinates; one image per call, so ``K`` is (3, 3) (a (1, 3, 3) K is accepted);
hypotheses are batched: ``R: (N, 3, 3)``, ``t: (N, 3)``, ``obj_ids``: N ints. Pixel coordinates are
``(u, v) = (column, row)``. Poses are float64 internally, images and maps float32.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import torch
from torch import Tensor

from ssd6d.geometry.camera import check_intrinsics
from ssd6d.geometry.rotation import check_rotation, nearest_rotation
from ssd6d.render.renderer import Renderer

ROTATION_TOLERANCE = 1e-2  # max |R^T R - I| entry accepted (and projected) in input rotations


class RefineStatus(IntEnum):
    """Per-hypothesis outcome. Anything but OK means the pose was returned unchanged."""

    OK = 0
    OUTSIDE_IMAGE = (
        1  # the hypothesis renders to (almost) nothing inside the image, or lies behind the camera
    )
    FEW_CORRESPONDENCES = 2  # too few contour points found a scene edge / model points found valid depth
    DIVERGED = 3  # the refined pose became non-finite or moved behind the camera


@dataclass
class RefineResult:
    """Refined hypotheses.

    R: (N, 3, 3) float64, t: (N, 3) float64 metres (the input pose where ``status != OK``).
    status: (N,) long ``RefineStatus`` values.
    n_correspondences: (N,) long, correspondences used in the last round the hypothesis was refined.
    residual: (N,) float64, RMS residual of the inlier correspondences (|r| below the robust scale) in
        that round: pixels for RGB, metres for RGB-D; 0 where there were none.
    """

    R: Tensor
    t: Tensor
    status: Tensor
    n_correspondences: Tensor
    residual: Tensor


@dataclass
class HypothesisRenders:
    """Each hypothesis rendered alone (no mutual occlusion within the pool).

    masks: (N, H, W) bool silhouettes. depth: (N, H, W) float32 camera z in metres, 0 off the silhouette.
    """

    masks: Tensor
    depth: Tensor


def check_hypotheses(K, R, t, obj_ids, image_size: tuple[int, int]):
    """Validate one image's hypotheses and return ``(K (3, 3), R (N, 3, 3), t (N, 3), obj_ids list)``
    with K, R, t float64. ``image_size`` is (H, W) of the image the poses refer to. Rotations within
    ``ROTATION_TOLERANCE`` of orthonormal (BOP's ground truth is rounded to a few digits) are projected onto
    the nearest rotation."""
    K = check_intrinsics(torch.as_tensor(K, dtype=torch.float64))
    if len(K) != 1:
        raise ValueError(f"K must be a single (3, 3) intrinsics matrix for one image, got {tuple(K.shape)}")
    R = torch.as_tensor(R, dtype=torch.float64)
    t = torch.as_tensor(t, dtype=torch.float64)
    obj_ids = [int(i) for i in obj_ids]
    n = len(obj_ids)
    if R.shape != (n, 3, 3) or t.shape != (n, 3):
        raise ValueError(
            f"for {n} obj_ids expected R (N, 3, 3) and t (N, 3), got {tuple(R.shape)} and {tuple(t.shape)}"
        )
    R = nearest_rotation(check_rotation(R, atol=ROTATION_TOLERANCE))
    if not torch.isfinite(t).all():
        raise ValueError("t has non-finite entries")
    if len(image_size) != 2 or min(image_size) < 1:
        raise ValueError(f"image_size must be (H, W), got {image_size}")
    return K[0], R, t, obj_ids


def check_image(image: Tensor) -> Tensor:
    """A (3, H, W) RGB image in [0, 1] as float32; ValueError otherwise."""
    if not isinstance(image, Tensor) or image.dim() != 3 or image.shape[0] != 3:
        shape = tuple(image.shape) if isinstance(image, Tensor) else type(image).__name__
        raise ValueError(f"image must be a (3, H, W) RGB tensor in [0, 1], got {shape}")
    if not torch.isfinite(image).all() or image.min() < 0 or image.max() > 1:
        raise ValueError("image values must be finite and in [0, 1]")
    return image.float()


def check_depth(depth: Tensor) -> Tensor:
    """A (H, W) depth map in metres (0 = no measurement) as float32; ValueError otherwise."""
    if not isinstance(depth, Tensor) or depth.dim() != 2:
        shape = tuple(depth.shape) if isinstance(depth, Tensor) else type(depth).__name__
        raise ValueError(f"depth must be a (H, W) tensor in metres, got {shape}")
    if not torch.isfinite(depth).all() or (depth < 0).any():
        raise ValueError("depth must be finite and >= 0 (0 = no measurement)")
    return depth.float()


def render_hypotheses(
    renderer: Renderer, obj_ids: Sequence[int], R: Tensor, t: Tensor, K: Tensor
) -> HypothesisRenders:
    """Render every hypothesis on its own: a pool's hypotheses overlap, so rendering them together would
    let them occlude each other. One depth-only render call per hypothesis."""
    masks, depths = [], []
    for i, obj_id in enumerate(obj_ids):
        result = renderer.render([obj_id], R[i : i + 1], t[i : i + 1], K, rgb=False)
        masks.append(torch.from_numpy(result.masks_full[0]))
        depths.append(torch.from_numpy(result.depth))
    if not masks:
        return HypothesisRenders(
            torch.zeros(0, renderer.height, renderer.width, dtype=torch.bool),
            torch.zeros(0, renderer.height, renderer.width),
        )
    return HypothesisRenders(torch.stack(masks), torch.stack(depths))


def reset_failed(
    result_R: Tensor, result_t: Tensor, R0: Tensor, t0: Tensor, status: Tensor
) -> tuple[Tensor, Tensor]:
    """Flag non-finite or behind-camera poses as DIVERGED (in ``status``, in place) and put the input pose
    back wherever the status is not OK."""
    finite = torch.isfinite(result_R).flatten(1).all(1) & torch.isfinite(result_t).all(1)
    ahead = torch.where(finite, result_t[:, 2], -1.0) > 0
    status[(status == RefineStatus.OK) & ~(finite & ahead)] = RefineStatus.DIVERGED
    failed = status != RefineStatus.OK
    return torch.where(failed[:, None, None], R0, result_R), torch.where(failed[:, None], t0, result_t)
