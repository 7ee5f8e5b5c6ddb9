"""BOP'19 pose errors: VSD, MSSD, MSPD and the symmetry transformations they minimise over.

Definitions follow the BOP toolkit (bop_toolkit_lib/pose_error.py, visibility.py, misc.py); the numbers are the
toolkit's:
- VSD: step cost, misalignment tolerances tau = 0.05..0.5 x diameter, visibility tolerance delta = 15 mm,
  'bop19' visibility (pixels without scene depth count as visible), computed on distance (not depth) images.
- MSSD: min over symmetry transformations of the max vertex distance; MSPD: same in pixels after projection.
  Continuous symmetries are discretised so that the farthest vertex moves at most 1 % of the diameter
  per step (``ceil(pi / 0.01) = 315`` rotations), and combined with every discrete one (identity included).

How the errors become recalls (matching, valid ground truth, thresholds): ``ssd6d.eval.bop``.

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera; estimates before ground truth in signatures;
depth maps (H, W) in metres with 0 = no measurement. Known deviations from the toolkit: no bounding-sphere
shortcuts (errors are computed exactly), and Kornia's projection ignores the skew entry K[0, 1] (zero for all
BOP datasets).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import torch
from kornia.geometry.camera import project_points
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from ssd6d.eval.pose import as_float64, broadcast_pose_pair, model_points

# Same float values as the toolkit's np.arange calls (matters only for errors exactly on a threshold).
VSD_TAUS = np.arange(0.05, 0.51, 0.05)
VSD_DELTA = 0.015  # m
MAX_SYM_DISC_STEP = 0.01
_MAX_BLOCK_ENTRIES = 16_000_000  # float64 entries per (poses x symmetries x points x 3) block


# ----------------------------------------------------------------------------------------------------------
# Symmetries
# ----------------------------------------------------------------------------------------------------------
def record_field(item, name: str):
    """Field of a dataclass-like object or of a mapping (BOP JSON records)."""
    return item[name] if isinstance(item, Mapping) else getattr(item, name)


def symmetry_transformations(
    symmetries_discrete=None, symmetries_continuous: Sequence = (), max_sym_disc_step: float = MAX_SYM_DISC_STEP
) -> torch.Tensor:
    """All symmetry transformations of a model as (M, 4, 4) float64, identity first.

    symmetries_discrete: (S, 4, 4) model-frame transforms, translation in metres (identity is added).
    symmetries_continuous: items with ``axis`` (3,) and ``offset`` (3,) metres (mappings or objects).
    Each continuous symmetry becomes ``ceil(pi / max_sym_disc_step)`` rotations by ``2 pi i / n`` about the
    axis through the offset (``t = offset - R offset``), composed as ``T_cont @ T_disc`` for every pair.
    """
    disc = [torch.eye(4, dtype=torch.float64)]
    if symmetries_discrete is not None and np.size(symmetries_discrete) > 0:
        sym = as_float64(symmetries_discrete, "symmetries_discrete").reshape(-1, 4, 4)
        if not torch.allclose(sym[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64)):
            raise ValueError("symmetries_discrete: the last row of each 4x4 transform must be (0, 0, 0, 1)")
        disc += list(sym)
    disc = torch.stack(disc)
    if not symmetries_continuous:
        return disc
    n_steps = math.ceil(math.pi / max_sym_disc_step)
    angles = torch.arange(n_steps, dtype=torch.float64) * (2.0 * math.pi / n_steps)
    conts = []
    for sym in symmetries_continuous:
        axis = as_float64(record_field(sym, "axis"), "continuous symmetry axis").reshape(3)
        offset = as_float64(record_field(sym, "offset"), "continuous symmetry offset").reshape(3)
        if axis.norm() < 1e-12:
            raise ValueError(f"continuous symmetry axis must be non-zero, got {axis.tolist()}")
        R = axis_angle_to_rotation_matrix(angles[:, None] * (axis / axis.norm()))
        T = torch.eye(4, dtype=torch.float64).repeat(n_steps, 1, 1)
        T[:, :3, :3] = R
        T[:, :3, 3] = offset - R @ offset
        conts.append(T)
    cont = torch.cat(conts)
    return (cont[:, None] @ disc[None]).reshape(-1, 4, 4)


def _gt_poses_under_symmetries(R_gt, t_gt, symmetries) -> tuple[torch.Tensor, torch.Tensor]:
    """GT pose composed with each symmetry: R_g S_R, R_g S_t + t_g. Returns (N, M, 3, 3), (N, M, 3)."""
    S = as_float64(symmetries, "symmetries").reshape(-1, 4, 4)
    R = R_gt[:, None] @ S[None, :, :3, :3]
    t = (R_gt[:, None] @ S[None, :, :3, 3:])[..., 0] + t_gt[:, None]
    return R, t


def _blocks(n: int, per_item: int):
    step = max(1, _MAX_BLOCK_ENTRIES // max(per_item, 1))
    return (slice(s, s + step) for s in range(0, n, step))


# ----------------------------------------------------------------------------------------------------------
# MSSD, MSPD
# ----------------------------------------------------------------------------------------------------------
def mssd(R_est, t_est, R_gt, t_gt, points, symmetries) -> torch.Tensor:
    """Maximum symmetry-aware surface distance, (N,) metres.

    min over symmetries S of max over points p of ||(R_e p + t_e) - (R_g S p + t_g')||.
    symmetries: (M, 4, 4) from :func:`symmetry_transformations` (metres).
    """
    R_est, t_est, R_gt, t_gt = broadcast_pose_pair(R_est, t_est, R_gt, t_gt)
    points = model_points(points)
    R_sym, t_sym = _gt_poses_under_symmetries(R_gt, t_gt, symmetries)
    out = []
    for b in _blocks(len(R_est), R_sym.shape[1] * points.shape[0] * 3):
        # One affine map per (pose, symmetry): (R_e - R_gs) p + (t_e - t_gs); points as columns (matmul is
        # much faster than einsum here).
        diff = (R_est[b, None] - R_sym[b]) @ points.T + (t_est[b, None] - t_sym[b])[..., None]  # (n, M, 3, P)
        # sqrt is monotonic: take max/min of squared distances and one sqrt per pose at the end.
        out.append(diff.square().sum(dim=2).amax(dim=2).amin(dim=1).sqrt())
    return torch.cat(out)


def _batch_K(K, n: int) -> torch.Tensor:
    K = as_float64(K, "K")
    K = K[None] if K.ndim == 2 else K
    if K.shape[1:] != (3, 3) or K.shape[0] not in (1, n):
        raise ValueError(f"K: expected (3, 3) or ({n}, 3, 3), got {tuple(K.shape)}")
    return K.expand(n, 3, 3)


def mspd(R_est, t_est, R_gt, t_gt, K, points, symmetries) -> torch.Tensor:
    """Maximum symmetry-aware projection distance, (N,) pixels (not yet normalised to a 640 px width).

    min over symmetries of max over points of the 2D distance of the projections. K: (3, 3) or (N, 3, 3).
    """
    R_est, t_est, R_gt, t_gt = broadcast_pose_pair(R_est, t_est, R_gt, t_gt)
    points = model_points(points)
    K = _batch_K(K, len(R_est))
    R_sym, t_sym = _gt_poses_under_symmetries(R_gt, t_gt, symmetries)
    out = []
    for b in _blocks(len(R_est), R_sym.shape[1] * points.shape[0] * 3):
        est = (R_est[b] @ points.T + t_est[b, :, None]).transpose(-1, -2)  # (n, P, 3)
        gt = (R_sym[b] @ points.T + t_sym[b][..., None]).transpose(-1, -2)  # (n, M, P, 3)
        uv_est = project_points(est, K[b, None])  # (n, P, 2)
        uv_gt = project_points(gt, K[b, None, None])  # (n, M, P, 2)
        out.append((uv_est[:, None] - uv_gt).square().sum(dim=-1).amax(dim=2).amin(dim=1).sqrt())
    return torch.cat(out)


# ----------------------------------------------------------------------------------------------------------
# VSD
# ----------------------------------------------------------------------------------------------------------
def _depth_batch(depth, name: str) -> torch.Tensor:
    depth = as_float64(depth, name)
    depth = depth[None] if depth.ndim == 2 else depth
    if depth.ndim != 3:
        raise ValueError(f"{name}: expected (H, W) or (N, H, W) depth, got {tuple(depth.shape)}")
    if (depth < 0).any():
        raise ValueError(f"{name}: depth must be >= 0 (0 = no measurement)")
    return depth


def depth_to_distance(depth, K) -> torch.Tensor:
    """Depth (Z) image -> distance-from-camera-centre image: d * ||((u - cx)/fx, (v - cy)/fy, 1)||.

    depth: (N, H, W) or (H, W) metres; K: (3, 3) or (N, 3, 3). Returns (N, H, W); 0 stays 0.
    """
    depth = _depth_batch(depth, "depth")
    K = _batch_K(K, depth.shape[0])
    v, u = torch.meshgrid(
        torch.arange(depth.shape[1], dtype=torch.float64), torch.arange(depth.shape[2], dtype=torch.float64),
        indexing="ij",
    )
    x = (u[None] - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None]
    y = (v[None] - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None]
    return depth * torch.sqrt(x * x + y * y + 1.0)


def visibility_mask_gt(dist_scene, dist_gt, delta: float = VSD_DELTA) -> torch.Tensor:
    """BOP'19 visible surface of the GT model: rendered, and not behind the scene by more than delta
    (or the scene has no depth there). Inputs (N, H, W) distance images; returns bool (N, H, W)."""
    return ((dist_gt - dist_scene <= delta) | (dist_scene == 0)) & (dist_gt > 0)


def visibility_mask_est(dist_scene, dist_est, visib_gt, delta: float = VSD_DELTA) -> torch.Tensor:
    """BOP'19 visible surface of the estimate: the same rule, plus wherever the GT is visible and the estimate
    is rendered (Hodan et al. 2016, eq. 14: occlusion by the object itself must not hide it)."""
    return visibility_mask_gt(dist_scene, dist_est, delta) | (visib_gt & (dist_est > 0))


def vsd(
    depth_est, depth_gt, depth_scene, K, diameter: float,
    delta: float = VSD_DELTA, taus=VSD_TAUS, cost: str = "step",
) -> torch.Tensor:
    """Visible surface discrepancy for each misalignment tolerance tau (fractions of the diameter).

    depth_est, depth_gt: rendered depth (N, H, W) or (H, W) of the model alone in the estimated / GT pose;
    depth_scene: measured depth (H, W) or (N, H, W); all metres, 0 = empty. K: (3, 3) or (N, 3, 3).
    cost: 'step' (BOP, a pixel costs 1 when |d_e - d_g| >= tau) or 'tlinear' (min(1, |d_e - d_g| / tau)).
    Returns (N, T) errors in [0, 1]; 1 where neither visible surface has any pixel.
    """
    if cost not in ("step", "tlinear"):
        raise ValueError(f"cost must be 'step' or 'tlinear', got {cost!r}")
    if not diameter > 0:
        raise ValueError(f"diameter must be positive (metres), got {diameter}")
    depth_est, depth_gt = _depth_batch(depth_est, "depth_est"), _depth_batch(depth_gt, "depth_gt")
    depth_scene = _depth_batch(depth_scene, "depth_scene")
    n = max(len(depth_est), len(depth_gt), len(depth_scene))
    shapes = {d.shape[1:] for d in (depth_est, depth_gt, depth_scene)}
    if len(shapes) != 1 or {len(depth_est), len(depth_gt), len(depth_scene)} - {1, n}:
        raise ValueError(f"depth maps disagree in size: est {tuple(depth_est.shape)}, gt {tuple(depth_gt.shape)}, "
                         f"scene {tuple(depth_scene.shape)}")
    K = _batch_K(K, n)
    # Only pixels rendered in either pose matter: gather them (objects cover a few % of the image) as flat
    # vectors tagged with their pair index, and reduce per pair with bincount.
    pair, v, u = torch.nonzero((depth_est > 0).expand(n, -1, -1) | (depth_gt > 0).expand(n, -1, -1), as_tuple=True)
    ray = torch.sqrt(((u - K[pair, 0, 2]) / K[pair, 0, 0]) ** 2 + ((v - K[pair, 1, 2]) / K[pair, 1, 1]) ** 2 + 1.0)

    def distance_at_pixels(depth):  # depth -> distance from the camera centre (BOP compares distances)
        return depth[pair if len(depth) == n else torch.zeros_like(pair), v, u] * ray

    dist_est, dist_gt, dist_scene = (distance_at_pixels(d) for d in (depth_est, depth_gt, depth_scene))
    visib_gt = visibility_mask_gt(dist_scene, dist_gt, delta)
    visib_est = visibility_mask_est(dist_scene, dist_est, visib_gt, delta)
    inter = visib_gt & visib_est

    def per_pair(weights):
        return torch.bincount(pair, weights=weights.to(torch.float64), minlength=n)

    union_count = per_pair(visib_gt | visib_est)
    outside_count = union_count - per_pair(inter)  # pixels in only one visible surface cost 1 each
    rel_dist = (dist_gt - dist_est).abs() / diameter
    errors = []
    for tau in np.asarray(taus, dtype=np.float64):
        pixel_cost = (rel_dist >= tau).to(torch.float64) if cost == "step" else (rel_dist / tau).clamp(max=1.0)
        inside = per_pair(pixel_cost * inter)
        errors.append(torch.where(union_count > 0, (inside + outside_count) / union_count.clamp(min=1), 1.0))
    return torch.stack(errors, dim=1)
