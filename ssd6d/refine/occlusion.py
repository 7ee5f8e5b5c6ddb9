"""Where other detections hide an object: image regions whose edges say nothing of its outline.

In a cluttered image a partly hidden object's outline runs, where it is hidden, over its occluder: those contour
points meet the occluder's edges, which pull the refinement and score wrong poses as well as right ones. Once
every detection has a chosen pose, each one's silhouette is known (its template's visible surface and contour
points, splatted and closed); a detection's contour points that fall inside the silhouette of another detection nearer
to the camera are left out of its refinement and verification (``Hidden``).

Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, pixels; see ``hypotheses``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from ssd6d.geometry.camera import MIN_Z, transform_points
from ssd6d.refine.contour import pinhole, points_in_image
from ssd6d.refine.templates import Templates


class Hidden(NamedTuple):
    """Regions hidden from each hypothesis: masks (D, H, W) bool, one per detection, and owner (N,) long, the
    mask of each of the N hypotheses."""

    masks: Tensor
    owner: Tensor

    def at(self, uv: Tensor) -> Tensor:
        """(N, M) bool: whether each hypothesis's pixels uv (N, M, 2) (nearest pixel) lie in its mask."""
        height, width = self.masks.shape[1:]
        u = uv[..., 0].round().long().clamp(0, width - 1)
        v = uv[..., 1].round().long().clamp(0, height - 1)
        return self.masks.reshape(len(self.masks), -1)[self.owner[:, None], v * width + u]


def _projected(R: Tensor, t: Tensor, X: Tensor, valid: Tensor, K: Tensor,
               image_size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """Pixels uv (N, M, 2) of model points X (N, M, 3) under poses R, t, and whether each counts (valid, in front
    of the camera and inside the image)."""
    p = transform_points(R.double(), t.double(), X)
    uv = pinhole(p, K)
    return uv, points_in_image(uv, valid & (p[..., 2] > MIN_Z), image_size)


def silhouettes(templates: Templates, obj_ids: Sequence[int], R: Tensor, t: Tensor, K: Tensor,
                image_size: tuple[int, int], closing: float = 1.0) -> Tensor:
    """(N, H, W) bool silhouettes of poses R (N, 3, 3), t (N, 3): each template's visible surface and contour
    points splatted and closed (dilated then eroded) by ``closing`` times their mean spacing in the image."""
    height, width = image_size
    # the visible surface points fill the inside; the contour points (at the sub-pixel outline) its rim
    surface, _, surface_valid = templates.surface(obj_ids, R, t)
    contour, _, contour_valid = templates.contour(obj_ids, R, t)
    uv, inside = _projected(R, t, torch.cat([surface, contour], 1), torch.cat([surface_valid, contour_valid], 1), K,
                            image_size)
    pixel = uv.round().long()
    masks = torch.zeros(len(R), height * width)
    rows = torch.arange(len(R))[:, None].expand_as(inside)
    masks[rows[inside], (pixel[..., 1] * width + pixel[..., 0])[inside]] = 1.0
    masks = masks.reshape(len(R), 1, height, width)
    out = torch.zeros(len(R), height, width, dtype=torch.bool)
    # the points' spacing sets each closing's size: a few sizes for all detections, one pooling per size
    count = inside[:, : surface.shape[1]].sum(1).clamp(min=1)  # the surface points' spacing: the gaps to fill
    lo = torch.where(inside[..., None], uv, torch.inf).amin(1)
    hi = torch.where(inside[..., None], uv, -torch.inf).amax(1)
    area = ((hi - lo).clamp(min=1).prod(1)).nan_to_num(1.0)
    radius = (closing * (area / count).sqrt()).ceil().clamp(min=1).long()
    for r in radius.unique().tolist():
        chosen = (radius == r) & (inside.sum(1) >= 3)
        if chosen.any():
            grown = F.max_pool2d(masks[chosen], 2 * r + 1, 1, r)
            out[chosen] = (-F.max_pool2d(-grown, 2 * r + 1, 1, r))[:, 0] > 0
    return out


def occluders(z: Tensor, scores: Tensor, min_score: float, depth_margin: float) -> Tensor:
    """(D, D) bool: whether detection j (column) may hide detection i (row): scored at least ``min_score`` and
    nearer than i by more than ``depth_margin`` of i's depth (z (D,) of their chosen poses)."""
    nearer = z[None, :] < z[:, None] * (1.0 - depth_margin)
    return nearer & (scores[None, :] >= min_score) & ~torch.eye(len(z), dtype=torch.bool)


def hidden_regions(templates: Templates, obj_ids: Sequence[int], R: Tensor, t: Tensor, scores: Tensor, K: Tensor,
                   image_size: tuple[int, int], min_score: float, depth_margin: float, max_cover: float = 1.0,
                   closing: float = 1.0) -> Tensor:
    """(D, H, W) bool: for each of D detections with chosen poses R (D, 3, 3), t (D, 3) and detection scores
    (D,), the union of the silhouettes of the detections that may hide it (``occluders``), but for those that
    cover more than ``max_cover`` of its own silhouette: most likely two detections of one thing."""
    masks = silhouettes(templates, obj_ids, R, t, K, image_size, closing)
    flat = masks.reshape(len(masks), -1).float()
    cover = (flat @ flat.T) / flat.sum(1, keepdim=True).clamp(min=1)  # (i, j): the share of i's that j covers
    hides = occluders(t[:, 2].double(), scores.double(), min_score, depth_margin) & (cover <= max_cover)
    union = hides.float() @ flat
    return (union > 0).reshape(masks.shape)


def hidden_share(templates: Templates, obj_ids: Sequence[int], R: Tensor, t: Tensor, K: Tensor,
                 hidden: Tensor) -> Tensor:
    """(N,) float64: the share of each pose's contour points in the image that lie in its ``hidden`` (N, H, W)."""
    X, _, valid = templates.contour(obj_ids, R, t)
    uv, inside = _projected(R, t, X, valid, K, tuple(hidden.shape[1:]))
    covered = Hidden(hidden, torch.arange(len(R))).at(uv) & inside
    return covered.sum(1).double() / inside.sum(1).clamp(min=1)
