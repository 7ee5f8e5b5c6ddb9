"""Pinhole camera helpers on top of Kornia.

Conventions: OpenCV camera (x right, y down, z forward), pixels with integer pixel centres,
``x_cam = R @ x_model + t``, metres. Intrinsics ``K`` are (B, 3, 3) (a single (3, 3) broadcasts);
the skew entry is ignored, as in Kornia.
"""

import torch
from kornia.geometry.camera.perspective import project_points as _kornia_project
from kornia.geometry.camera.perspective import unproject_points as _kornia_unproject
from torch import Tensor

MIN_Z = 1e-3  # metres: the nearest depth a projection divides by; keeps pixels finite for points that a bad
#               pose step pushed behind the camera (the refinement's projections clamp to it)


def check_intrinsics(K: Tensor) -> Tensor:
    """Validate intrinsics (3, 3) or (B, 3, 3) and return them as (B, 3, 3) (B = 1 for a single K).

    Raises ValueError for another shape, non-finite entries, a focal length <= 0 or a last row other
    than ``[0, 0, 1]`` (within 1e-4).
    """
    if not isinstance(K, Tensor):
        raise TypeError(f"K must be a torch.Tensor of shape (3, 3) or (B, 3, 3), got {type(K).__name__}")
    if K.dim() not in (2, 3) or K.shape[-2:] != (3, 3):
        raise ValueError(f"K must have shape (3, 3) or (B, 3, 3), got {tuple(K.shape)}")
    if K.dim() == 2:
        K = K[None]
    if not torch.isfinite(K).all():
        raise ValueError(f"K has non-finite entries: {K.tolist()}")
    focal = torch.stack([K[:, 0, 0], K[:, 1, 1]], dim=1)
    if (focal <= 0).any():
        raise ValueError(f"K focal lengths must be > 0, got (fx, fy) = {focal.tolist()}")
    last_row = torch.tensor([0.0, 0.0, 1.0], dtype=K.dtype, device=K.device)
    if not torch.allclose(K[:, 2, :], last_row.expand_as(K[:, 2, :]), rtol=0.0, atol=1e-4):
        raise ValueError(f"K's last row must be [0, 0, 1], got {K[:, 2, :].tolist()}")
    return K


def _batch_intrinsics(K: Tensor, batch: int) -> Tensor:
    """Checked K expanded to (batch, 3, 3)."""
    K = check_intrinsics(K)
    if len(K) not in (1, batch):
        raise ValueError(f"K has batch size {len(K)}, expected 1 or {batch}")
    return K.expand(batch, 3, 3)


def project_points(points_cam: Tensor, K: Tensor) -> Tensor:
    """Pixels (B, N, 2) of camera-frame points (B, N, 3) with intrinsics K (B, 3, 3) or (3, 3).

    Points must have z > 0 (in front of the camera); this is not checked.
    """
    if points_cam.dim() != 3 or points_cam.shape[-1] != 3:
        raise ValueError(f"points_cam must have shape (B, N, 3), got {tuple(points_cam.shape)}")
    return _kornia_project(points_cam, _batch_intrinsics(K, len(points_cam)))


def backproject_points(uv: Tensor, depth: Tensor, K: Tensor) -> Tensor:
    """Camera-frame points (B, N, 3) of pixels uv (B, N, 2) at depths (B, N) (camera z, not ray length)."""
    if uv.dim() != 3 or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (B, N, 2), got {tuple(uv.shape)}")
    if depth.shape != uv.shape[:2]:
        raise ValueError(f"depth must have shape {tuple(uv.shape[:2])} (B, N), got {tuple(depth.shape)}")
    return _kornia_unproject(uv, depth[..., None], _batch_intrinsics(K, len(uv)))


def transform_points(R: Tensor, t: Tensor, X: Tensor) -> Tensor:
    """``R @ X + t`` for rotations R (B, 3, 3), translations t (B, 3), points X (B, N, 3) or (N, 3)."""
    if R.dim() != 3 or R.shape[-2:] != (3, 3) or t.shape != (len(R), 3):
        raise ValueError(f"need R (B, 3, 3) and t (B, 3), got {tuple(R.shape)} and {tuple(t.shape)}")
    if X.shape[-1] != 3 or X.dim() not in (2, 3):
        raise ValueError(f"X must have shape (N, 3) or (B, N, 3), got {tuple(X.shape)}")
    return X @ R.transpose(-1, -2) + t[:, None, :]


def box_from_points(uv: Tensor) -> Tensor:
    """Tight xyxy box (B, 4) around each point set uv (B, N, 2); ValueError when N == 0."""
    if uv.dim() != 3 or uv.shape[-1] != 2:
        raise ValueError(f"uv must have shape (B, N, 2), got {tuple(uv.shape)}")
    if uv.shape[1] == 0:
        raise ValueError("box_from_points got empty point sets (N = 0): a box needs at least one point")
    return torch.cat([uv.amin(dim=1), uv.amax(dim=1)], dim=-1)
