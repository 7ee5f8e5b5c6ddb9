"""Verification scores: the ground truth outranks its perturbations (RGB on background photos, RGB-D on
noisy depth), textured background scores low, degenerate hypotheses score 0."""

import numpy as np
import pytest
import torch

from refine.refine_scenes import HEIGHT, OBJ_IDS, WIDTH, K, perturb
from ssd6d.refine import VerifyConfig, verify_rgb, verify_rgbd


def ranking_wins(make_scene, templates, verify, seed, n_scenes, per_scene, depth_noise=0.0):
    """Per perturbation, whether the ground truth scored higher."""
    rng = np.random.default_rng(seed)
    wins = []
    for i in range(n_scenes):
        scene = make_scene(rng, OBJ_IDS[i % len(OBJ_IDS)])
        R0, t0 = perturb(rng, scene.R, scene.t, per_scene)
        R = np.concatenate([scene.R[None], R0])
        t = np.concatenate([scene.t[None], t0])
        if verify is verify_rgb:
            score = verify_rgb(scene.image, K, R, t, [scene.obj_id] * (per_scene + 1), templates)
        else:
            depth = scene.depth + depth_noise * torch.randn(scene.depth.shape) * (scene.depth > 0)
            score = verify_rgbd(depth, K, R, t, [scene.obj_id] * (per_scene + 1), templates)
        assert ((score >= 0) & (score <= 1)).all()
        wins.append(score[0] > score[1:])
    return torch.cat(wins).double()


def test_verify_rgb_ranks_the_ground_truth_first(make_scene, refine_templates):
    assert (
        ranking_wins(make_scene, refine_templates, verify_rgb, seed=10, n_scenes=10, per_scene=4).mean() >= 0.9
    )


def test_verify_rgbd_ranks_the_ground_truth_first(make_scene, refine_templates):
    torch.manual_seed(0)
    wins = ranking_wins(
        make_scene, refine_templates, verify_rgbd, seed=11, n_scenes=5, per_scene=4, depth_noise=0.001
    )
    assert wins.mean() >= 0.9


def test_verify_rgb_is_low_on_texture_and_zero_off_image(make_scene, refine_templates):
    rng = np.random.default_rng(12)
    scene = make_scene(rng, 5)
    R = np.stack([scene.R] * 3)
    t = np.stack([scene.t, scene.t + [0.08, 0.0, 0.0], [3.0, 0.0, 0.4]])  # true; on background; off image
    score = verify_rgb(scene.image, K, R, t, [5] * 3, refine_templates)
    assert score[0] > 0.8
    assert score[1] < 0.6 * score[0]
    assert score[2] == 0
    flat = verify_rgb(torch.full((3, HEIGHT, WIDTH), 0.3), K, R[:1], t[:1], [5], refine_templates)
    assert flat.item() == 0


def test_verify_rgb_cos_power_counts_edges_across_the_outline_less(make_scene, refine_templates):
    """|cos| to a power: an outline lying on background texture, whose edges cross it at random angles, loses
    more of its score than the true outline, whose edges run along it."""
    rng = np.random.default_rng(12)
    scene = make_scene(rng, 5)
    R = np.stack([scene.R] * 2)
    t = np.stack([scene.t, scene.t + [0.08, 0.0, 0.0]])  # true; on background
    plain = verify_rgb(scene.image, K, R, t, [5] * 2, refine_templates)
    sharp = verify_rgb(scene.image, K, R, t, [5] * 2, refine_templates, VerifyConfig(cos_power=16.0))
    assert (sharp < plain).all()  # |cos| <= 1, and some edges are never exactly along the outline
    assert sharp[0] > 0.5  # the true outline's edges run along it
    assert sharp[1] / sharp[0] < 0.7 * (plain[1] / plain[0])
    with pytest.raises(ValueError, match="cos_power"):
        VerifyConfig(cos_power=0.0)


def test_verify_rgbd_zero_without_depth_and_for_a_floating_hypothesis(make_scene, refine_templates):
    rng = np.random.default_rng(13)
    scene = make_scene(rng, 1)
    R = np.stack([scene.R] * 2)
    t = np.stack([scene.t, scene.t - [0.0, 0.0, 0.05]])  # true; 5 cm in front of the measured surface
    score = verify_rgbd(scene.depth, K, R, t, [1, 1], refine_templates)
    assert score[0] > 0.9 and score[1] < 0.1
    assert (verify_rgbd(torch.zeros(HEIGHT, WIDTH), K, R, t, [1, 1], refine_templates) == 0).all()


def test_verify_rgb_interior_edges_tell_apart_poses_with_one_outline():
    """A box whose colour changes off its centre, seen face-on, and the same box turned 180 deg about its view
    axis: one outline, so the outline's score ties; its interior edge points tell them apart."""
    from scipy.spatial.transform import Rotation

    from refine.test_templates import WITH_INTERIOR, two_coloured_box
    from ssd6d.refine import Templates, VerifyConfig
    from ssd6d.render.renderer import Renderer

    mesh = two_coloured_box()
    templates = Templates.build({3: mesh}, WITH_INTERIOR, cache_dir=None)
    true = Rotation.from_euler("xyz", [3, -2, 10], degrees=True)
    R = np.stack([true.as_matrix(), (true * Rotation.from_euler("z", 180, degrees=True)).as_matrix()])
    t = np.array([[0.01, 0.0, 0.45]] * 2)
    with Renderer({3: mesh}, WIDTH, HEIGHT) as renderer:
        render = renderer.render([3], R[:1], t[:1], K)
    image = np.where(render.masks_full[0][..., None], render.rgb, 0.5)
    image = torch.from_numpy(image).permute(2, 0, 1).float()
    outline = verify_rgb(image, K, R, t, [3, 3], templates)
    both = verify_rgb(image, K, R, t, [3, 3], templates, VerifyConfig(interior_weight=1.0))
    assert outline[0] > 0.5 and (outline[0] - outline[1]).abs() < 0.05
    assert both[0] > both[1] + 0.1
