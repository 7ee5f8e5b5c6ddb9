"""refine_and_select: pools of hypotheses per detection, refined, scored, best kept."""

import numpy as np
import pytest
import torch

from refine.refine_scenes import HEIGHT, NEAR_TRUTH_PRIOR, WIDTH, K, perturb
from ssd6d.eval.pose import add
from ssd6d.refine import RefineConfig, RefineStatus, refine_and_select
from ssd6d.refine.config import PolishConfig, RgbRefineConfig
from ssd6d.refine.edges import image_edges
from ssd6d.refine.select import best_verified_depth, depth_factors, polished
from ssd6d.refine.verify import verify_rgb

NO_POLISH = PolishConfig(depth_search=0.0, n_rounds=0)


def test_refine_and_select_keeps_a_good_hypothesis_per_detection(make_scene, refine_templates, eval_models):
    rng = np.random.default_rng(20)
    scene = make_scene(rng, 9)
    # Two detections of the same object: a 3-hypothesis pool each, one of them hopeless (30 cm away).
    R0, t0 = perturb(rng, scene.R, scene.t, 6)
    t0[2] += [0.3, 0.0, 0.0]
    t0[3] += [0.0, 0.3, 0.0]
    R, t = R0.reshape(2, 3, 3, 3), t0.reshape(2, 3, 3)
    points = eval_models[9].mesh.vertices
    for refine, depth in (("rgb", None), ("rgbd", scene.depth), ("none", None)):
        selection = refine_and_select(
            scene.image, K, R, t, [9, 9], refine_templates, RefineConfig(mode=refine), depth=depth
        )
        assert selection.pool_R.shape == (2, 3, 3, 3) and selection.pool_score.shape == (2, 3)
        assert selection.index.tolist() != [2, 0]  # never the hopeless ones
        torch.testing.assert_close(selection.score, selection.pool_score.max(1).values)
        torch.testing.assert_close(selection.t, selection.pool_t[torch.arange(2), selection.index])
        error = add(selection.R, selection.t, scene.R, scene.t, points)
        if refine != "none":
            initial = add(R0, t0, scene.R, scene.t, points).reshape(2, 3).min(1).values
            assert (error < initial).all(), (refine, error.tolist(), initial.tolist())
        else:
            torch.testing.assert_close(selection.pool_t, torch.as_tensor(t))
            assert (selection.pool_status == RefineStatus.OK).all()


def test_refine_and_select_input_errors(refine_templates):
    image = torch.rand(3, HEIGHT, WIDTH)
    R, t = np.eye(3)[None, None], np.array([[[0.0, 0.0, 0.4]]])
    with pytest.raises(ValueError, match="needs a depth map"):
        refine_and_select(image, K, R, t, [1], refine_templates, RefineConfig(mode="rgbd"))
    with pytest.raises(ValueError, match="refine mode must be one of"):
        RefineConfig(mode="icp")
    with pytest.raises(ValueError, match=r"R \(N, P, 3, 3\)"):
        refine_and_select(image, K, R[0], t[0], [1], refine_templates)
    with pytest.raises(ValueError, match="P >= 1"):
        refine_and_select(image, K, np.zeros((1, 0, 3, 3)), np.zeros((1, 0, 3)), [1], refine_templates)
    empty = refine_and_select(image, K, np.zeros((0, 9, 3, 3)), np.zeros((0, 9, 3)), [], refine_templates)
    assert empty.R.shape == (0, 3, 3) and empty.pool_score.shape == (0, 9)


def test_depth_search_takes_each_pose_to_the_depth_that_verifies_best(make_scene, refine_templates):
    """The true pose pushed 8 % and 12 % deeper and 10 % nearer along its ray comes back within 2 %, with its
    image position kept and a better score."""
    rng = np.random.default_rng(21)
    scene = make_scene(rng, 9)
    t = torch.as_tensor(scene.t, dtype=torch.float64) * torch.tensor([[1.08], [1.12], [0.90]], dtype=torch.float64)
    R = torch.as_tensor(scene.R, dtype=torch.float64).expand(3, 3, 3)
    edges = image_edges(scene.image)

    def scores(R_, t_, factors=None):
        return verify_rgb(scene.image, K, R_, t_, [9] * len(R_), refine_templates, edges=edges, depth_factors=factors)

    before = scores(R, t)
    factors = torch.tensor([0.9, 1.0, 1.1], dtype=torch.float64)  # one gather for all depths: the same scores
    torch.testing.assert_close(scores(R, t, factors), torch.stack([scores(R, t * f) for f in factors.tolist()]))
    found_t, after = best_verified_depth(R, t, before, scores, depth_factors(0.15, 0.01))
    found = found_t[:, 2] / scene.t[2]
    assert ((found - 1).abs() <= 0.02).all(), found.tolist()
    torch.testing.assert_close(found_t / found_t[:, 2:], t / t[:, 2:])  # along the ray
    assert (after > before).all()
    torch.testing.assert_close(after, scores(R, found_t))


def test_depth_search_follows_rgb_refinement_only(make_scene, refine_templates):
    rng = np.random.default_rng(22)
    scene = make_scene(rng, 9)
    R, t = perturb(rng, scene.R, scene.t, 3)
    t = t * 1.1
    pools = (torch.as_tensor(R)[None], torch.as_tensor(t)[None])
    off, on = (RefineConfig(mode="rgb", depth_search=d, polish=NO_POLISH) for d in (0.0, 0.15))
    plain, searched = (refine_and_select(scene.image, K, *pools, [9], refine_templates, c) for c in (off, on))
    assert (searched.pool_score >= plain.pool_score).all() and (searched.pool_score > plain.pool_score).any()
    torch.testing.assert_close(searched.pool_R, plain.pool_R)  # only depth moves, along each ray
    torch.testing.assert_close(searched.pool_t / searched.pool_t[..., 2:], plain.pool_t / plain.pool_t[..., 2:])
    assert not torch.allclose(searched.pool_t, plain.pool_t)
    unrefined = RefineConfig(mode="none", depth_search=0.15)
    kept = refine_and_select(scene.image, K, *pools, [9], refine_templates, unrefined)
    torch.testing.assert_close(kept.pool_t, pools[1])
    icp = [refine_and_select(scene.image, K, *pools, [9], refine_templates, RefineConfig(mode="rgbd", depth_search=d),
                             depth=scene.depth) for d in (0.0, 0.15)]
    torch.testing.assert_close(icp[0].pool_t, icp[1].pool_t)  # ICP measures depth: no search


def test_depth_factors_are_symmetric_about_one():
    torch.testing.assert_close(depth_factors(0.03, 0.01), torch.tensor([0.97, 0.98, 0.99, 1.0, 1.01, 1.02, 1.03],
                                                                        dtype=torch.float64))
    with pytest.raises(ValueError, match="depth_search must be in"):
        RefineConfig(depth_search=-0.1)


def test_preselect_refines_only_the_best_verified_hypotheses_of_a_wide_pool(make_scene, refine_templates,
                                                                            eval_models):
    """A pool of 6: the true pose turned 6 degrees and pushed 10 % deeper, and five hopeless ones (turned 90
    degrees or more). preselect=2 keeps the good one (found at its depth by the coarse search), refines 2."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(22)
    scene = make_scene(rng, 9)
    R_true, t_true = torch.as_tensor(scene.R), torch.as_tensor(scene.t)
    turn = lambda deg, axis: torch.as_tensor(Rotation.from_rotvec(np.radians(deg) * np.eye(3)[axis]).as_matrix())
    rotations = [turn(deg, axis) @ R_true for deg, axis in ((90, 0), (120, 1), (180, 2), (100, 2), (150, 0))]
    good = 4
    rotations.insert(good, turn(6, 1) @ R_true)
    R = torch.stack(rotations)[None]
    t = (t_true * 1.1).expand(1, 6, 3).clone()
    config = RefineConfig(mode="rgb", preselect=2)
    selection = refine_and_select(scene.image, K, R, t, [9], refine_templates, config)
    assert selection.pool_R.shape == (1, 2, 3, 3) and selection.kept.shape == (1, 2)
    assert selection.kept[0, selection.index[0]] == good
    points = eval_models[9].mesh.vertices
    error = add(selection.R, selection.t, scene.R, scene.t, points)
    assert error[0] < 0.3 * add(R[0, good:good + 1], t[0, good:good + 1], scene.R, scene.t, points)[0]
    # without preselection every hypothesis is refined and kept points at each
    whole = refine_and_select(scene.image, K, R, t, [9], refine_templates, RefineConfig(mode="rgb"))
    assert whole.pool_R.shape == (1, 6, 3, 3) and whole.kept.tolist() == [list(range(6))]
    with pytest.raises(ValueError, match="preselect"):
        RefineConfig(preselect=-1)


def test_the_polish_brings_the_chosen_pose_closer_and_moves_nothing_else(make_scene, refine_templates, eval_models):
    """The true pose pushed 3 % and 6 % deeper and 5 % nearer: the polish's depth search (+-8 % in 0.5 % steps on
    sharp edges) brings each within 1 % along its ray; in refine_and_select the polish (depth and 4 narrow rounds)
    moves the chosen pose only, closer to the truth, and leaves its score (which rescoring reads) as it was."""
    rng = np.random.default_rng(23)
    scene = make_scene(rng, 9)
    t = torch.as_tensor(scene.t, dtype=torch.float64) * torch.tensor([[1.03], [1.06], [0.95]], dtype=torch.float64)
    R = torch.as_tensor(scene.R, dtype=torch.float64).expand(3, 3, 3)
    depth_only = RefineConfig(mode="rgb", polish=PolishConfig(depth_search=0.08, n_rounds=0))
    _, found_t = polished(scene.image, K, R, t, [9] * 3, refine_templates, depth_only)
    found = found_t[:, 2] / scene.t[2]
    assert ((found - 1).abs() <= 0.01).all(), found.tolist()
    torch.testing.assert_close(found_t / found_t[:, 2:], t / t[:, 2:])
    R0, t0 = perturb(rng, scene.R, scene.t, 3)
    pools = (torch.as_tensor(R0)[None], torch.as_tensor(t0 * 1.04)[None])
    # starts near the truth, a prior that tight, and the polish with its depth search: the pool's refinement then
    # leaves the depth to it (the defaults' free rotation and depth refine this pool as close as the polish gets)
    near_truth = RgbRefineConfig(prior_sigma=NEAR_TRUTH_PRIOR)
    plain, last = (refine_and_select(scene.image, K, *pools, [9], refine_templates,
                                     RefineConfig(mode="rgb", rgb=near_truth, polish=p))
                   for p in (NO_POLISH, PolishConfig(depth_search=0.08)))
    chosen = int(plain.index[0])
    assert int(last.index[0]) == chosen and torch.equal(last.score, plain.score)
    others = [k for k in range(3) if k != chosen]
    torch.testing.assert_close(last.pool_t[0, others], plain.pool_t[0, others])
    torch.testing.assert_close(last.pool_R[0, others], plain.pool_R[0, others])
    torch.testing.assert_close((last.R, last.t), (last.pool_R[0, chosen][None], last.pool_t[0, chosen][None]))
    points = eval_models[9].mesh.vertices
    assert add(last.R, last.t, scene.R, scene.t, points) < add(plain.R, plain.t, scene.R, scene.t, points)
