"""Verification scores of pose hypotheses: how well a hypothesis explains the image.

Both score each hypothesis's nearest view template (``templates``) under its pose, so nothing is rendered:
- RGB: at every contour point that projects into the image, ``|cos|`` of the angle between the contour's
  2D normal and the scene's gradient direction (bilinear at the projected sub-pixel edge; raised to
  ``cos_power``, 1 by default), times the scene gradient magnitude saturated at ``full_magnitude``
  (``min(m / full_magnitude, 1)``); the score is the mean over those points (with ``interior_weight`` > 0,
  the template's interior edge points count too, each that weight against a contour point's 1). Weighting by
  magnitude makes a contour on flat background score ~0, and on textured background, whose edges are strong
  but randomly oriented, the mean ``|cos|`` is ~2/pi = 0.64 instead of ~1 on the true outline.
- RGB-D: over the visible surface points that project into the image, the mean ``|n_model . n_scene|`` of
  the rotated template normal and the scene depth map's normal, counting 0 where the scene depth is
  missing or differs from the point's depth by more than ``max_depth_gap`` (a hypothesis floating in front
  of a wall of the same orientation must not score 1); points on depth discontinuities of the scene (no
  reliable normal) are left out.

Both are in [0, 1] (higher is better), 0 for a hypothesis with no point inside the image.
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera; see ``hypotheses``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor

from ssd6d.geometry.camera import MIN_Z, transform_points
from ssd6d.refine.config import VerifyConfig
from ssd6d.refine.contour import pinhole, points_in_image
from ssd6d.refine.edges import EdgeMap, image_edges, sample_edge_map
from ssd6d.refine.hypotheses import check_depth, check_hypotheses, check_image
from ssd6d.refine.icp import pixel_index, scene_surface
from ssd6d.refine.templates import Templates

if TYPE_CHECKING:  # occlusion builds on this module's projections
    from ssd6d.refine.occlusion import Hidden


def _masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    """Mean (N,) float64 of values (N, M) over mask (N, M) bool; 0 for an empty mask."""
    return (values.double() * mask).sum(1) / mask.sum(1).clamp(min=1)


def _edge_agreement(rotated: Tensor, rotated_tips: Tensor, valid: Tensor, moved: Tensor, K: Tensor,
                    edges: EdgeMap, config: VerifyConfig, hidden: Hidden | None = None) -> tuple[Tensor, Tensor]:
    """Per point (N, M), float64 ``|cos|`` x saturated magnitude of the scene's edge at model points already
    rotated into the camera frame (their tips too) and moved by ``moved`` (N, 1, 3), and whether it counts
    (bool: valid, in front of the camera, inside the image and not where ``hidden`` says it is hidden)."""
    points = rotated + moved
    uv, tip_uv = pinhole(points, K), pinhole(rotated_tips + moved, K)
    normals = F.normalize(tip_uv - uv, dim=-1, eps=1e-12)
    inside = points_in_image(uv, valid & (points[..., 2] > MIN_Z), edges.magnitude.shape)
    if hidden is not None:
        inside &= ~hidden.at(uv)
    magnitude, direction = sample_edge_map(edges, uv)
    abs_cos = (direction.double() * normals).sum(-1).abs() ** config.cos_power
    strength = (magnitude.double() / config.full_magnitude).clamp(max=1.0)
    return abs_cos * strength, inside


def verify_rgb(
    image: Tensor,
    K: Tensor,
    R: Tensor,
    t: Tensor,
    obj_ids: Sequence[int],
    templates: Templates,
    config: VerifyConfig = VerifyConfig(),
    edges: EdgeMap | None = None,
    edge_sigma: float = 1.0,
    depth_factors: Tensor | None = None,
    hidden: Hidden | None = None,
) -> Tensor:
    """RGB contour-orientation score (N,) float64 in [0, 1] of hypotheses R (N, 3, 3), t (N, 3) in image
    (3, H, W); see the module docstring. edges: precomputed ``image_edges(image, edge_sigma)``.
    depth_factors: (F,) scores (F, N) of each hypothesis with t scaled by each factor instead: moving along
    its ray keeps the direction it is seen from, so its template and rotated points are gathered once.
    hidden: regions hidden from each hypothesis (``occlusion.Hidden``); points there do not count."""
    image = check_image(image)
    image_size = tuple(image.shape[1:])
    K, R, t, obj_ids = check_hypotheses(K, R, t, obj_ids, image_size)
    factors = torch.ones(1, dtype=torch.float64) if depth_factors is None else torch.as_tensor(depth_factors)
    if not obj_ids:
        return torch.zeros(0 if depth_factors is None else (len(factors), 0), dtype=torch.float64)
    edges = edges if edges is not None else image_edges(image, edge_sigma)
    point_sets = [(templates.contour(obj_ids, R, t), 1.0)]
    if config.interior_weight > 0:
        point_sets.append((templates.interior(obj_ids, R, t), config.interior_weight))
    rotated = [(X @ R.transpose(1, 2), tips @ R.transpose(1, 2), valid, weight)
               for (X, tips, valid), weight in point_sets]
    scores = []
    for factor in factors.tolist():
        total, count = torch.zeros(len(R), dtype=torch.float64), torch.zeros(len(R), dtype=torch.float64)
        for points, tips, valid, weight in rotated:
            agreement, inside = _edge_agreement(points, tips, valid, t[:, None, :] * factor, K, edges, config,
                                             hidden)
            total = total + weight * (agreement * inside).sum(1)
            count = count + weight * inside.sum(1)
        scores.append(total / count.clamp(min=1e-12))  # 0 where no point counts
    return scores[0] if depth_factors is None else torch.stack(scores)


def verify_rgbd(
    depth: Tensor,
    K: Tensor,
    R: Tensor,
    t: Tensor,
    obj_ids: Sequence[int],
    templates: Templates,
    config: VerifyConfig = VerifyConfig(),
    max_depth_jump: float = 0.01,
    scene: tuple[Tensor, Tensor, Tensor] | None = None,
) -> Tensor:
    """RGB-D normal-agreement score (N,) float64 in [0, 1] of hypotheses R (N, 3, 3), t (N, 3) against the
    depth map (H, W) (metres, 0 = missing); see the module docstring. max_depth_jump: ``depth_surface``;
    scene: precomputed ``icp.scene_surface(depth, K, max_depth_jump)``."""
    depth = check_depth(depth)
    K, R, t, obj_ids = check_hypotheses(K, R, t, obj_ids, tuple(depth.shape))
    if not obj_ids:
        return torch.zeros(0, dtype=torch.float64)
    _, scene_normals, scene_valid = scene or scene_surface(depth, K, max_depth_jump)
    X, normals, valid = templates.surface(obj_ids, R, t)
    p = transform_points(R, t, X)
    pixel, inside = pixel_index(p, K, *depth.shape)
    agreement = ((normals @ R.transpose(1, 2)) * scene_normals[pixel]).sum(-1).abs()
    scene_depth = depth.reshape(-1)[pixel].double()
    close = (p[..., 2] - scene_depth).abs() < config.max_depth_gap
    # A point on a measured pixel without a reliable normal sits at a depth discontinuity of the scene (its
    # own outline, most often): it says nothing either way and is left out; missing depth counts as 0.
    at_discontinuity = (scene_depth > 0) & ~scene_valid[pixel]
    return _masked_mean(agreement * (scene_valid[pixel] & close), valid & inside & ~at_discontinuity)
