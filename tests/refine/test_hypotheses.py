"""Shared refinement pieces: silhouette contours against an analytic disc, pixel sampling, lifting to the
model surface (trimesh), the pose update (scipy), rotation projection, input checks."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from ssd6d.geometry.rotation import nearest_rotation
from ssd6d.refine.hypotheses import check_hypotheses, render_hypotheses
from ssd6d.refine.pose_update import apply_pose_update
from ssd6d.refine.silhouette import (
    contour_geometry,
    contour_mask,
    lift_to_model,
    sample_pixels,
    with_small_holes_filled,
)
from ssd6d.render.renderer import Renderer

H, W = 90, 120
K = np.array([[150.0, 0.0, 60.2], [0.0, 150.0, 44.7], [0.0, 0.0, 1.0]])


def disc_mask(centre=(55.3, 41.8), radius=20.4) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(H).double(), torch.arange(W).double(), indexing="ij")
    return (((u - centre[0]) ** 2 + (v - centre[1]) ** 2) < radius**2)[None]


def silhouette_contour(masks):
    """Every contour pixel of each mask (a single mask here): flat indices (N, M), normals, edge offsets."""
    index = contour_mask(masks).reshape(len(masks), -1).nonzero()[:, 1][None]
    return (index, *contour_geometry(masks, index))


def test_silhouette_contour_of_a_disc_has_radial_normals_and_subpixel_edges():
    centre, radius = torch.tensor([55.3, 41.8]), 20.4
    index, normals, edge_offset = silhouette_contour(disc_mask())
    uv = torch.stack([index[0] % W, index[0] // W], -1).double()
    radial = torch.nn.functional.normalize(uv - centre, dim=-1)
    n = normals[0]
    cosine = (n * radial).sum(-1)  # a rasterised circle's normals wobble by a few degrees
    assert cosine.min() > np.cos(np.radians(15)) and cosine.mean() > np.cos(np.radians(5))
    edge = uv + edge_offset[0, :, None] * n
    distance = (edge - centre).norm(dim=-1)
    assert (distance - radius).abs().mean() < 0.2 and (distance - radius).abs().max() < 0.6
    assert ((uv - centre).norm(dim=-1) < radius).all()  # inner contour: pixels of the silhouette


def test_silhouette_cut_by_the_image_border_has_no_contour_on_the_border():
    mask = torch.zeros(1, H, W, dtype=torch.bool)
    mask[0, :, : W // 2] = True  # fills the left half, touching three borders
    index, normals, _ = silhouette_contour(mask)
    assert (index[0] % W).unique().tolist() == [W // 2 - 1]
    middle = (index[0] == (H // 2) * W + W // 2 - 1).nonzero()[0, 0]
    torch.testing.assert_close(normals[0, middle], torch.tensor([1.0, 0.0], dtype=torch.float64), atol=1e-5, rtol=0)


def test_holes_under_the_share_are_filled_in_each_silhouette_on_its_own():
    """A disc with a small hole (4 px) and a large one (100 px of ~1300), in the first of three masks (the
    first and last of a stack are the ones a 3D fill would take for border), a small one in the last, and a
    notch open to the outside in the middle mask: only the small holes are filled at 5 %, all at 1, none at 0."""
    masks = disc_mask().repeat(3, 1, 1)
    masks[0, 30:32, 50:52] = False
    masks[0, 38:48, 53:63] = False
    masks[2, 38:40, 52:54] = False
    masks[1, 40:42, 60:80] = False  # reaches past the disc's edge (radius 20 about u = 55): not a hole
    filled = with_small_holes_filled(masks, 0.05)
    assert filled[0, 30:32, 50:52].all() and not filled[0, 38:48, 53:63].any() and filled[2, 38:40, 52:54].all()
    assert torch.equal(filled[1], masks[1])
    assert torch.equal(with_small_holes_filled(masks, 1.0)[0], disc_mask()[0])
    assert torch.equal(with_small_holes_filled(masks, 0.0), masks)
    assert torch.equal(contour_mask(filled)[2], contour_mask(disc_mask())[0])  # the small hole's rim is gone


def test_sample_pixels_draws_distinct_mask_pixels_and_pads():
    mask = torch.zeros(2, H, W, dtype=torch.bool)
    mask[0, 10:20, 10:20] = True  # 100 pixels
    mask[1, 5, 7:12] = True  # 5 pixels
    uv, index, valid = sample_pixels(mask, 50, torch.Generator().manual_seed(0))
    assert valid.sum(1).tolist() == [50, 5]
    for k in range(2):
        picked = index[k][valid[k]]
        assert len(picked.unique()) == len(picked)
        assert mask[k].reshape(-1)[picked].all()
        torch.testing.assert_close(uv[k][valid[k]], torch.stack([picked % W, picked // W], -1).double())


def test_lifted_rendered_pixels_lie_on_the_model_surface():
    centre = np.array([0.01, -0.005, 0.02])  # model frame; the sphere is off the model origin
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    mesh.apply_translation(centre)
    R = torch.as_tensor(Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix())[None]
    t = torch.tensor([[0.01, 0.02, 0.5]], dtype=torch.float64)
    with Renderer({3: mesh}, W, H) as renderer:
        renders = render_hypotheses(renderer, [3], R, t, torch.as_tensor(K))
    uv, index, valid = sample_pixels(renders.masks, 200, torch.Generator().manual_seed(1))
    X = lift_to_model(uv, renders.depth.reshape(1, -1).gather(1, index).double(), torch.as_tensor(K), R, t)
    distance = np.linalg.norm(X[0][valid[0]].numpy() - centre, axis=1)
    assert valid.all() and np.abs(distance - 0.05).max() < 5e-4  # facets are < 0.1 mm inside the sphere


def test_apply_pose_update_matches_scipy():
    rng = np.random.default_rng(0)
    R = torch.as_tensor(Rotation.random(4, random_state=rng).as_matrix())
    t = torch.as_tensor(rng.normal(size=(4, 3)))
    delta = torch.as_tensor(rng.normal(size=(4, 6)) * 0.3)
    R_new, t_new = apply_pose_update(R, t, delta)
    expected = Rotation.from_rotvec(delta[:, :3].numpy()).as_matrix() @ R.numpy()
    np.testing.assert_allclose(R_new.numpy(), expected, atol=1e-12)
    np.testing.assert_allclose(t_new.numpy(), (t + delta[:, 3:]).numpy(), atol=0)


def test_nearest_rotation_projects_rounded_rotations():
    R = Rotation.random(3, random_state=1).as_matrix()
    rounded = torch.as_tensor(np.round(R, 3))
    projected = nearest_rotation(rounded)
    eye = torch.eye(3, dtype=torch.float64).expand(3, 3, 3)
    torch.testing.assert_close(projected.transpose(1, 2) @ projected, eye, atol=1e-12, rtol=0)
    assert (torch.linalg.det(projected) > 0).all() and (projected - torch.as_tensor(R)).abs().max() < 2e-3


def test_check_hypotheses_errors():
    pose = (np.eye(3)[None], np.array([[0.0, 0.0, 0.4]]))
    with pytest.raises(ValueError, match=r"single \(3, 3\)"):
        check_hypotheses(np.stack([K, K]), *pose, [1], (H, W))
    with pytest.raises(ValueError, match="non-finite"):
        check_hypotheses(K, pose[0], np.array([[0.0, np.nan, 0.4]]), [1], (H, W))
    with pytest.raises(ValueError, match="not a rotation"):
        check_hypotheses(K, 1.02 * pose[0], pose[1], [1], (H, W))
    with pytest.raises(ValueError, match="for 2 obj_ids"):
        check_hypotheses(K, *pose, [1, 2], (H, W))