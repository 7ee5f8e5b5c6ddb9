"""Rotations from (view, in-plane angle) pairs and back.

Conventions: ``x_cam = R @ x_model + t`` (BOP ``cam_R_m2c``), OpenCV camera (x right, y down, z forward).
A view ``v`` is the unit vector object centre -> camera in the object frame (see ``views``), so the
camera's optical axis is ``-v`` and the rows of ``R`` are the camera axes written in the object frame.

Look-at rule (``rotation_from_view_inplane`` with in-plane 0): the image "up" direction (camera ``-y``)
is the projection of object ``+z`` onto the image plane, so an object standing on ``z`` looks upright.
This is continuous everywhere except at the poles ``v = ±z``, where it is undefined and the fallback
"up = object +y" is used (the limit of the rule when approaching the north pole from the ``-y`` side).
The pole singularity is unavoidable for any rule that keeps object ``z`` upright.

In-plane angle ``a``: ``R = Rz(a) @ R_lookat(v)``, with ``Rz`` the rotation about the camera z axis,
``[[cos a, -sin a, 0], [sin a, cos a, 0], [0, 0, 1]]``. A positive angle turns the image content from
camera +x towards +y, i.e. clockwise as the image is displayed (y down).

Round trip bound: for R whose in-plane angle relative to its chosen view is in range (``in_range``),
``geodesic_angle(R, rotation_from_view_inplane(views[i], inplane[j])) <= rho + step / 2``, where rho is
the views' covering radius (``views.LEVEL3_COVERING_RADIUS`` = 5.455 deg for ``view_sphere(3)``) and
step the in-plane bin step (5 deg by default): 7.955 deg. Proof sketch: rotating the object by the
<= rho rotation taking the nearest view onto the true one gives a pose on that view, the optimal
in-plane angle is at least that close, and rounding it adds at most step / 2.

Ray-relative poses: an object at ``t`` off the optical axis looks (up to a homography of the image,
``K @ R_ray @ K^-1``) like an on-axis object with the pose ``R_ray(t)^T @ R``, where ``R_ray(t)``
(``ray_rotation``) is the smallest rotation taking the optical axis ``(0, 0, 1)`` onto ``t / |t|``. Views
and in-plane angles are labelled from that ray-relative pose (``ray_relative_rotation``): it is what the
picture shows; inference turns it back with ``R = R_ray(t) @ R_rel``.
"""

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

# Below this |v_xy| a view counts as a pole and uses the fallback up vector.
POLE_TOLERANCE = 1e-6


class NearestViewInplane(NamedTuple):
    """Discrete (view, in-plane) label of a batch of rotations.

    view_idx: (B,) long index into views. inplane_idx: (B,) long index into the in-plane bins.
    angular_error: (B,) radians, geodesic angle between the rotation and the labelled one.
    in_range: (B,) bool, False when the continuous in-plane angle is more than half a step outside the bins.
    """

    view_idx: Tensor
    inplane_idx: Tensor
    angular_error: Tensor
    in_range: Tensor


def check_rotation(R: Tensor, atol: float = 1e-3, name: str = "R") -> Tensor:
    """Raise ValueError unless ``R`` (..., 3, 3) is a finite rotation: ``R^T R = I`` within ``atol``
    (max abs entry) and ``det R = +1`` within ``atol``. Returns ``R`` unchanged. The one rotation check: BOP's
    results CSV (``ssd6d.data.bop.results``) and the refiners' inputs call it too."""
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {tuple(R.shape)}")
    if not torch.isfinite(R).all():
        raise ValueError(f"{name} has non-finite entries")
    if R.numel() == 0:
        return R
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho_error = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-1, -2))
    det = torch.linalg.det(R)
    bad = (ortho_error > atol) | ((det - 1.0).abs() > atol)
    if bad.any():
        index = tuple(i.item() for i in bad.nonzero()[0])
        where = f"{name}{list(index)}" if index else name
        kind = f"max |R^T R - I| = {ortho_error[index].item():.3g}, det = {det[index].item():.6g}"
        if det[index] < 0:
            kind = f"a reflection (det < 0): {kind}"
        raise ValueError(f"{where} is not a rotation matrix: {kind} (expected orthonormal within {atol}, det +1)")
    return R


def nearest_rotation(R: Tensor) -> Tensor:
    """The rotations (..., 3, 3) nearest to R in the Frobenius norm (SVD projection onto SO(3)), e.g. of BOP's
    ground truth rotations, which are off by ~1e-3 after rounding."""
    U, _, Vh = torch.linalg.svd(R)
    sign = torch.ones_like(R[..., 0])
    sign[..., 2] = torch.linalg.det(U @ Vh).sign()
    return (U * sign[..., None, :]) @ Vh


def geodesic_angle(R1: Tensor, R2: Tensor) -> Tensor:
    """Angle (radians, in [0, pi]) of ``R1 @ R2^T`` for rotations (..., 3, 3), broadcast; returns (...).

    Uses atan2(|axis|, cos) rather than arccos of the trace, which loses precision near 0.
    """
    M = R1 @ R2.transpose(-1, -2)
    cos = (M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    skew = torch.stack(
        [M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1
    )
    return torch.atan2(skew.norm(dim=-1) / 2.0, cos)


def lookat_rotation(view: Tensor) -> Tensor:
    """cam_R_m2c of a camera on ``view`` (..., 3) looking at the object centre, in-plane 0; (..., 3, 3).

    ``view`` need not be unit length. See the module docstring for the up-vector rule.
    """
    z_axis = -F.normalize(view, dim=-1)
    object_z = torch.zeros_like(z_axis)
    object_z[..., 2] = 1.0
    up = object_z - (object_z * z_axis).sum(-1, keepdim=True) * z_axis
    at_pole = z_axis[..., :2].norm(dim=-1, keepdim=True) < POLE_TOLERANCE
    fallback_up = torch.zeros_like(z_axis)
    fallback_up[..., 1] = 1.0
    # The fallback branch is masked out before normalising so the gradient stays finite everywhere.
    up = torch.where(at_pole, fallback_up, up)
    y_axis = -F.normalize(up, dim=-1)
    x_axis = torch.linalg.cross(y_axis, z_axis)
    return torch.stack([x_axis, y_axis, z_axis], dim=-2)


def inplane_rotation(angle: Tensor) -> Tensor:
    """Rotation about the camera z axis by ``angle`` (...) radians; (..., 3, 3)."""
    cos, sin = torch.cos(angle), torch.sin(angle)
    zero, one = torch.zeros_like(angle), torch.ones_like(angle)
    rows = [torch.stack(r, -1) for r in ((cos, -sin, zero), (sin, cos, zero), (zero, zero, one))]
    return torch.stack(rows, dim=-2)


def rotation_from_view_inplane(view: Tensor, inplane: Tensor) -> Tensor:
    """cam_R_m2c for a camera on ``view`` (..., 3), rotated by ``inplane`` (...) radians; (..., 3, 3).

    ``R = Rz(inplane) @ lookat_rotation(view)``; shapes broadcast. Differentiable (away from the poles,
    where the up vector switches to the fallback).
    """
    return inplane_rotation(inplane) @ lookat_rotation(view)


def _wrap_angle(angle: Tensor) -> Tensor:
    """Map radians to [-pi, pi)."""
    return torch.remainder(angle + torch.pi, 2 * torch.pi) - torch.pi


def nearest_view_inplane(R: Tensor, views: Tensor, inplane: Tensor) -> NearestViewInplane:
    """Label rotations with their nearest (view, in-plane bin).

    The view is the one with the largest dot product with the camera direction ``-R[:, 2, :]``; the
    in-plane angle is then the one minimising the geodesic distance to R on that view, in closed form
    ``atan2(M10 - M01, M00 + M11)`` with ``M = R @ lookat_rotation(view)^T``, and is rounded to the
    nearest bin (angles compared modulo 2 pi).

    Args:
        R: (B, 3, 3) rotations, checked by ``check_rotation``.
        views: (V, 3) unit views. inplane: (R,) evenly spaced bin centres, radians.
    Returns:
        NearestViewInplane of (B,) tensors.
    """
    check_rotation(R)
    if R.dim() != 3:
        raise ValueError(f"R must have shape (B, 3, 3), got {tuple(R.shape)}")
    if views.dim() != 2 or views.shape[-1] != 3 or len(views) == 0:
        raise ValueError(f"views must have shape (V, 3) with V >= 1, got {tuple(views.shape)}")
    if inplane.dim() != 1 or len(inplane) == 0:
        raise ValueError(f"inplane must have shape (R,) with R >= 1, got {tuple(inplane.shape)}")
    views, inplane = views.to(R), inplane.to(R)
    view_idx = (-R[:, 2, :] @ views.T).argmax(dim=1)
    view_R = lookat_rotation(views)[view_idx]
    M = R @ view_R.transpose(-1, -2)
    angle = torch.atan2(M[:, 1, 0] - M[:, 0, 1], M[:, 0, 0] + M[:, 1, 1])
    distance = _wrap_angle(angle[:, None] - inplane[None, :]).abs()
    bin_distance, inplane_idx = distance.min(dim=1)
    half_step = (inplane[-1] - inplane[0]) / (2 * (len(inplane) - 1)) if len(inplane) > 1 else 0.0
    in_range = bin_distance <= half_step + 1e-6
    labelled = inplane_rotation(inplane[inplane_idx]) @ view_R
    return NearestViewInplane(view_idx, inplane_idx, geodesic_angle(R, labelled), in_range)


def ray_rotation(directions: Tensor) -> Tensor:
    """Smallest rotations (..., 3, 3) taking the optical axis ``(0, 0, 1)`` onto ``directions`` (..., 3).

    ``directions`` need not be unit length (e.g. translations ``t``). Rodrigues' formula for the axis
    ``a = e_z x d`` (d unit): ``I + [a]x + [a]x^2 / (1 + d_z)``, exact and smooth (differentiable) for
    every direction in front of the camera and beside it (d_z > -1); the identity on the axis.
    """
    d = F.normalize(directions, dim=-1)
    zero = torch.zeros_like(d[..., 0])
    ax, ay = -d[..., 1], d[..., 0]  # a = e_z x d = (-d_y, d_x, 0)
    skew = torch.stack(
        [torch.stack(r, -1) for r in ((zero, zero, ay), (zero, zero, -ax), (-ay, ax, zero))], -2
    )
    eye = torch.eye(3, dtype=d.dtype, device=d.device)
    return eye + skew + skew @ skew / (1.0 + d[..., 2])[..., None, None]


def ray_relative_rotation(R: Tensor, t: Tensor) -> Tensor:
    """The on-axis pose that looks like ``R`` seen at ``t``: ``R_ray(t)^T @ R`` (module docstring).

    Args:
        R: (..., 3, 3) cam_R_m2c; t: (..., 3) translations (any length, ``t_z > -|t|``), broadcast with R.
    Returns:
        (..., 3, 3) ray-relative rotations; ``ray_rotation(t) @ result`` gives R back.
    """
    return ray_rotation(t).transpose(-1, -2) @ R
