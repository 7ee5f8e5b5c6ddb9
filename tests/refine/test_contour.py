"""RGB contour refinement on synthetic LM-O scenes with known ground truth, and degenerate inputs."""

import numpy as np
import pytest
import torch

from refine.refine_scenes import HEIGHT, NEAR_TRUTH_PRIOR, OBJ_IDS, WIDTH, K, perturb
from ssd6d.eval.pose import add
from ssd6d.refine import RefineStatus, refine_rgb
from ssd6d.refine.config import RgbRefineConfig

NEAR_TRUTH = RgbRefineConfig(prior_sigma=NEAR_TRUTH_PRIOR)  # perturb()'s starts: 5-15 deg, 1-3 cm off


def refine_cases(make_scene, templates, models, seed: int, n_scenes: int, per_scene: int):
    """ADD (metres) before and after refining perturbed GT poses, and the statuses."""
    rng = np.random.default_rng(seed)
    before, after, status = [], [], []
    for i in range(n_scenes):
        scene = make_scene(rng, OBJ_IDS[i % len(OBJ_IDS)])
        R0, t0 = perturb(rng, scene.R, scene.t, per_scene)
        result = refine_rgb(scene.image, K, R0, t0, [scene.obj_id] * per_scene, templates, NEAR_TRUTH)
        points = models[scene.obj_id].mesh.vertices
        before.append(add(R0, t0, scene.R, scene.t, points))
        after.append(add(result.R, result.t, scene.R, scene.t, points))
        status.append(result.status)
    return torch.cat(before), torch.cat(after), torch.cat(status)


def check_improvement(before, after, status, max_median: float):
    assert (status == RefineStatus.OK).all()
    assert torch.isfinite(after).all()
    improved = (after < before).double().mean().item()
    assert improved >= 0.8, f"only {improved:.0%} of the cases improved: {after.tolist()}"
    assert after.median() <= 0.5 * before.median(), (before.median().item(), after.median().item())
    assert after.median() <= max_median, after.median().item()


def test_refine_rgb_lowers_add_on_synthetic_scenes(make_scene, refine_templates, eval_models):
    # 5 scenes (one per object) x 4 perturbations of 5-15 deg and 1-3 cm, over background photos.
    check_improvement(
        *refine_cases(make_scene, refine_templates, eval_models, seed=0, n_scenes=5, per_scene=4), max_median=0.005
    )  # measured 4.38 mm (robust scale 10 -> 2 px: 4.73)


@pytest.mark.slow
def test_refine_rgb_lowers_add_on_more_synthetic_scenes(make_scene, refine_templates, eval_models):
    check_improvement(
        *refine_cases(make_scene, refine_templates, eval_models, seed=1, n_scenes=20, per_scene=4), max_median=0.004
    )  # measured 3.78 mm (robust scale 10 -> 2 px: 4.11; rendered contours: 3.91)


def test_refine_rgb_keeps_the_true_pose(make_scene, refine_templates, eval_models):
    # Started at the ground truth, the optimum must not be somewhere else (no bias in the edge localisation
    # beyond the ~1 px a silhouette allows in depth: 1 px of a ~60 px object is ~7 mm at 0.4 m).
    rng = np.random.default_rng(5)
    scene = make_scene(rng, 5)
    result = refine_rgb(scene.image, K, scene.R[None], scene.t[None], [5], refine_templates)
    assert add(result.R, result.t, scene.R, scene.t, eval_models[5].mesh.vertices).item() < 0.005
    assert result.residual.item() < 1.0  # pixels
    assert result.n_correspondences.item() > 100


def test_refine_rgb_flags_degenerate_hypotheses_and_returns_them_unchanged(make_scene, refine_templates):
    rng = np.random.default_rng(2)
    scene = make_scene(rng, 1)
    R = np.stack([scene.R] * 3)
    t = np.stack([scene.t, [5.0, 0.0, 0.4], [0.0, 0.0, -0.4]])  # true, far outside the image, behind camera
    result = refine_rgb(scene.image, K, R, t, [1, 1, 1], refine_templates)
    assert result.status.tolist() == [RefineStatus.OK, RefineStatus.OUTSIDE_IMAGE, RefineStatus.OUTSIDE_IMAGE]
    torch.testing.assert_close(result.t[1:], torch.as_tensor(t[1:]), rtol=0, atol=0)
    torch.testing.assert_close(result.R[1:], torch.as_tensor(R[1:]), rtol=0, atol=1e-12)

    flat = torch.full((3, HEIGHT, WIDTH), 0.5)  # no edges anywhere
    R0, t0 = perturb(rng, scene.R, scene.t, 2)
    result = refine_rgb(flat, K, R0, t0, [1, 1], refine_templates)
    assert (result.status == RefineStatus.FEW_CORRESPONDENCES).all()
    torch.testing.assert_close(result.t, torch.as_tensor(t0), rtol=0, atol=0)
    assert torch.isfinite(result.R).all() and torch.isfinite(result.residual).all()


def test_refine_rgb_without_hypotheses_and_bad_input(refine_templates):
    image = torch.rand(3, HEIGHT, WIDTH)
    result = refine_rgb(image, K, np.zeros((0, 3, 3)), np.zeros((0, 3)), [], refine_templates)
    assert result.R.shape == (0, 3, 3) and result.status.shape == (0,)
    pose = (np.eye(3)[None], np.array([[0.0, 0.0, 0.4]]))
    with pytest.raises(KeyError, match=r"no templates for object 2 \(have \[1, 5, 6, 8, 9\]\)"):
        refine_rgb(image, K, *pose, [2], refine_templates)
    with pytest.raises(ValueError, match="not a rotation"):
        refine_rgb(image, K, 2 * np.eye(3)[None], pose[1], [1], refine_templates)
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        refine_rgb(image * 255, K, *pose, [1], refine_templates)
    with pytest.raises(ValueError, match="for 2 obj_ids"):
        refine_rgb(image, K, *pose, [1, 5], refine_templates)
