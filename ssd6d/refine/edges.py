"""Scene edges of an RGB image and the 1D search for edges along contour normals.

Conventions: image (3, H, W) float RGB in [0, 1]; pixel coordinates ``(u, v) = (column, row)`` with
integer pixel centres; directions are unit ``(du, dv)`` vectors.

Edges are colour gradients (Kornia Sobel on a Gaussian-smoothed image): at every pixel the channel with
the largest gradient magnitude gives magnitude and orientation, so an object that differs from its
background in hue but not in brightness still has edges. Non-maximum suppression happens along each
search line (the 1D version of Canny's), so no hysteresis pass over the whole image is needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import kornia
import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass
class EdgeMap:
    """magnitude: (H, W) float32 gradient magnitude per pixel (intensity units per pixel);
    direction: (2, H, W) float32 unit gradient direction (du, dv), zero where the magnitude is zero."""

    magnitude: Tensor
    direction: Tensor


# Kornia's normalised Sobel kernels (d/du, d/dv), applied as one grouped convolution: the same numbers as
# kornia.filters.spatial_gradient, 4x faster on a 640 x 480 image on one CPU thread.
_SOBEL = kornia.filters.get_spatial_gradient_kernel2d("sobel", 1)
_SOBEL = _SOBEL / _SOBEL.abs().sum((-1, -2), keepdim=True)


def normalised_sobel(images: Tensor) -> Tensor:
    """``kornia.filters.spatial_gradient(images)`` (B, C, 2, H, W) of images (B, C, H, W), border replicated."""
    b, c, height, width = images.shape
    weight = _SOBEL.to(images.dtype)[:, None].repeat(c, 1, 1, 1)  # (2C, 1, 3, 3)
    padded = torch.nn.functional.pad(images, (1, 1, 1, 1), mode="replicate")
    return torch.nn.functional.conv2d(padded, weight, groups=c).view(b, c, 2, height, width)


def image_edges(image: Tensor, sigma: float = 1.0) -> EdgeMap:
    """Colour gradient of image (3, H, W): the strongest channel's Sobel gradient after Gaussian smoothing.

    A step of contrast c between flat regions peaks at about ``c / (sqrt(2 pi) sigma')`` with
    ``sigma'^2 = sigma^2 + 1/2`` (Sobel adds some smoothing): ~0.33 c for sigma = 1.
    """
    size = 2 * int(3 * sigma) + 1
    smooth = kornia.filters.gaussian_blur2d(
        image[None], (size, size), (sigma, sigma), border_type="replicate"
    )
    gradient = normalised_sobel(smooth)[0]  # (3, 2, H, W)
    magnitude = torch.hypot(gradient[:, 0], gradient[:, 1])  # (3, H, W)
    magnitude, best = magnitude.max(dim=0, keepdim=True)  # (1, H, W) each; argmax over dim 0 is 15x slower
    magnitude = magnitude[0]
    picked = gradient.gather(0, best[:, None].expand(1, 2, *best.shape[1:]))[0]  # (2, H, W)
    return EdgeMap(magnitude, picked / magnitude.clamp(min=1e-12))


def sample_edge_map(edges: EdgeMap, uv: Tensor) -> tuple[Tensor, Tensor]:
    """Bilinear magnitude (...) and direction (..., 2) of the edge map at pixels uv (..., 2); zero outside
    the image. The direction is renormalised after interpolation."""
    height, width = edges.magnitude.shape
    maps = torch.cat([edges.magnitude[None], edges.direction])[None]  # (1, 3, H, W)
    scale = torch.tensor([2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)], dtype=uv.dtype)
    grid = (uv * scale - 1.0).reshape(1, 1, -1, 2).float()
    values = F.grid_sample(maps, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    values = values[0, :, 0].T.reshape(*uv.shape[:-1], 3)
    length = torch.hypot(values[..., 1], values[..., 2]).clamp(min=1e-12)  # cheaper than a 2-vector norm
    return values[..., 0], values[..., 1:] / length[..., None]


def search_along_normals(
    edges: EdgeMap,
    uv: Tensor,
    normals: Tensor,
    valid: Tensor,
    radius: int,
    min_magnitude: float,
    min_abs_cos: float,
) -> tuple[Tensor, Tensor]:
    """For each contour point, the nearest scene edge along its normal.

    uv: (N, M, 2) projected contour points; normals: (N, M, 2) unit 2D normals; valid: (N, M) bool.
    The line ``uv + s * normal`` is sampled at integer ``s`` in ``[-radius, radius]`` (all points and
    offsets in one ``grid_sample``). A sample is an edge when its magnitude is at least
    ``min_magnitude``, is a local maximum along the line (1D non-maximum suppression), and its gradient
    direction agrees with the normal, ``|cos| >= min_abs_cos`` (either contrast polarity). The match is
    the edge with the smallest ``|s|``, the stronger one on a tie, located to sub-pixel precision by a
    parabola through its magnitude and its two neighbours'.

    Returns offset (N, M) float64 (``s`` of the match, 0 where none) and found (N, M) bool.
    """
    # float32 along the lines: sampling positions need no more, and the (N, M, S) arrays are the cost here
    steps = torch.arange(-radius, radius + 1, dtype=torch.float32)  # (S,)
    normals32 = normals.float()
    line = uv.float()[..., None, :] + steps[:, None] * normals32[..., None, :]  # (N, M, S, 2)
    magnitude, direction = sample_edge_map(edges, line)
    abs_cos = (direction * normals32[..., None, :]).sum(-1).abs()
    padded = F.pad(magnitude, (1, 1), value=0.0)
    local_max = (magnitude >= padded[..., :-2]) & (magnitude >= padded[..., 2:])
    is_edge = (magnitude >= min_magnitude) & local_max & (abs_cos >= min_abs_cos) & valid[..., None]
    # Rank candidates by |s| first, magnitude second (magnitude / (1 + max) < 1 never beats one pixel).
    rank = steps.abs() - magnitude / (1.0 + magnitude.max())
    rank = torch.where(is_edge, rank, torch.inf)
    best = rank.argmin(dim=-1, keepdim=True)
    found = is_edge.any(dim=-1)
    # Sub-pixel peak: the vertex of the parabola through the magnitudes at best - 1, best, best + 1.
    below, peak, above = (padded.gather(-1, best + k)[..., 0].double() for k in (0, 1, 2))
    curvature = below - 2 * peak + above
    shift = torch.where(curvature < 0, 0.5 * (below - above) / curvature.clamp(max=-1e-12), 0.0).clamp(
        -0.5, 0.5
    )
    offset = torch.where(found, steps.double()[best[..., 0]] + shift, 0.0)
    return offset, found
