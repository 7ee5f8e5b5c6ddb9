"""Batched robust Levenberg-Marquardt over 6-DoF pose updates, with Jacobians from torch autograd.

Each hypothesis n has scalar residuals ``r_n(delta) (M,)`` of its pose update ``delta = (omega, v)``
(``pose_update.apply_pose_update``). The cost is ``sum_i valid_i * rho(r_i^2)`` with the Geman-McClure
``rho(s) = s / (s + sigma^2)``, minimised by iteratively reweighted Gauss-Newton steps
(weights ``rho'(r^2)`` scaled to 1 at r = 0) with Marquardt damping: a step is kept only where it lowers
the cost, and the damping of each hypothesis grows on a rejected step and shrinks on an accepted one.
All hypotheses are solved together. Since hypothesis n's residuals depend on its own update only, one
forward-mode Jacobian (``torch.func.jacfwd``) with respect to a single update shared by the whole batch
gives every ``dr_n / d delta_n`` at once (six tangents, no per-hypothesis loop or vmap), and the 6x6
normal equations are solved in one batched ``torch.linalg.solve``. A residual whose Jacobian is cheap to write
down can bring it (``jacobian_fn``): forward-mode AD pays per operation, and for the contour residual it was
most of the refinement's time.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from kornia.geometry.conversions import vector_to_skew_symmetric_matrix
from torch import Tensor
from torch.func import jacfwd

from ssd6d.refine.pose_update import apply_pose_update

# Relative Tikhonov term of every 6x6 pose system (these and ssd6d.refine.icp's): keeps it solvable when a
# direction is unobserved (e.g. depth from a contour, or a hypothesis without valid residuals, whose step is
# then exactly zero).
RIDGE = 1e-9


def geman_mcclure(squared: Tensor, scale: float) -> Tensor:
    """Geman-McClure ``s / (s + scale^2)`` of squared residuals: ~ s / scale^2 for small, -> 1 for large."""
    return squared / (squared + scale**2)


def geman_mcclure_weight(squared: Tensor, scale: float) -> Tensor:
    """IRLS weight ``scale^4 / (s + scale^2)^2`` (the derivative of ``scale^2 * rho``): 1 at 0, ~ 0 far out."""
    return (scale**2 / (squared + scale**2)) ** 2


def robust_lm(
    residual_fn: Callable[..., Tensor],
    R: Tensor,
    t: Tensor,
    data: tuple[Tensor, ...],
    valid: Tensor,
    scale: float,
    n_iters: int,
    damping: float = 1e-3,
    prior: tuple[Tensor, Tensor, Tensor] | None = None,
    jacobian_fn: Callable[..., tuple[Tensor, Tensor]] | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """Refine poses R (N, 3, 3), t (N, 3) (float64) against fixed correspondences.

    residual_fn(R (N, 3, 3), t (N, 3), *data) -> (N, M) residuals, row n depending on hypothesis n only;
    finite for every input (invalid entries are masked by ``valid`` (N, M) bool). scale: Geman-McClure
    sigma, in the residual's unit. prior: optional ``(R_ref (N, 3, 3), t_ref (N, 3), sigma (6,))``, a
    Gaussian prior on the deviation from a reference pose (``pose_deviation``: rotation, image shift, depth),
    weighted so that a deviation of one sigma in one coordinate costs as much as every valid residual being off by
    one unit (one pixel for contours). jacobian_fn(R, t, *data) -> (J (N, M, 6), r (N, M)): the residuals'
    Jacobian with respect to the update (omega, v) at zero, as ``residual_fn`` differentiated under the
    first-order update ``R -> (I + [omega]x) R``, ``t -> t + v`` (None: forward-mode AD). Returns (R, t,
    residuals (N, M)) at the final poses.
    """
    n = len(R)
    precision = torch.zeros(n, 6, dtype=R.dtype)
    if prior is not None:
        R_ref, t_ref, sigma = prior
        precision = valid.sum(1, keepdim=True) / torch.as_tensor(sigma, dtype=R.dtype) ** 2

    def residual_of_shared_update(delta: Tensor, R0: Tensor, t0: Tensor):
        # The update to first order, (I + [omega]x) R: the same derivative at delta = 0 as apply_pose_update,
        # without differentiating a matrix exponential under forward-mode AD.
        R_first_order = R0 + vector_to_skew_symmetric_matrix(delta[None, :3]) @ R0
        r = residual_fn(R_first_order, t0 + delta[3:], *data)
        return r, r

    if jacobian_fn is None:
        shared_jacobian = jacfwd(residual_of_shared_update, has_aux=True)

        def jacobian_fn(R_: Tensor, t_: Tensor, *data_: Tensor) -> tuple[Tensor, Tensor]:
            return shared_jacobian(torch.zeros(6, dtype=R.dtype), R_, t_)

    def deviation(R_: Tensor, t_: Tensor) -> Tensor:
        return pose_deviation(R_, t_, R_ref, t_ref) if prior is not None else torch.zeros(n, 6, dtype=R.dtype)

    def cost(r: Tensor, R_: Tensor, t_: Tensor) -> Tensor:
        data_cost = scale**2 * (geman_mcclure(r.square(), scale) * valid).sum(1)
        return data_cost + (precision * deviation(R_, t_).square()).sum(1)

    lam = torch.full((n,), damping, dtype=R.dtype)
    r = residual_fn(R, t, *data) if n else torch.zeros(valid.shape, dtype=R.dtype)
    for _ in range(n_iters if n else 0):
        J, r = jacobian_fn(R, t, *data)  # (N, M, 6), (N, M)
        w = geman_mcclure_weight(r.square(), scale) * valid
        A = torch.einsum("nmi,nm,nmj->nij", J, w, J)
        b = torch.einsum("nmi,nm->ni", J, w * r)
        if prior is not None:  # its Jacobian: ~identity in omega near the reference, exact in v
            J_prior = deviation_jacobian(t, t_ref)
            A = A + torch.einsum("nki,nk,nkj->nij", J_prior, precision, J_prior)
            b = b + torch.einsum("nki,nk->ni", J_prior, precision * deviation(R, t))
        diag = A.diagonal(dim1=1, dim2=2)
        ridge = RIDGE * diag.mean(1, keepdim=True) + 1e-30
        system = A + torch.diag_embed(lam[:, None] * diag + ridge)
        delta = -torch.linalg.solve(system, b)
        R_new, t_new = apply_pose_update(R, t, delta)
        r_new = residual_fn(R_new, t_new, *data)
        accept = cost(r_new, R_new, t_new) <= cost(r, R, t)
        R = torch.where(accept[:, None, None], R_new, R)
        t = torch.where(accept[:, None], t_new, t)
        r = torch.where(accept[:, None], r_new, r)
        lam = torch.where(accept, lam * 0.3, lam * 10.0).clamp(1e-9, 1e9)
    return R, t, r


def pose_deviation(R: Tensor, t: Tensor, R_ref: Tensor, t_ref: Tensor) -> Tensor:
    """(omega, shift, depth) (N, 6) of (R, t) from the reference pose: omega from the antisymmetric part of
    ``R R_ref^T`` (sin(angle) * axis: exact to first order, ``apply_pose_update``'s convention), the image
    position's shift as metres at the reference depth, ``z_ref * (x, y) / z - (x_ref, y_ref)``, and the depth
    change ``z - z_ref``. Moving along the reference's viewing ray costs depth only: a box fixes where an object
    is seen better than how far it is, and a prior on camera x, y held an off-axis object's depth back."""
    M = R @ R_ref.transpose(1, 2)
    omega = 0.5 * torch.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0], M[:, 1, 0] - M[:, 0, 1]], -1)
    z, z_ref = t[:, 2:], t_ref[:, 2:]
    return torch.cat([omega, z_ref * t[:, :2] / z - t_ref[:, :2], z - z_ref], dim=-1)


def deviation_jacobian(t: Tensor, t_ref: Tensor) -> Tensor:
    """(N, 6, 6) Jacobian of ``pose_deviation`` with respect to the update (omega, v) at (R, t): the identity in
    omega (to first order near the reference), and in v the derivative of ``z_ref * (x, y) / z`` and z."""
    n = len(t)
    J = torch.eye(6, dtype=t.dtype).repeat(n, 1, 1)
    z, ratio = t[:, 2], t_ref[:, 2] / t[:, 2]
    J[:, 3, 3] = J[:, 4, 4] = ratio
    J[:, 3, 5], J[:, 4, 5] = -ratio * t[:, 0] / z, -ratio * t[:, 1] / z
    return J


def inlier_rms(r: Tensor, valid: Tensor, scale: float) -> Tensor:
    """RMS (N,) of the valid residuals with |r| < scale (0 where there are none)."""
    inlier = valid & (r.abs() < scale)
    count = inlier.sum(1)
    return torch.sqrt((r.square() * inlier).sum(1) / count.clamp(min=1))
