"""Pose metrics of the SSD-6D paper: ADD, ADD-S (ADI), rotation/translation error, pose IoU and VSS.

Conventions (as everywhere in ssd6d):
- metres; pose ``x_cam = R @ x_model + t`` (BOP ``cam_R_m2c``/``cam_t_m2c``), OpenCV camera;
- every signature takes the estimate before the ground truth;
- poses are batched: ``R: (N, 3, 3)``, ``t: (N, 3)``; a single ``(3, 3)``/``(3,)`` pose broadcasts against a
  batch; model ``points: (P, 3)`` are shared by the batch;
- masks are ``(N, H, W)`` booleans (rendered masks of the model in the estimated and the GT pose);
- inputs may be numpy arrays or torch tensors; results are float64 torch tensors.

References: Hinterstoisser et al., ACCV 2012 (ADD, ADI); Hodan et al., "On Evaluation of 6D Object Pose
Estimation", ECCVW 2016 (VSS = visual surface similarity); Kehl et al., ICCV 2017 (pose IoU, VSS, ADD).
"""

from __future__ import annotations

import numpy as np
import torch
import torchvision.ops

from ssd6d.geometry.boxes import boxes_of_masks
from ssd6d.geometry.camera import transform_points
from ssd6d.geometry.rotation import geodesic_angle


def as_float64(x, name: str) -> torch.Tensor:
    """``x`` as a float64 CPU tensor; ValueError naming ``name`` when it holds NaN/inf."""
    tensor = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).to(torch.float64)
    if not torch.isfinite(tensor).all():
        raise ValueError(f"{name} holds non-finite values (NaN or inf)")
    return tensor


def batch_poses(R, t, name: str = "pose") -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a pose batch. R: (N, 3, 3) or (3, 3); t: (N, 3), (N, 3, 1) or (3,). Returns (N,3,3), (N,3)."""
    R = as_float64(R, f"{name} R")
    t = as_float64(t, f"{name} t")
    R = R[None] if R.ndim == 2 else R
    t = t[None] if t.ndim == 1 else t
    t = t[..., 0] if t.ndim == 3 and t.shape[-1] == 1 else t
    if R.ndim != 3 or R.shape[1:] != (3, 3) or t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"{name}: expected R (N,3,3) and t (N,3), got {tuple(R.shape)} and {tuple(t.shape)}")
    if R.shape[0] != t.shape[0]:
        raise ValueError(f"{name}: {R.shape[0]} rotations but {t.shape[0]} translations")
    return R, t


def model_points(points) -> torch.Tensor:
    """Validate model points (P, 3), P >= 1, in metres."""
    points = as_float64(points, "points")
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] == 0:
        raise ValueError(f"points: expected a non-empty (P, 3) array, got {tuple(points.shape)}")
    return points


def broadcast_pose_pair(R_est, t_est, R_gt, t_gt) -> tuple[torch.Tensor, ...]:
    """Both pose batches broadcast to a common N (a single pose against a batch is allowed)."""
    R_est, t_est = batch_poses(R_est, t_est, "estimate")
    R_gt, t_gt = batch_poses(R_gt, t_gt, "ground truth")
    n = max(R_est.shape[0], R_gt.shape[0])
    if {R_est.shape[0], R_gt.shape[0]} - {1, n}:
        raise ValueError(f"cannot pair {R_est.shape[0]} estimates with {R_gt.shape[0]} ground-truth poses")
    expand = lambda x: x.expand(n, *x.shape[1:])
    return expand(R_est), expand(t_est), expand(R_gt), expand(t_gt)


def add(R_est, t_est, R_gt, t_gt, points) -> torch.Tensor:
    """ADD: mean distance between the model points in the estimated and in the GT pose. Returns (N,) metres."""
    R_est, t_est, R_gt, t_gt = broadcast_pose_pair(R_est, t_est, R_gt, t_gt)
    points = model_points(points)
    # (R_e - R_g) p + (t_e - t_g): one transform instead of two; points as columns (N, 3, P).
    diff = (R_est - R_gt) @ points.T + (t_est - t_gt)[..., None]
    return diff.square().sum(dim=1).sqrt().mean(dim=1)


def adds(R_est, t_est, R_gt, t_gt, points) -> torch.Tensor:
    """ADD-S / ADI: mean over GT-posed points of the distance to the closest estimate-posed point.

    Same direction as the BOP toolkit's ``adi`` (for each point in the GT pose, its nearest neighbour in the
    estimated pose). Distances are invariant to a rigid motion, so the GT points are mapped into the
    estimate's model frame, ``R_e^T (R_g p + t_g - t_e)``, and all poses query one KD-tree of the model
    points (exact nearest neighbours, O(N P log P)). Returns (N,) metres.
    """
    from scipy.spatial import cKDTree  # scipy is only needed here

    R_est, t_est, R_gt, t_gt = broadcast_pose_pair(R_est, t_est, R_gt, t_gt)
    points = model_points(points)
    R_rel = R_est.transpose(1, 2) @ R_gt
    t_rel = (R_est.transpose(1, 2) @ (t_gt - t_est)[..., None])[..., 0]
    queries = transform_points(R_rel, t_rel, points)  # (N, P, 3), ssd6d.geometry.camera
    dists, _ = cKDTree(points.numpy()).query(queries.reshape(-1, 3).numpy(), k=1, workers=-1)
    return torch.from_numpy(dists).reshape(queries.shape[:2]).mean(dim=1)


def rotation_error_deg(R_est, R_gt) -> torch.Tensor:
    """Geodesic angle of ``R_est @ R_gt^T`` in degrees, (N,) (``ssd6d.geometry.rotation.geodesic_angle``:
    atan2, accurate near 0 and 180 deg)."""
    R_est, R_gt = as_float64(R_est, "R_est").reshape(-1, 3, 3), as_float64(R_gt, "R_gt").reshape(-1, 3, 3)
    R_est, _, R_gt, _ = broadcast_pose_pair(R_est, torch.zeros(len(R_est), 3), R_gt, torch.zeros(len(R_gt), 3))
    return torch.rad2deg(geodesic_angle(R_est, R_gt))


def translation_error(t_est, t_gt) -> torch.Tensor:
    """Euclidean distance between translations, (N,) metres."""
    t_est, t_gt = as_float64(t_est, "t_est").reshape(-1, 3), as_float64(t_gt, "t_gt").reshape(-1, 3)
    eye = lambda t: torch.eye(3, dtype=torch.float64).expand(len(t), 3, 3)
    _, t_est, _, t_gt = broadcast_pose_pair(eye(t_est), t_est, eye(t_gt), t_gt)
    return (t_est - t_gt).norm(dim=-1)


def is_add_correct(errors, diameters, fraction: float = 0.1) -> torch.Tensor:
    """ADD/ADD-S acceptance of the paper: ``error < fraction * diameter`` (both metres). Returns (N,) bool."""
    return as_float64(errors, "errors") < fraction * as_float64(diameters, "diameters")


def add_recall_curve(errors, diameters, fractions) -> torch.Tensor:
    """Fraction of poses with ``error < f * diameter`` for each f in ``fractions`` (K,). Returns (K,)."""
    errors = as_float64(errors, "errors")
    if errors.numel() == 0:
        raise ValueError("add_recall_curve: no errors given")
    relative = errors / as_float64(diameters, "diameters")
    fractions = as_float64(fractions, "fractions")
    return (relative[None, :] < fractions[:, None]).to(torch.float64).mean(dim=1)


def _bool_masks(masks, name: str) -> torch.Tensor:
    masks = torch.as_tensor(np.asarray(masks) if not isinstance(masks, torch.Tensor) else masks)
    masks = masks[None] if masks.ndim == 2 else masks
    if masks.ndim != 3:
        raise ValueError(f"{name}: expected (N, H, W) or (H, W) masks, got {tuple(masks.shape)}")
    return masks.bool()


def _mask_pair(masks_est, masks_gt) -> tuple[torch.Tensor, torch.Tensor]:
    masks_est, masks_gt = _bool_masks(masks_est, "masks_est"), _bool_masks(masks_gt, "masks_gt")
    if masks_est.shape != masks_gt.shape:
        raise ValueError(f"mask shapes differ: {tuple(masks_est.shape)} vs {tuple(masks_gt.shape)}")
    return masks_est, masks_gt


def mask_boxes(masks) -> torch.Tensor:
    """Tight xyxy boxes (N, 4) float64 of (N, H, W) or (H, W) masks (array or tensor), by the one mask -> box
    rule (``ssd6d.geometry.boxes.boxes_of_masks``: covering whole pixels, NaN for an empty mask)."""
    return boxes_of_masks(_bool_masks(masks, "masks")).to(torch.float64)


def pose_iou(masks_est, masks_gt) -> torch.Tensor:
    """Pose IoU of SSD-6D: IoU of the tight boxes of the rendered masks in both poses. (N,), 0 if a mask is empty."""
    masks_est, masks_gt = _mask_pair(masks_est, masks_gt)
    boxes_est, boxes_gt = mask_boxes(masks_est), mask_boxes(masks_gt)
    # N is small (one per evaluated pose), so the diagonal of the pairwise matrix is cheap enough.
    iou = torchvision.ops.box_iou(boxes_est.nan_to_num(0.0), boxes_gt.nan_to_num(0.0)).diagonal()
    empty = boxes_est[:, 0].isnan() | boxes_gt[:, 0].isnan()
    return torch.where(empty, torch.zeros_like(iou), iou.nan_to_num(0.0))


def is_pose_iou_correct(iou, threshold: float = 0.5) -> torch.Tensor:
    """Pose-IoU acceptance: IoU > threshold (0.5 in the paper). Returns (N,) bool."""
    return as_float64(iou, "iou") > threshold


def vss(masks_est, masks_gt) -> torch.Tensor:
    """Visual surface similarity (Hodan et al. 2016, as used by SSD-6D): pixel-wise IoU of the rendered masks.

    Pass full masks for the mask-overlap version of the paper, visible masks for the occlusion-aware one.
    (N,) in [0, 1]; 0 when both masks are empty (BOP's complement-over-union gives error 1 there).
    Average it over poses for the reported number.
    """
    masks_est, masks_gt = _mask_pair(masks_est, masks_gt)
    inter = (masks_est & masks_gt).flatten(1).sum(dim=1).to(torch.float64)
    union = (masks_est | masks_gt).flatten(1).sum(dim=1).to(torch.float64)
    return torch.where(union > 0, inter / union.clamp(min=1), torch.zeros_like(union))
