"""Symmetry-aware (view, in-plane) labels.

Conventions: ``x_cam = R @ x_model + t``; a symmetry S maps the model onto itself, so R and R @ S show
the same image. Views as in ``views`` (object centre -> camera, object frame).

Canonical rule (``canonical_rotation``): among the candidates ``R @ S_k``, keep the one whose view
``u_k = S_k^T v`` (v the view of R) has the largest dot product with a reference direction d: the first
of object +x, +y, normalize(1, 2, 3) that no non-identity symmetry fixes. For a 180 deg symmetry about
z this keeps the half sphere ``u . x >= 0``; for a (discretised) continuous symmetry about z, a thin
wedge around the arc ``y = 0, x >= 0``. Candidates within ``TIE_TOLERANCE`` of the best score (views
near a symmetry axis, where they nearly coincide) are decided by the camera x axis (first row of
R @ S_k) closest to d. Both scores depend only on the set {R @ S_k}, so R and R @ S_j (exact group)
get the same canonical pose.

BOP's discrete symmetries are only approximately a group (LM-O eggbox: 180 deg - 0.19 deg, glue:
180 deg - 1.5 deg about z), so R @ S @ S != R. ``symmetry_rotations`` therefore snaps each one to the
nearest exact rotation by 2 pi k / n about its own axis (smallest n <= 12 within ``snap_tolerance``),
making {I, S} an exact group. Labels of R and of R @ S_bop can still differ where the residual error
(0.19 deg / 1.5 deg, a turn about the symmetry axis) crosses a view-cell boundary; no deterministic
labelling can avoid that for a symmetry that is not exact.
"""

import math

import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle
from torch import Tensor

from ssd6d.geometry.rotation import NearestViewInplane, check_rotation, nearest_view_inplane

TIE_TOLERANCE = 1e-4
MAX_SNAP_ORDER = 12


def _snap_to_finite_order(S: Tensor, snap_tolerance: float) -> Tensor:
    """Rotations (K, 3, 3) -> the same-axis rotations by the nearest 2 pi k / n (smallest n)."""
    axis_angle = rotation_matrix_to_axis_angle(S.double())
    angle = axis_angle.norm(dim=-1)
    snapped = angle.clone()
    for i, a in enumerate(angle.tolist()):
        for n in range(1, MAX_SNAP_ORDER + 1):
            target = 2 * math.pi * round(a * n / (2 * math.pi)) / n
            if abs(a - target) <= snap_tolerance:
                snapped[i] = target
                break
        else:
            raise ValueError(
                f"symmetry {i} turns by {math.degrees(a):.3f} deg, not within {snap_tolerance} rad of "
                f"2 pi k / n for any n <= {MAX_SNAP_ORDER}"
            )
    axis = F.normalize(axis_angle, dim=-1)
    return axis_angle_to_rotation_matrix(axis * snapped[:, None]).to(S.dtype)


def symmetry_rotations(
    symmetries_discrete: list | None = None,
    symmetries_continuous: list | None = None,
    continuous_steps: int = 36,
    snap_tolerance: float = 0.05,
) -> Tensor:
    """Rotation parts of an object's symmetries, identity first: (S, 3, 3) float64.

    The one home of an object's symmetry rotations: labels (``ssd6d.data.dataset.PoseLabeler``) and decoding
    (``ssd6d.infer.detector.object_view_mask``) pass a ``ObjectModel``'s two fields as they are.

    Args:
        symmetries_discrete: row-major 4x4 transforms, as BOP ``models_info`` lists them (16 floats each) or as
            an (S, 4, 4) array (``ObjectModel.symmetries_discrete``); the translation, in any unit, is ignored.
            Each rotation is snapped to an exact finite order.
        symmetries_continuous: BOP list of ``{"axis": 3 floats, "offset": 3 floats}``; at most one,
            discretised into ``continuous_steps`` turns of 2 pi / continuous_steps.
    Returns:
        (S, 3, 3): every product C_i @ D_j of a continuous step (identity included) and a discrete
        symmetry (identity included), S = steps * (1 + len(discrete)).
    """
    discrete = [torch.eye(3, dtype=torch.float64)[None]]
    if symmetries_discrete is not None and len(symmetries_discrete):
        matrices = torch.as_tensor(symmetries_discrete, dtype=torch.float64)
        if matrices.shape[1:] == (4, 4):
            matrices = matrices.reshape(-1, 16)
        if matrices.dim() != 2 or matrices.shape[1] != 16:
            raise ValueError(
                f"symmetries_discrete must be a list of 16 floats each or (S, 4, 4), got shape {tuple(matrices.shape)}"
            )
        rotations = check_rotation(
            matrices.reshape(-1, 4, 4)[:, :3, :3], atol=1e-3, name="symmetries_discrete"
        )
        discrete.append(_snap_to_finite_order(rotations, snap_tolerance))
    discrete = torch.cat(discrete)
    continuous = torch.eye(3, dtype=torch.float64)[None]
    if symmetries_continuous:
        if len(symmetries_continuous) > 1:
            raise ValueError(
                f"at most one continuous symmetry axis is supported, got {len(symmetries_continuous)}"
            )
        axis = torch.as_tensor(symmetries_continuous[0]["axis"], dtype=torch.float64)
        if axis.shape != (3,) or axis.norm() == 0:
            raise ValueError(f"continuous symmetry axis must be a non-zero 3-vector, got {axis.tolist()}")
        angles = torch.arange(continuous_steps, dtype=torch.float64) * (2 * math.pi / continuous_steps)
        continuous = axis_angle_to_rotation_matrix(F.normalize(axis, dim=0) * angles[:, None])
    return (continuous[:, None] @ discrete[None]).reshape(-1, 3, 3)


def reference_direction(sym_rotations: Tensor) -> Tensor:
    """The direction d (3,) of the canonical rule: first of +x, +y, normalize(1, 2, 3) moved by at least
    0.1 (chord) by every non-identity symmetry in (S, 3, 3)."""
    candidates = F.normalize(sym_rotations.new_tensor([[1.0, 0, 0], [0, 1.0, 0], [1.0, 2.0, 3.0]]), dim=-1)
    others = sym_rotations[1:]
    for d in candidates:
        if len(others) == 0 or ((others @ d) - d).norm(dim=-1).min() > 0.1:
            return d
    raise ValueError(
        "every reference direction is (nearly) fixed by a symmetry: is the set a rotation group?"
    )


def canonical_rotation(R: Tensor, sym_rotations: Tensor) -> Tensor:
    """Canonical representative (B, 3, 3) among ``R @ S_k`` for R (B, 3, 3), symmetries (S, 3, 3).

    See the module docstring for the rule. Identity-only symmetry sets return R unchanged.
    """
    if len(sym_rotations) <= 1:
        return R
    sym_rotations = sym_rotations.to(R)
    candidates = R[:, None] @ sym_rotations[None]  # (B, S, 3, 3)
    # View of R @ S_k is -(R S_k)^T e3; its dot with d is the score.
    score = -candidates[..., 2, :] @ reference_direction(sym_rotations)
    tied = score >= score.amax(dim=1, keepdim=True) - TIE_TOLERANCE
    # Tie-break (near a symmetry axis the views coincide): camera x axis closest to d.
    x_score = candidates[..., 0, :] @ reference_direction(sym_rotations)
    best = torch.where(tied, x_score, torch.full_like(x_score, -2.0)).argmax(dim=1)
    return candidates[torch.arange(len(R)), best]


def symmetric_view_mask(views: Tensor, sym_rotations: Tensor, margin: float | None = None) -> Tensor:
    """Views (V,) bool that can be the nearest view of a canonical pose.

    A canonical view u satisfies ``u . n_j >= 0`` for ``n_j = normalize(d - S_j d)``; its nearest view is
    within the covering radius of the views, so a view is kept when ``v . n_j >= -margin`` for all j.
    ``margin`` defaults to the largest angle between a view and its nearest neighbour (an upper bound
    of the covering radius on a geodesic sphere) plus the tie tolerance's reach.

    Args:
        views: (V, 3) unit views. sym_rotations: (S, 3, 3), identity first.
    """
    if len(sym_rotations) <= 1:
        return torch.ones(len(views), dtype=torch.bool, device=views.device)
    sym_rotations = sym_rotations.to(views.dtype)
    d = reference_direction(sym_rotations)
    difference = d - sym_rotations[1:] @ d
    normals = F.normalize(difference, dim=-1)
    if margin is None:
        cos = views @ views.T
        cos.fill_diagonal_(-1.0)
        spacing = torch.arccos(cos.amax(dim=1).clamp(-1.0, 1.0)).max()
        margin = spacing.item() + TIE_TOLERANCE / difference.norm(dim=-1).min().item()
    return ((views @ normals.T) >= -margin).all(dim=1)


def assign_view_inplane(
    R: Tensor, views: Tensor, inplane: Tensor, sym_rotations: Tensor | None = None
) -> NearestViewInplane:
    """(view, in-plane) labels of R (B, 3, 3): canonicalise under ``sym_rotations`` (S, 3, 3), then
    ``nearest_view_inplane``. The angular error is measured to the canonical pose."""
    if sym_rotations is not None:
        R = canonical_rotation(check_rotation(R), sym_rotations)
    return nearest_view_inplane(R, views, inplane)
