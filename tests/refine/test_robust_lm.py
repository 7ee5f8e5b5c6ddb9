"""Robust Levenberg-Marquardt: Geman-McClure weights against autograd, recovery of a known pose from
point-to-line residuals with outliers, masked entries ignored."""

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ssd6d.refine.robust_lm import geman_mcclure, geman_mcclure_weight, robust_lm

K = torch.tensor([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_geman_mcclure_weight_is_the_scaled_derivative():
    s = torch.linspace(0, 50, 101, dtype=torch.float64, requires_grad=True)
    scale = 3.0
    (grad,) = torch.autograd.grad((scale**2 * geman_mcclure(s, scale)).sum(), s)
    torch.testing.assert_close(geman_mcclure_weight(s.detach(), scale), grad)
    assert geman_mcclure_weight(torch.tensor(0.0), scale) == 1.0


def project(R, t, X):
    p = X @ R.transpose(-1, -2) + t[:, None]
    return (p @ K.T)[..., :2] / p[..., 2:]


def residual(R, t, X, target, normal):
    return ((project(R, t, X) - target) * normal).sum(-1)


def test_robust_lm_recovers_poses_from_point_to_line_residuals_with_outliers():
    rng = np.random.default_rng(0)
    n, m = 3, 120
    R_true = torch.as_tensor(Rotation.random(n, random_state=rng).as_matrix())
    t_true = torch.as_tensor(np.c_[rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(0.4, 0.6, n)])
    X = torch.as_tensor(rng.normal(size=(n, m, 3)) * 0.04)
    normal = torch.nn.functional.normalize(torch.as_tensor(rng.normal(size=(n, m, 2))), dim=-1)
    target = project(R_true, t_true, X)
    outlier = torch.as_tensor(rng.random((n, m)) < 0.25)
    shift = torch.as_tensor(rng.uniform(20, 60, (n, m, 2)) * rng.choice([-1, 1], (n, m, 2)))  # pixels
    target = torch.where(outlier[..., None], target + shift, target)
    valid = torch.ones(n, m, dtype=torch.bool)
    valid[:, :10] = False
    target[:, :10] = 1e6  # masked entries must not matter
    R0 = torch.as_tensor(Rotation.from_rotvec(rng.normal(size=(n, 3)) * 0.1).as_matrix()) @ R_true
    t0 = t_true + torch.as_tensor(rng.normal(size=(n, 3)) * 0.01)
    R, t, r = robust_lm(residual, R0, t0, (X, target, normal), valid, scale=2.0, n_iters=40)
    # Geman-McClure never ignores an outlier completely (weight ~1e-4 at 10 sigma): a ~10 um bias remains.
    assert (t - t_true).norm(dim=1).max() < 1e-4
    assert (R - R_true).abs().max() < 1e-3
    assert r[valid & ~outlier].abs().max() < 0.05  # pixels


def test_the_contour_jacobian_written_out_equals_forward_mode_ad():
    """The refinement's hand-written Jacobian (``robust_lm``'s ``jacobian_fn``) against forward-mode AD of the
    same residual under the same first-order update, a point behind the camera (clamped depth) included."""
    from kornia.geometry.conversions import axis_angle_to_rotation_matrix, vector_to_skew_symmetric_matrix
    from torch.func import jacfwd

    from ssd6d.refine.contour import _contour_jacobian, _contour_residual

    generator = torch.Generator().manual_seed(0)
    N, M = 3, 40
    R = axis_angle_to_rotation_matrix(torch.randn(N, 3, generator=generator, dtype=torch.float64))
    t = torch.randn(N, 3, generator=generator, dtype=torch.float64) * 0.1 + torch.tensor([0.0, 0.0, 0.8],
                                                                                        dtype=torch.float64)
    X = torch.randn(N, M, 3, generator=generator, dtype=torch.float64) * 0.05
    X[0, 0] = R[0].T @ (torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64) - t[0])  # at z = -0.2 in the camera
    focal_normal = torch.randn(N, M, 2, generator=generator, dtype=torch.float64) * 500
    offset = torch.randn(N, M, generator=generator, dtype=torch.float64) * 10

    def shared_update(delta):
        R_first_order = R + vector_to_skew_symmetric_matrix(delta[None, :3]) @ R
        return _contour_residual(R_first_order, t + delta[3:], X, focal_normal, offset)

    expected = jacfwd(shared_update)(torch.zeros(6, dtype=torch.float64))
    J, r = _contour_jacobian(R, t, X, focal_normal, offset)
    assert J.shape == (N, M, 6) and J.abs().max() > 1.0
    assert torch.allclose(J, expected, rtol=1e-9, atol=1e-9)
    assert torch.allclose(r, _contour_residual(R, t, X, focal_normal, offset), rtol=1e-12, atol=1e-12)
    assert J[0, 0, 5] == 0 and expected[0, 0, 5] == 0 and J[1, 0, 5] != 0  # behind the camera: no depth gradient


def test_the_prior_charges_depth_only_along_the_reference_ray_and_its_jacobian_is_exact():
    """``pose_deviation``'s translation part is the image shift (metres at the reference depth) and the depth
    change: moving an off-axis pose along its ray costs no shift; ``deviation_jacobian`` matches finite
    differences under ``apply_pose_update``."""
    from ssd6d.refine.pose_update import apply_pose_update
    from ssd6d.refine.robust_lm import deviation_jacobian, pose_deviation

    R = torch.as_tensor(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix())[None]
    t_ref = torch.tensor([[0.25, -0.15, 1.0]], dtype=torch.float64)
    along_ray = pose_deviation(R, t_ref * 1.1, R, t_ref)[0]
    assert along_ray[:5].abs().max() < 1e-12 and abs(along_ray[5].item() - 0.1) < 1e-12
    sideways = pose_deviation(R, t_ref + torch.tensor([[0.01, 0.0, 0.0]], dtype=torch.float64), R, t_ref)[0]
    assert abs(sideways[3].item() - 0.01) < 1e-12 and sideways[4:].abs().max() < 1e-12

    t = t_ref + torch.tensor([[0.02, 0.01, -0.1]], dtype=torch.float64)
    columns = []
    for k in range(6):
        delta = torch.zeros(1, 6, dtype=torch.float64)
        delta[0, k] = 1e-7
        moved = pose_deviation(*apply_pose_update(R, t, delta), R, t_ref)
        columns.append((moved - pose_deviation(R, t, R, t_ref)) / 1e-7)
    numeric = torch.stack(columns, -1)[0]
    # omega's rows are the identity to first order near the reference (R = R_ref here); v's are exact
    torch.testing.assert_close(deviation_jacobian(t, t_ref)[0], numeric, atol=1e-6, rtol=1e-6)


def test_a_tight_image_shift_prior_lets_an_off_axis_pose_move_along_its_ray():
    """Points that fix the pose, an off-axis start 8 % too far along the true ray, a prior of 2 mm on the image
    shift and 0.3 m on depth: the depth converges (a prior on camera x, y held it back: the step along the
    ray moves x and y by 8 % of theirs)."""
    rng = np.random.default_rng(1)
    n, m = 2, 80
    R_true = torch.as_tensor(Rotation.random(n, random_state=rng).as_matrix())
    t_true = torch.tensor([[0.3, 0.2, 1.0], [-0.25, 0.15, 0.9]], dtype=torch.float64)
    X = torch.as_tensor(rng.normal(size=(n, m, 3)) * 0.04)
    normal = torch.nn.functional.normalize(torch.as_tensor(rng.normal(size=(n, m, 2))), dim=-1)
    target = project(R_true, t_true, X)
    valid = torch.ones(n, m, dtype=torch.bool)
    t0 = t_true * 1.08
    sigma = torch.tensor([0.3, 0.3, 0.3, 0.002, 0.002, 0.3], dtype=torch.float64)
    _, t, _ = robust_lm(residual, R_true, t0, (X, target, normal), valid, scale=3.0, n_iters=20,
                        prior=(R_true, t0, sigma))
    assert ((t[:, 2] / t_true[:, 2]) - 1).abs().max() < 0.01, t / t_true
