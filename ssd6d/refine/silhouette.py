"""Silhouette contours of rendered hypotheses (``ssd6d.refine.hypotheses.HypothesisRenders``): contour pixels,
their outward normals and sub-pixel edge offsets, random pixel sampling, and lifting pixels onto the model
surface. The contour templates (``ssd6d.refine.templates``) are made of them.

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera with pixel centres at integer coordinates;
``(u, v) = (column, row)``; ``K`` (3, 3); masks (N, H, W) bool; poses float64 ``R: (N, 3, 3)``, ``t: (N, 3)``.
"""

from __future__ import annotations

import kornia
import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from torch import Tensor

from ssd6d.geometry.camera import backproject_points
from ssd6d.refine.hypotheses import HypothesisRenders


def contour_mask(masks: Tensor) -> Tensor:
    """Inner contour pixels (N, H, W) bool of silhouettes (N, H, W) bool: silhouette pixels with a 4-neighbour
    outside it. The image border is not a contour (the object continues beyond it): outside counts as inside."""
    inside = F.pad(masks[:, None].float(), (1, 1, 1, 1), value=1.0)[:, 0] > 0.5
    eroded = inside[:, :-2, 1:-1] & inside[:, 2:, 1:-1] & inside[:, 1:-1, :-2] & inside[:, 1:-1, 2:]
    return masks & ~eroded


def with_small_holes_filled(masks: Tensor, max_share: float) -> Tensor:
    """Silhouettes (N, H, W) bool with each hole (background enclosed by the silhouette) whose area is under
    ``max_share`` of its silhouette's (holes included) filled in; 0 fills none, 1 every one."""
    if max_share <= 0 or len(masks) == 0:
        return masks
    per_view = np.zeros((3, 3, 3), dtype=bool)
    per_view[1] = ndimage.generate_binary_structure(2, 1)  # 4-connected within a view, never across views
    padded = np.pad(masks.numpy(), ((1, 1), (0, 0), (0, 0)))  # else the first and last views are all border
    filled = torch.from_numpy(ndimage.binary_fill_holes(padded, structure=per_view)[1:-1])
    holes, count = ndimage.label((filled & ~masks).numpy(), structure=per_view)
    if count == 0:
        return masks
    holes = torch.from_numpy(holes).flatten(1)  # (N, H * W): each pixel's hole label, 0 off the holes
    area = torch.bincount(holes.flatten(), minlength=count + 1)  # a hole lies in one view: compare per pixel
    small = (holes > 0) & (area[holes] < max_share * filled.flatten(1).sum(1, keepdim=True))
    return masks | small.reshape(masks.shape)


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
