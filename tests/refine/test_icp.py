"""RGB-D projective ICP: depth surface normals against an analytic plane, convergence on synthetic LM-O
depth (noiseless, noisy with an occluder, with holes), degenerate depth maps."""

import numpy as np
import pytest
import torch

from refine.refine_scenes import HEIGHT, OBJ_IDS, WIDTH, K, perturb
from ssd6d.eval.pose import add
from ssd6d.refine import RefineStatus, refine_rgbd
from ssd6d.refine.icp import depth_surface


def plane_depth(normal: np.ndarray, offset: float) -> torch.Tensor:
    """Depth (H, W) of the plane n . x = offset seen through K: z = offset / (n . K^-1 [u, v, 1])."""
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    return torch.from_numpy(offset / (rays @ normal)).float()


def test_depth_surface_of_a_plane_has_the_plane_normal_and_points():
    normal = np.array([0.3, -0.2, -1.0])
    normal /= np.linalg.norm(normal)
    depth = plane_depth(normal, -0.6)
    surface = depth_surface(depth[None], torch.as_tensor(K))
    inner = surface.valid[0]
    assert inner[2:-2, 2:-2].all()  # every pixel away from the border
    assert not inner[0].any() and not inner[:, -1].any()  # the 3x3 support leaves the image there
    cosine = (surface.normals[0][inner] @ torch.as_tensor(normal)).abs()
    assert cosine.min() > 1 - 1e-5
    np.testing.assert_allclose(surface.points[0][inner].numpy() @ normal, -0.6, atol=1e-5)


def test_depth_surface_rejects_holes_and_depth_jumps():
    depth = torch.full((HEIGHT, WIDTH), 0.8)
    depth[:, WIDTH // 2 :] = 0.5  # an occlusion boundary
    depth[100, 60] = 0.0  # a hole
    valid = depth_surface(depth[None], torch.as_tensor(K)).valid[0]
    assert not valid[:, WIDTH // 2 - 1 : WIDTH // 2 + 1].any()
    assert not valid[99:102, 59:62].any()
    assert valid[50, 30] and valid[50, WIDTH - 30]


def punch_holes(depth: torch.Tensor, count: int, size: int, generator: torch.Generator) -> torch.Tensor:
    """depth with ``count`` square holes of ``size`` pixels at random places (a sensor's missing blobs)."""
    depth = depth.clone()
    corners = torch.rand(count, 2, generator=generator) * torch.tensor([HEIGHT - size, WIDTH - size])
    for row, col in corners.long().tolist():
        depth[row : row + size, col : col + size] = 0.0
    return depth


def icp_cases(make_scene, templates, models, seed, n_scenes, per_scene, noise=0.0, occluder=False, holes=0):
    rng = np.random.default_rng(seed)
    noise_rng = torch.Generator().manual_seed(seed)
    before, after, status = [], [], []
    for i in range(n_scenes):
        scene = make_scene(rng, OBJ_IDS[i % len(OBJ_IDS)], occluder=occluder)
        depth = scene.depth
        depth = torch.where(depth > 0, depth + noise * torch.randn(depth.shape, generator=noise_rng), 0.0)
        depth = punch_holes(depth, holes, 8, noise_rng)
        R0, t0 = perturb(rng, scene.R, scene.t, per_scene)
        result = refine_rgbd(depth, K, R0, t0, [scene.obj_id] * per_scene, templates)
        points = models[scene.obj_id].mesh.vertices
        before.append(add(R0, t0, scene.R, scene.t, points))
        after.append(add(result.R, result.t, scene.R, scene.t, points))
        status.append(result.status)
    return torch.cat(before), torch.cat(after), torch.cat(status)


def test_refine_rgbd_converges_on_noiseless_depth(make_scene, refine_templates, eval_models):
    before, after, status = icp_cases(
        make_scene, refine_templates, eval_models, seed=0, n_scenes=5, per_scene=4
    )
    assert (status == RefineStatus.OK).double().mean() >= 0.9
    assert after.median() < 0.001, after.tolist()  # measured 0.03 mm
    assert (after < before).double().mean() >= 0.8


def test_refine_rgbd_with_noise_occluder_and_holes(make_scene, refine_templates, eval_models):
    # 1 mm Gaussian depth noise, a bar halfway to the camera over part of each object, 300 holes of 8 x 8 pixels.
    before, after, _ = icp_cases(
        make_scene,
        refine_templates,
        eval_models,
        seed=1,
        n_scenes=5,
        per_scene=4,
        noise=0.001,
        occluder=True,
        holes=300,
    )
    # A few hypotheses of the can and the duck slide along their rotationally near-symmetric surfaces
    # or lose their correspondences (flagged, unchanged): point-to-plane ICP's known weak spot.
    assert torch.isfinite(after).all()
    assert (after < before).double().mean() >= 0.75, after.tolist()
    assert after.median() < 0.002, after.tolist()


@pytest.mark.slow
def test_refine_rgbd_on_more_scenes(make_scene, refine_templates, eval_models):
    before, after, _ = icp_cases(
        make_scene, refine_templates, eval_models, seed=2, n_scenes=20, per_scene=4, noise=0.001, occluder=True
    )
    assert (after < before).double().mean() >= 0.75
    assert after.median() < 0.002


def test_refine_rgbd_flags_empty_or_missing_depth_and_keeps_the_pose(make_scene, refine_templates):
    rng = np.random.default_rng(3)
    scene = make_scene(rng, 6)
    R0, t0 = perturb(rng, scene.R, scene.t, 2)
    R0 = np.concatenate([R0, scene.R[None]])
    t0 = np.concatenate([t0, [[4.0, 0.0, 0.5]]])  # the last one is far outside the image
    for depth in (torch.zeros(HEIGHT, WIDTH), torch.where(scene.depth < scene.t[2] + 0.05, 0.0, scene.depth)):
        # all zeros; or a hole exactly where the object is (only the table remains, 25 cm behind)
        result = refine_rgbd(depth, K, R0, t0, [6, 6, 6], refine_templates)
        assert result.status.tolist() == [RefineStatus.FEW_CORRESPONDENCES] * 2 + [RefineStatus.OUTSIDE_IMAGE]
        torch.testing.assert_close(result.t, torch.as_tensor(t0), rtol=0, atol=0)
        torch.testing.assert_close(result.R, torch.as_tensor(R0), rtol=0, atol=1e-12)
        assert torch.isfinite(result.residual).all()


def test_refine_rgbd_bad_input(refine_templates):
    pose = (np.eye(3)[None], np.array([[0.0, 0.0, 0.4]]))
    with pytest.raises(ValueError, match=">= 0"):
        refine_rgbd(torch.full((HEIGHT, WIDTH), -1.0), K, *pose, [1], refine_templates)
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        refine_rgbd(torch.zeros(1, HEIGHT, WIDTH), K, *pose, [1], refine_templates)
    with pytest.raises(KeyError, match="no templates for object 3"):
        refine_rgbd(torch.zeros(HEIGHT, WIDTH), K, *pose, [3], refine_templates)
