"""Pose hypotheses for refinement: input checks, status flags, per-hypothesis renders, silhouette contours,
pixel sampling and the 6-DoF pose update shared by the RGB and RGB-D refiners.

Conventions (as everywhere in ssd6d): metres; pose ``x_cam = R @ x_model + t``; OpenCV camera with pixel
centres at integer coordinates; one image per call, so ``K`` is (3, 3) (a (1, 3, 3) K is accepted);
hypotheses are batched: ``R: (N, 3, 3)``, ``t: (N, 3)``, ``obj_ids``: N ints. Pixel coordinates are
``(u, v) = (column, row)``. Poses are float64 internally, images and maps float32.

Pose update: ``delta = (omega, v)`` (N, 6) gives ``R' = exp(omega) R`` and ``t' = t + v``: a rotation about
the object's origin (expressed in camera axes) followed by a translation, which keeps rotation and
translation nearly decoupled in the normal equations (a rotation about the camera centre would move the
object sideways by ``|omega| * depth``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import kornia
import torch
import torch.nn.functional as F
from kornia.geometry.conversions import vector_to_skew_symmetric_matrix
from torch import Tensor

from ssd6d.geometry.camera import backproject_points, check_intrinsics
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


def contour_mask(masks: Tensor) -> Tensor:
    """Inner contour pixels (N, H, W) bool of silhouettes (N, H, W) bool: silhouette pixels with a 4-neighbour
    outside it. The image border is not a contour (the object continues beyond it): outside counts as inside."""
    inside = F.pad(masks[:, None].float(), (1, 1, 1, 1), value=1.0)[:, 0] > 0.5
    eroded = inside[:, :-2, 1:-1] & inside[:, 2:, 1:-1] & inside[:, 1:-1, :-2] & inside[:, 1:-1, 2:]
    return masks & ~eroded


# The smoothed silhouette (5x5 Gaussian, sigma 1) and Kornia's normalised Sobel gradient of it are linear in
# the mask: their weights over a 7x7 window, read off the impulse response of the same Kornia filters.
_WINDOW = 3  # half side of the window


def _smoothing_weights() -> Tensor:
    """(3, 7, 7): weights of the smoothed mask, its d/du and d/dv at the window's centre."""
    side = 4 * _WINDOW + 1
    impulse = torch.zeros(1, 1, side, side)
    impulse[..., 2 * _WINDOW, 2 * _WINDOW] = 1.0
    smooth = kornia.filters.gaussian_blur2d(impulse, (5, 5), (1.0, 1.0))
    gradient = kornia.filters.spatial_gradient(smooth)[0, 0]  # (2, side, side)
    responses = torch.cat([smooth[0], gradient])  # (3, side, side), centred on the impulse
    window = slice(_WINDOW, 3 * _WINDOW + 1)
    return responses[:, window, window].flip(-1, -2)  # response at p of a pixel at q is weight(q - p) flipped


_SMOOTHING_WEIGHTS = _smoothing_weights()


def contour_geometry(masks: Tensor, index: Tensor) -> tuple[Tensor, Tensor]:
    """Outward 2D normals and sub-pixel edge offsets of silhouettes at flat pixel indices, computed there only.

    masks: (N, H, W) bool; index: (N, M) long into H * W. Returns normals (N, M, 2) float64 unit (du, dv)
    pointing out of the silhouette (zero where undefined) and edge_offset (N, M) float64: pixels from the
    pixel centre along the normal to the sub-pixel edge, where the Gaussian-smoothed mask crosses 1/2
    (first order; about 0.5 on a straight edge; clamped to [0, 1.5]). The scene's edges are located to
    sub-pixel precision too, so a half-pixel offset would bias the depth. The border is replicated.
    """
    n, width = len(masks), masks.shape[-1]
    padded = F.pad(masks[:, None].float(), (_WINDOW,) * 4, mode="replicate")[:, 0]  # (N, H + 6, W + 6)
    steps = torch.arange(-_WINDOW, _WINDOW + 1)
    rows = (index // width + _WINDOW)[..., None, None] + steps[:, None]  # (N, M, 7, 1)
    cols = (index % width + _WINDOW)[..., None, None] + steps[None, :]  # (N, M, 1, 7)
    batch = torch.arange(n)[:, None, None, None]
    windows = padded[batch, rows, cols]  # (N, M, 7, 7)
    smooth, du, dv = torch.einsum("nmij,cij->cnm", windows, _SMOOTHING_WEIGHTS).double()
    length = torch.hypot(du, dv).clamp(min=1e-6)  # the gradient points into the silhouette
    edge_offset = ((smooth - 0.5) / length).clamp(0.0, 1.5)
    return -torch.stack([du, dv], -1) / length[..., None], edge_offset


def sample_pixels(mask: Tensor, n_points: int, generator: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
    """Up to ``n_points`` random pixels of each mask, all masks at once.

    mask: (N, H, W) bool. Returns uv (N, M, 2) float64 (column, row), flat indices (N, M) long into H * W
    and valid (N, M) bool (False where a mask has fewer than M pixels); M = min(n_points, H * W).
    """
    n, height, width = mask.shape
    scores = torch.rand(n, height * width, generator=generator)
    scores = torch.where(mask.reshape(n, -1), scores, -1.0)
    top, index = scores.topk(min(n_points, height * width), dim=1)
    uv = torch.stack([index % width, index // width], dim=-1).double()
    return uv, index, top >= 0


def lift_to_model(uv: Tensor, depth: Tensor, K: Tensor, R: Tensor, t: Tensor) -> Tensor:
    """Model-frame points (N, M, 3) of pixels uv (N, M, 2) at camera depths (N, M) under poses R, t."""
    points_cam = backproject_points(uv, depth, K)
    return (points_cam - t[:, None, :]) @ R  # R^T (x - t), row-vector form


def apply_pose_update(R: Tensor, t: Tensor, delta: Tensor) -> tuple[Tensor, Tensor]:
    """``R' = exp(omega) R``, ``t' = t + v`` for delta = (omega, v) (N, 6); see the module docstring.

    The so(3) exponential is ``torch.linalg.matrix_exp`` of the skew matrix: exact, smooth at 0 (autograd
    differentiates it there) and cheaper under forward-mode AD than a branched Rodrigues formula.
    """
    return torch.linalg.matrix_exp(vector_to_skew_symmetric_matrix(delta[:, :3])) @ R, t + delta[:, 3:]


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


def contour_samples(
    renders: HypothesisRenders, K: Tensor, R: Tensor, t: Tensor, n_points: int, generator: torch.Generator
) -> tuple[Tensor, Tensor, Tensor]:
    """Up to ``n_points`` silhouette contour points of each render, lifted onto the model surface.

    Returns X (N, M, 3) model points at the sub-pixel edge, tips (N, M, 3) model points one pixel along the
    outward normal at the same depth, and valid (N, M) bool (False for padding).
    """
    uv, index, valid = sample_pixels(contour_mask(renders.masks), n_points, generator)
    normal, offset = contour_geometry(renders.masks, index)
    depth = renders.depth.reshape(len(index), -1).gather(1, index).double()
    valid &= depth > 0
    depth = torch.where(valid, depth, 1.0)  # padding gets a finite, unused point
    edge_uv = uv + offset[..., None] * normal
    return lift_to_model(edge_uv, depth, K, R, t), lift_to_model(edge_uv + normal, depth, K, R, t), valid
