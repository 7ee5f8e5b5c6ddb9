"""RGB pose refinement by aligning the silhouette contour with scene edges.

Each hypothesis takes the contour points of its nearest view template (``templates``: model points ``X_i``
on the silhouette, each with a second point one pixel along the outward 2D normal at the same depth, so
that the normal re-projects as the pose moves). Each round projects them, searches each normal line for the
nearest scene edge with a matching gradient orientation (``edges.search_along_normals``), and runs robust
Levenberg-Marquardt (``robust_lm``) on the signed distance from ``pi(R X_i + t)`` to its matched edge point
``y_i`` along the normal: ``r_i = n_i . (pi(R X_i + t) - y_i)``. The search constrains only the normal
direction (a contour point slides along the contour freely), so measuring the full 2D distance would add a
spurious pull along the tangent. Which surface points form the contour changes with the viewing direction,
so every round re-selects the template: no rendering at all.

Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, pixels; see ``hypotheses``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor

from ssd6d.geometry.camera import MIN_Z, transform_points
from ssd6d.refine.config import RgbRefineConfig
from ssd6d.refine.edges import EdgeMap, image_edges, search_along_normals
from ssd6d.refine.hypotheses import RefineResult, RefineStatus, check_hypotheses, check_image, reset_failed
from ssd6d.refine.robust_lm import inlier_rms, robust_lm
from ssd6d.refine.templates import Templates

if TYPE_CHECKING:  # occlusion builds on this module's projections
    from ssd6d.refine.occlusion import Hidden


def pinhole(points: Tensor, K: Tensor) -> Tensor:
    """Pixels (..., 2) of camera-frame points (..., 3) under K (3, 3), depth clamped to stay in front of the
    camera. The pinhole of ``geometry.camera.project_points`` (skew ignored), written out: it runs in every
    refinement and verification round, where Kornia's checks and wrappers cost more than the arithmetic."""
    return points[..., :2] / points[..., 2:].clamp(min=MIN_Z) * K.diagonal()[:2] + K[:2, 2]


def project_model_points(R: Tensor, t: Tensor, X: Tensor, K: Tensor) -> Tensor:
    """Pixels (N, M, 2) of model points X (N, M, 3) under K (3, 3) (``pinhole``)."""
    return pinhole(transform_points(R, t, X), K)


def _contour_residual(R: Tensor, t: Tensor, X: Tensor, focal_normal: Tensor, offset: Tensor) -> Tensor:
    """Signed pixel distances (N, M) along the normals n from the projections of X (N, M, 3) to their matched
    edges y: ``n . (f * xy / z + c - y)`` with ``focal_normal = f * n`` (N, M, 2) and ``offset = n . (c - y)``
    (N, M) precomputed (``_contour_terms``): the fewest operations inside forward-mode AD, which pays per op."""
    points = torch.baddbmm(t[:, None, :], X, R.transpose(1, 2))  # R X + t in one op
    return (points[..., :2] / points[..., 2:].clamp(min=MIN_Z) * focal_normal).sum(-1) + offset


def _contour_jacobian(R: Tensor, t: Tensor, X: Tensor, focal_normal: Tensor,
                      offset: Tensor) -> tuple[Tensor, Tensor]:
    """``_contour_residual`` (N, M) and its Jacobian (N, M, 6) with respect to the pose update (omega, v) at
    zero (``robust_lm``'s ``jacobian_fn``), written out: with q = R X and p = q + t, r = fn . (p_xy / p_z) +
    offset has gradient g = (fn / z, -fn . p_xy / z^2) in p, and p moves by omega x q + v, so dr/domega = q x g
    and dr/dv = g. Where the depth is clamped (``MIN_Z``) it has no gradient in z, as under autograd."""
    q = X @ R.transpose(1, 2)
    p = q + t[:, None, :]
    z = p[..., 2:].clamp(min=MIN_Z)
    xy = p[..., :2] / z
    gradient_xy = focal_normal / z
    gradient_z = torch.where(p[..., 2] > MIN_Z, -(gradient_xy * xy).sum(-1), 0.0)
    g = torch.cat([gradient_xy, gradient_z[..., None]], dim=-1)
    return torch.cat([torch.linalg.cross(q, g), g], dim=-1), (xy * focal_normal).sum(-1) + offset


def _contour_terms(targets: Tensor, normals: Tensor, K: Tensor) -> tuple[Tensor, Tensor]:
    """``focal_normal`` and ``offset`` of ``_contour_residual`` for edges targets (N, M, 2), normals (N, M, 2)."""
    return normals * K.diagonal()[:2], ((K[:2, 2] - targets) * normals).sum(-1)


def _schedule(start_end: tuple[float, float], index: int, count: int) -> float:
    """Geometric interpolation from start (index 0) to end (index count - 1)."""
    start, end = start_end
    return start * (end / start) ** (index / max(count - 1, 1))


def _empty_result(R: Tensor, t: Tensor) -> RefineResult:
    zeros = torch.zeros(len(R), dtype=torch.long)
    return RefineResult(R, t, zeros, zeros.clone(), torch.zeros(len(R), dtype=torch.float64))


def points_in_image(uv: Tensor, valid: Tensor, image_size: tuple[int, int]) -> Tensor:
    """valid (N, M) and inside the (H, W) image, for projected points uv (N, M, 2)."""
    height, width = image_size
    return valid & (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1)


def refine_rgb(
    image: Tensor,
    K: Tensor,
    R: Tensor,
    t: Tensor,
    obj_ids: Sequence[int],
    templates: Templates,
    config: RgbRefineConfig = RgbRefineConfig(),
    edges: EdgeMap | None = None,
    edge_sigma: float = 1.0,
    hidden: Hidden | None = None,
) -> RefineResult:
    """Refine all hypotheses of one RGB image together by contour-to-edge alignment.

    Args:
        image: (3, H, W) RGB in [0, 1]. K: (3, 3). R: (N, 3, 3), t: (N, 3) metres. obj_ids: N object ids
            of ``templates``. config: see ``RgbRefineConfig``; a hypothesis with fewer than
            ``min_correspondences`` matched points in any round is returned unchanged, flagged
            FEW_CORRESPONDENCES (OUTSIDE_IMAGE when fewer contour points than that project into the image).
        edges: precomputed ``image_edges(image, edge_sigma)`` (e.g. shared with ``verify_rgb``).
        hidden: regions hidden from each hypothesis (``occlusion.Hidden``); contour points there search no edge.
    Returns:
        RefineResult; n_correspondences and residual (pixels) of each hypothesis's last refined round.
    """
    image = check_image(image)
    image_size = tuple(image.shape[1:])
    K, R, t, obj_ids = check_hypotheses(K, R, t, obj_ids, image_size)
    if not obj_ids:
        return _empty_result(R, t)
    c = config
    edges = edges if edges is not None else image_edges(image, edge_sigma)
    R0, t0 = R, t
    n = len(obj_ids)
    status = torch.full((n,), RefineStatus.OK, dtype=torch.long)
    n_correspondences = torch.zeros(n, dtype=torch.long)
    residual = torch.zeros(n, dtype=torch.float64)
    prior = (R0, t0, torch.tensor(c.prior_sigma)) if c.prior_sigma is not None else None
    for round_index in range(c.n_rounds):
        radius = round(_schedule(c.search_radius, round_index, c.n_rounds))
        scale = _schedule(c.robust_scale, round_index, c.n_rounds)
        X, tips, point_valid = templates.contour(obj_ids, R, t)
        uv = project_model_points(R, t, X, K)
        if round_index == 0:
            inside = points_in_image(uv, point_valid & (transform_points(R, t, X)[..., 2] > MIN_Z), image_size)
            status[inside.sum(1) < c.min_correspondences] = RefineStatus.OUTSIDE_IMAGE
        active = status == RefineStatus.OK
        normals = F.normalize(project_model_points(R, t, tips, K) - uv, dim=-1, eps=1e-12)
        searched = point_valid & active[:, None]
        if hidden is not None:
            searched &= ~hidden.at(uv)
        offset, found = search_along_normals(edges, uv, normals, searched, radius, c.min_magnitude, c.min_abs_cos)
        count = found.sum(1)
        status[active & (count < c.min_correspondences)] = RefineStatus.FEW_CORRESPONDENCES
        active = status == RefineStatus.OK
        found &= active[:, None]
        targets = uv + offset[..., None] * normals
        data = (X, *_contour_terms(targets, normals, K))
        R, t, r = robust_lm(_contour_residual, R, t, data, found, scale, c.n_iters, prior=prior,
                            jacobian_fn=_contour_jacobian)
        n_correspondences = torch.where(active, count, n_correspondences)
        residual = torch.where(active, inlier_rms(r, found, scale), residual)
    R, t = reset_failed(R, t, R0, t0, status)
    return RefineResult(R, t, status, n_correspondences, residual)
