"""RGB-D pose refinement: projective point-to-plane ICP against the scene depth map.

Model points come from each hypothesis's rendered depth (its visible surface, lifted into the model frame);
each iteration transforms them with the current pose and projects them into the scene depth map, whose
back-projected point ``q`` and normal ``n`` at that pixel are the correspondence (no nearest-neighbour
search). Correspondences whose depth differs from the scene's by more than a gap are rejected, so an
occluder in front of the object (much nearer than the model point) or a hole in the depth does not pull
the pose; the gap shrinks geometrically over the iterations. The point-to-plane error
``r = n . (R X + t - q)`` is linearised in the update ``(omega, v)`` of ``pose_update.apply_pose_update``,
``r' ~ r + omega . ((p - t) x n) + n . v``, and the 6x6 normal equations of all hypotheses are solved in
one batched ``torch.linalg.solve``. The model points are the visible surface samples of each hypothesis's
nearest view template (``templates``), re-selected every round as the visible surface changes with the pose.

Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera; depth (H, W) camera z, 0 = no measurement.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import kornia
import torch
from torch import Tensor

from ssd6d.geometry.camera import MIN_Z, project_points, transform_points
from ssd6d.refine.config import RgbdRefineConfig
from ssd6d.refine.hypotheses import RefineResult, RefineStatus, check_depth, check_hypotheses, reset_failed
from ssd6d.refine.pose_update import apply_pose_update
from ssd6d.refine.robust_lm import RIDGE
from ssd6d.refine.templates import Templates


@dataclass
class DepthSurface:
    """Back-projected depth maps. points: (B, H, W, 3) camera frame, metres; normals: (B, H, W, 3) unit;
    valid: (B, H, W) bool, where the normal's 3x3 finite-difference support is all measured, inside the
    image and free of depth discontinuities."""

    points: Tensor
    normals: Tensor
    valid: Tensor


def depth_surface(
    depth: Tensor, K: Tensor, max_depth_jump: float = 0.01, normal_sigma: float = 0.0
) -> DepthSurface:
    """Points and normals (Kornia back-projection + Sobel finite differences) of depth maps (B, H, W).

    max_depth_jump: metres; a 3x3 neighbourhood whose depth range exceeds it straddles an occlusion
    boundary, and its normal is not trusted. normal_sigma: pixels; the normals come from the depth
    smoothed by a Gaussian of this size over the measured pixels only (normalised convolution), since
    sensor noise of a millimetre is already a large slope between neighbouring pixels. 0 = no smoothing.
    """
    d = depth[:, None].float()
    camera = K.float()[None].expand(len(depth), 3, 3)
    kernel = torch.ones(3, 3)
    has_depth = (d > 0).float()
    # Outside the image counts as unmeasured: Kornia's Sobel replicates the border, which skews normals there.
    measured = (
        kornia.morphology.erosion(has_depth, kernel, border_type="constant", border_value=0.0)[:, 0] > 0.5
    )
    depth_range = kornia.morphology.dilation(d, kernel) - kornia.morphology.erosion(d, kernel)
    smooth = d
    if normal_sigma > 0:
        size = 2 * int(3 * normal_sigma) + 1
        blur = lambda x: kornia.filters.gaussian_blur2d(x, (size, size), (normal_sigma, normal_sigma))
        smooth = torch.where(has_depth > 0, blur(d * has_depth) / blur(has_depth).clamp(min=1e-6), 0.0)
    points = kornia.geometry.depth.depth_to_3d_v2(depth.float(), camera).double()
    normals = kornia.geometry.depth.depth_to_normals(smooth, camera).permute(0, 2, 3, 1).double()
    valid = measured & (depth_range[:, 0] < max_depth_jump) & torch.isfinite(normals).all(-1)
    return DepthSurface(points, torch.nan_to_num(normals), valid)


def pixel_index(p: Tensor, K: Tensor, height: int, width: int) -> tuple[Tensor, Tensor]:
    """Nearest pixel (flat index (N, M)) of camera points p (N, M, 3) and whether it is in the image."""
    in_front = p[..., 2] > MIN_Z
    p = torch.cat([p[..., :2], p[..., 2:].clamp(min=MIN_Z)], dim=-1)
    uv = project_points(p, K).round()
    inside = in_front & (uv[..., 0] >= 0) & (uv[..., 0] < width) & (uv[..., 1] >= 0) & (uv[..., 1] < height)
    u = uv[..., 0].clamp(0, width - 1).long()
    v = uv[..., 1].clamp(0, height - 1).long()
    return v * width + u, inside


def point_to_plane_step(p: Tensor, q: Tensor, n: Tensor, t: Tensor, weight: Tensor) -> Tensor:
    """The linearised least-squares update (N, 6) = (omega, v) for camera points p (N, M, 3) matched to
    scene points q (N, M, 3) with normals n (N, M, 3), rotating about t (N, 3); weight (N, M) (0 rejects)."""
    r = ((p - q) * n).sum(-1)
    J = torch.cat([torch.linalg.cross(p - t[:, None, :], n, dim=-1), n], dim=-1)  # (N, M, 6)
    A = torch.einsum("nmi,nm,nmj->nij", J, weight, J)
    b = torch.einsum("nmi,nm->ni", J, weight * r)
    ridge = RIDGE * A.diagonal(dim1=1, dim2=2).mean(1) + 1e-30
    return -torch.linalg.solve(A + ridge[:, None, None] * torch.eye(6, dtype=A.dtype), b)


def scene_surface(depth: Tensor, K: Tensor, max_depth_jump: float) -> tuple[Tensor, Tensor, Tensor]:
    """The scene's points (H * W, 3), normals (H * W, 3) and valid (H * W,) from its depth map (H, W)."""
    surface = depth_surface(depth[None], K, max_depth_jump)
    return surface.points[0].reshape(-1, 3), surface.normals[0].reshape(-1, 3), surface.valid[0].reshape(-1)


def refine_rgbd(
    depth: Tensor,
    K: Tensor,
    R: Tensor,
    t: Tensor,
    obj_ids: Sequence[int],
    templates: Templates,
    config: RgbdRefineConfig = RgbdRefineConfig(),
    max_depth_jump: float = 0.01,
    scene: tuple[Tensor, Tensor, Tensor] | None = None,
) -> RefineResult:
    """Refine all hypotheses of one depth image together by projective point-to-plane ICP.

    Args:
        depth: (H, W) metres, 0 = no measurement. K: (3, 3). R: (N, 3, 3), t: (N, 3) metres.
        obj_ids: N object ids of ``templates``. config: see ``RgbdRefineConfig``; a hypothesis with fewer
            than ``min_correspondences`` kept correspondences in any iteration stops and is returned
            unchanged, flagged FEW_CORRESPONDENCES (OUTSIDE_IMAGE when fewer of its points than that project
            into the image at the start). max_depth_jump: see ``depth_surface``.
        scene: precomputed ``scene_surface(depth, K, max_depth_jump)`` (e.g. shared with ``verify_rgbd``).
    Returns:
        RefineResult; residual is the RMS point-to-plane distance (metres) of the last iteration's
        correspondences.
    """
    depth = check_depth(depth)
    K, R, t, obj_ids = check_hypotheses(K, R, t, obj_ids, tuple(depth.shape))
    c = config
    n = len(obj_ids)
    status = torch.full((n,), RefineStatus.OK, dtype=torch.long)
    n_correspondences = torch.zeros(n, dtype=torch.long)
    residual = torch.zeros(n, dtype=torch.float64)
    if n == 0:
        return RefineResult(R, t, status, n_correspondences, residual)
    height, width = depth.shape
    scene_points, scene_normals, scene_valid = scene or scene_surface(depth, K, max_depth_jump)
    R0, t0 = R, t
    total = c.n_rounds * c.n_iters
    for step in range(total):
        if step % c.n_iters == 0:
            X, _, point_valid = templates.surface(obj_ids, R, t)
        gap = c.depth_gap[0] * (c.depth_gap[1] / c.depth_gap[0]) ** (step / max(total - 1, 1))
        p = transform_points(R, t, X)
        pixel, inside = pixel_index(p, K, height, width)
        if step == 0:
            status[(point_valid & inside).sum(1) < c.min_correspondences] = RefineStatus.OUTSIDE_IMAGE
        q, normal = scene_points[pixel], scene_normals[pixel]
        kept = point_valid & inside & scene_valid[pixel] & ((p[..., 2] - q[..., 2]).abs() < gap)
        count = kept.sum(1)
        status[(status == RefineStatus.OK) & (count < c.min_correspondences)] = RefineStatus.FEW_CORRESPONDENCES
        active = status == RefineStatus.OK
        kept &= active[:, None]
        R, t = apply_pose_update(R, t, point_to_plane_step(p, q, normal, t, kept.double()))
        r = ((p - q) * normal).sum(-1)
        n_correspondences = torch.where(active, count, n_correspondences)
        rms = torch.sqrt((r.square() * kept).sum(1) / count.clamp(min=1))
        residual = torch.where(active, rms, residual)
    R, t = reset_failed(R, t, R0, t0, status)
    return RefineResult(R, t, status, n_correspondences, residual)
