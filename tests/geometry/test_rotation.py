"""(view, in-plane) <-> rotation and ray rotations: scipy references, round trip bound, gradcheck, bad input."""

import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ssd6d.geometry.rotation import (
    check_rotation,
    geodesic_angle,
    lookat_rotation,
    nearest_view_inplane,
    ray_relative_rotation,
    ray_rotation,
    rotation_from_view_inplane,
)
from ssd6d.geometry.views import LEVEL3_COVERING_RADIUS, inplane_angles, view_sphere


def random_hemisphere(n, seed):
    generator = torch.Generator().manual_seed(seed)
    views = torch.nn.functional.normalize(torch.randn(n, 3, generator=generator, dtype=torch.float64), dim=1)
    views[:, 2] = views[:, 2].abs()
    return views, generator


def test_lookat_is_a_camera_on_the_view_with_object_z_up():
    views, _ = random_hemisphere(500, 0)
    R = lookat_rotation(views)
    check_rotation(R, atol=1e-9)
    # Camera centre -R^T t for t = (0, 0, d) lies at d * view: the optical axis is -view.
    assert torch.allclose(R[:, 2, :], -views, atol=1e-12)
    # Image "up" (-y) is the normalised projection of object +z: object z has no x component and a
    # non-positive y component (points up in the image).
    z_in_camera = R[:, :, 2]
    assert torch.allclose(z_in_camera[:, 0], torch.zeros(500, dtype=torch.float64), atol=1e-12)
    assert (z_in_camera[:, 1] <= 1e-12).all()


def test_lookat_hand_computed_and_pole():
    # Camera at -y looking along +y: x_cam = x_obj, y_cam = -z_obj, z_cam = y_obj.
    expected = torch.tensor([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=torch.float64)
    assert torch.allclose(
        lookat_rotation(torch.tensor([0.0, -1, 0], dtype=torch.float64)), expected, atol=1e-12
    )
    # At the pole the fallback up (+y object) equals the limit approaching from the -y side.
    pole = lookat_rotation(torch.tensor([0.0, 0, 1], dtype=torch.float64))
    near = lookat_rotation(torch.tensor([0.0, -1e-5, 1], dtype=torch.float64))
    assert torch.allclose(pole, near, atol=1e-4)
    assert torch.allclose(pole, torch.diag(torch.tensor([1.0, -1, -1], dtype=torch.float64)))


def test_inplane_composition_against_scipy():
    views, generator = random_hemisphere(200, 1)
    angles = (torch.rand(200, generator=generator, dtype=torch.float64) * 2 - 1) * math.pi
    R = rotation_from_view_inplane(views, angles).numpy()
    lookat = lookat_rotation(views).numpy()
    expected = Rotation.from_rotvec(np.stack([0 * angles, 0 * angles, angles], 1)) * Rotation.from_matrix(
        lookat
    )
    assert np.allclose(R, expected.as_matrix(), atol=1e-10)
    # Positive angle turns image content from +x towards +y: a point on +x of the camera goes to +y.
    R90 = rotation_from_view_inplane(views[:1], torch.tensor([math.pi / 2], dtype=torch.float64))[0]
    assert torch.allclose(
        R90 @ lookat_rotation(views[0]).T @ torch.tensor([1.0, 0, 0], dtype=torch.float64),
        torch.tensor([0.0, 1, 0], dtype=torch.float64),
        atol=1e-12,
    )


def test_geodesic_angle_against_scipy():
    a = Rotation.random(300, random_state=2)
    b = Rotation.random(300, random_state=3)
    ours = geodesic_angle(torch.from_numpy(a.as_matrix()), torch.from_numpy(b.as_matrix())).numpy()
    assert np.allclose(ours, (a * b.inv()).magnitude(), atol=1e-9)
    tiny = Rotation.from_rotvec([1e-7, 0, 0]).as_matrix()
    assert geodesic_angle(torch.from_numpy(tiny), torch.eye(3, dtype=torch.float64)).item() == pytest.approx(
        1e-7, rel=1e-5
    )


def test_exact_pairs_are_recovered():
    views, inplane = view_sphere(3).double(), inplane_angles().double()
    vi = torch.arange(337) % 337
    ii = torch.arange(337) % 19
    R = rotation_from_view_inplane(views[vi], inplane[ii])
    labels = nearest_view_inplane(R, views, inplane)
    assert torch.equal(labels.view_idx, vi) and torch.equal(labels.inplane_idx, ii)
    assert labels.in_range.all() and labels.angular_error.max() < 1e-6


def test_round_trip_bound():
    """Random R in the binned range land within covering radius + half a step of their label."""
    views, inplane = view_sphere(3).double(), inplane_angles().double()
    true_views, generator = random_hemisphere(20_000, 4)
    angles = (torch.rand(20_000, generator=generator, dtype=torch.float64) * 2 - 1) * math.radians(45)
    R = rotation_from_view_inplane(true_views, angles)
    labels = nearest_view_inplane(R, views, inplane)
    bound = LEVEL3_COVERING_RADIUS + math.radians(2.5)
    assert labels.angular_error[labels.in_range].max() <= bound
    # Only poses near the pole (where the look-at twist changes fast) or at the range's ends leave it.
    assert labels.in_range.float().mean() > 0.97
    out = ~labels.in_range
    assert ((true_views[out, 2] > 0.8) | (angles[out].abs() > math.radians(40))).all()
    # The bound is not loose by much (it is reached only when both terms peak together).
    assert labels.angular_error[labels.in_range].max() > math.radians(5.0)
    relabelled = rotation_from_view_inplane(views[labels.view_idx], inplane[labels.inplane_idx])
    assert torch.allclose(geodesic_angle(R, relabelled), labels.angular_error, atol=1e-9)


def test_in_range_flag():
    views, inplane = view_sphere(3).double(), inplane_angles().double()
    degrees = torch.tensor([44.0, 47.4, 47.6, -47.4, -47.6, 90.0, 180.0], dtype=torch.float64)
    view = torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64).expand(7, 3)  # an exact equator view
    labels = nearest_view_inplane(rotation_from_view_inplane(view, torch.deg2rad(degrees)), views, inplane)
    assert labels.in_range.tolist() == [True, True, False, True, False, False, False]
    assert labels.inplane_idx.tolist()[:5] == [18, 18, 18, 0, 0]


def test_gradcheck_rotation_from_view_inplane():
    view = torch.tensor([[0.3, -0.5, 0.8], [0.9, 0.1, 0.05]], dtype=torch.float64, requires_grad=True)
    angle = torch.tensor([0.2, -0.7], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rotation_from_view_inplane, (view, angle))


def test_check_rotation_rejects_non_rotations():
    R = torch.eye(3).repeat(4, 1, 1)
    check_rotation(R)
    scaled = R.clone()
    scaled[2] *= 1.1
    with pytest.raises(ValueError, match=r"R\[2\] is not a rotation matrix: max \|R\^T R - I\| = 0.21"):
        check_rotation(scaled)
    reflected = R.clone()
    reflected[1, 0, 0] = -1
    with pytest.raises(ValueError, match=r"det = -1"):
        nearest_view_inplane(reflected, view_sphere(1), inplane_angles())
    with pytest.raises(ValueError, match="shape"):
        check_rotation(torch.eye(4))
    with pytest.raises(ValueError, match="non-finite"):
        check_rotation(torch.full((3, 3), float("nan")))


def random_rays(n, seed):
    """(n, 3) unnormalised directions in front of the camera, up to ~80 deg off the optical axis."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.2
    return torch.from_numpy(d * rng.uniform(0.3, 2.0, size=(n, 1)))


def test_ray_rotation_takes_the_optical_axis_onto_the_ray():
    d = random_rays(200, 0)
    R = ray_rotation(d)
    check_rotation(R, atol=1e-12)
    e_z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert torch.allclose(R @ e_z, d / d.norm(dim=-1, keepdim=True), atol=1e-12)


def test_ray_rotation_is_the_smallest_rotation():
    """Axis perpendicular to both the optical axis and the ray, angle the angle between them (scipy's
    rotation vector), and equal to scipy's align_vectors (the least-rotation alignment of one vector)."""
    d = random_rays(200, 1)
    unit = (d / d.norm(dim=-1, keepdim=True)).numpy()
    rotvec = Rotation.from_matrix(ray_rotation(d).numpy()).as_rotvec()
    angle = np.linalg.norm(rotvec, axis=1)
    np.testing.assert_allclose(angle, np.arccos(np.clip(unit[:, 2], -1, 1)), atol=1e-9)
    axis = rotvec / angle[:, None]
    np.testing.assert_allclose(axis[:, 2], 0.0, atol=1e-9)  # perpendicular to e_z
    np.testing.assert_allclose((axis * unit).sum(1), 0.0, atol=1e-9)  # perpendicular to the ray
    # right-handed: e_z x d points along the axis
    assert ((np.cross([0.0, 0.0, 1.0], unit) * axis).sum(1) > 0).all()
    for R, di in zip(ray_rotation(d[:20]).numpy(), unit[:20]):
        expected = Rotation.align_vectors(di[None], np.array([[0.0, 0.0, 1.0]]))[0].as_matrix()
        np.testing.assert_allclose(R, expected, atol=1e-10)


def test_ray_rotation_is_the_identity_on_the_axis_and_batched():
    eye = torch.eye(3, dtype=torch.float64)
    assert torch.equal(ray_rotation(torch.tensor([0.0, 0.0, 2.5], dtype=torch.float64)), eye)
    d = random_rays(12, 2).reshape(3, 4, 3)
    R = ray_rotation(d)
    assert R.shape == (3, 4, 3, 3)
    assert torch.allclose(R, ray_rotation(d.reshape(-1, 3)).reshape(3, 4, 3, 3))


def test_gradcheck_ray_rotation_and_ray_relative_rotation():
    d = random_rays(3, 3).requires_grad_(True)
    assert torch.autograd.gradcheck(ray_rotation, (d,))
    R = torch.from_numpy(Rotation.random(3, random_state=4).as_matrix()).requires_grad_(True)
    assert torch.autograd.gradcheck(ray_relative_rotation, (R, d))


def test_ray_relative_rotation_inverts_the_off_axis_correction():
    t = random_rays(50, 5)
    R = torch.from_numpy(Rotation.random(50, random_state=6).as_matrix())
    R_rel = ray_relative_rotation(R, t)
    check_rotation(R_rel, atol=1e-12)
    assert torch.allclose(ray_rotation(t) @ R_rel, R, atol=1e-12)
    assert torch.allclose(R_rel, ray_rotation(t).transpose(-1, -2) @ R)
    # on the optical axis the ray-relative pose is the pose itself
    on_axis = torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64)
    assert torch.allclose(ray_relative_rotation(R, on_axis.expand(50, 3)), R, atol=1e-15)
    # broadcast: one rotation at many positions
    assert ray_relative_rotation(R[0], t).shape == (50, 3, 3)
