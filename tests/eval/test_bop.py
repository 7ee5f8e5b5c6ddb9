"""BOP'19 metrics on hand-made cases: symmetries, MSSD/MSPD on a cube, VSD on tiny depth maps, matching, AR."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from eval.standins import Est, Frame, Gt, Model
from ssd6d.eval.bop import (
    MSPD_THRESHOLDS,
    MSSD_THRESHOLDS,
    TargetErrors,
    evaluate_bop,
    match_greedy,
    recall_per_threshold,
)
from ssd6d.eval.bop_errors import depth_to_distance, mspd, mssd, symmetry_transformations, vsd

HALF = 0.05  # cube half side, metres
CUBE = np.array([[x, y, z] for x in (-HALF, HALF) for y in (-HALF, HALF) for z in (-HALF, HALF)])
K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])
ROT_Z_90 = Rotation.from_euler("z", 90, degrees=True).as_matrix()


# ---------------------------------------------------------------------------------------------- symmetries
def test_symmetry_transformations_identity_and_discrete():
    assert torch.equal(symmetry_transformations(), torch.eye(4, dtype=torch.float64)[None])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = ROT_Z_90, [0.01, 0, 0]
    syms = symmetry_transformations(T[None])
    assert syms.shape == (2, 4, 4)
    np.testing.assert_allclose(syms[1].numpy(), T)
    with pytest.raises(ValueError, match="last row"):
        symmetry_transformations(np.ones((1, 4, 4)))


def test_continuous_symmetry_discretised_as_bop():
    offset = np.array([0.02, -0.01, 0.0])
    T_disc = np.eye(4)
    T_disc[:3, :3] = Rotation.from_euler("x", 180, degrees=True).as_matrix()
    syms = symmetry_transformations(T_disc[None], [{"axis": [0, 0, 2.0], "offset": offset}]).numpy()
    n = math.ceil(math.pi / 0.01)  # 315 rotations, BOP's max_sym_disc_step = 0.01
    assert syms.shape == (2 * n, 4, 4)
    # Order: continuous-major, each composed with (identity, discrete): T_cont_i @ T_disc_j at row 2 i + j.
    for i in (0, 1, 100):
        T_cont = np.eye(4)
        T_cont[:3, :3] = Rotation.from_rotvec([0, 0, 2 * math.pi * i / n]).as_matrix()
        T_cont[:3, 3] = offset - T_cont[:3, :3] @ offset  # rotation about the axis through the offset
        np.testing.assert_allclose(syms[2 * i], T_cont, atol=1e-12)
        np.testing.assert_allclose(syms[2 * i + 1], T_cont @ T_disc, atol=1e-12)


def test_mssd_with_continuous_symmetry_is_below_half_step():
    # Points on a circle of radius r around z: any rotation about z is a symmetry; the discretisation leaves
    # at most half a step, 2 r sin(pi / 315 / 2).
    r = 0.05
    angles = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    ring = np.stack([r * np.cos(angles), r * np.sin(angles), np.zeros(50)], axis=1)
    syms = symmetry_transformations(None, [{"axis": [0, 0, 1], "offset": [0, 0, 0]}])
    R = Rotation.from_euler("z", 1.2345).as_matrix()
    t = np.array([0.0, 0.0, 1.0])
    err = mssd(R, t, np.eye(3), t, ring, syms).item()
    assert err <= 2 * r * math.sin(math.pi / 315 / 2) + 1e-12
    assert err < 0.2 * mssd(R, t, np.eye(3), t, ring, symmetry_transformations()).item()


# ---------------------------------------------------------------------------------------------- MSSD, MSPD
def test_mssd_on_cube_by_hand():
    no_sym = symmetry_transformations()
    t = np.array([0.0, 0.0, 1.0])
    # Translation by 1 cm moves every vertex by 1 cm.
    assert mssd(np.eye(3), t + [0.01, 0, 0], np.eye(3), t, CUBE, no_sym).item() == pytest.approx(0.01)
    # 90 deg about z: (x, y) -> (-y, x); |(x + y, y - x)| = sqrt(2 (x^2 + y^2)) = 2 HALF for every vertex.
    assert mssd(ROT_Z_90, t, np.eye(3), t, CUBE, no_sym).item() == pytest.approx(2 * HALF)
    # With the cube's 90 deg symmetry declared, the same estimate is exact.
    T = np.eye(4)
    T[:3, :3] = ROT_Z_90
    assert mssd(ROT_Z_90, t, np.eye(3), t, CUBE, symmetry_transformations(T[None])).item() == pytest.approx(0.0, abs=1e-12)


def test_mspd_on_cube_by_hand():
    no_sym = symmetry_transformations()
    t = np.array([0.0, 0.0, 1.0])
    # A 1 cm shift along x projects to fx * 0.01 / z px; the largest at the nearest vertices, z = 0.95.
    got = mspd(np.eye(3), t + [0.01, 0, 0], np.eye(3), t, K, CUBE, no_sym).item()
    assert got == pytest.approx(500 * 0.01 / 0.95)


def test_mspd_matches_cv2_projection():
    rng = np.random.default_rng(5)
    R_e, R_g = Rotation.random(2, random_state=6).as_matrix()
    t_e, t_g = np.array([0.02, -0.01, 0.9]), np.array([0.0, 0.01, 1.0])
    points = rng.uniform(-HALF, HALF, size=(200, 3))

    def project(R, t):
        return cv2.projectPoints(points, cv2.Rodrigues(R)[0], t, K, None)[0][:, 0]

    expected = np.linalg.norm(project(R_e, t_e) - project(R_g, t_g), axis=1).max()
    assert mspd(R_e, t_e, R_g, t_g, K, points, symmetry_transformations()).item() == pytest.approx(expected, rel=1e-9)


# ---------------------------------------------------------------------------------------------- VSD
def test_depth_to_distance_is_norm_of_backprojected_point():
    depth = np.array([[0.0, 1.0, 2.0], [1.5, 0.7, 3.0]])
    K_small = np.array([[2.0, 0, 1.0], [0, 4.0, 0.5], [0, 0, 1]])
    got = depth_to_distance(depth, K_small)[0].numpy()
    for v in range(2):
        for u in range(3):
            point = depth[v, u] * np.linalg.inv(K_small) @ [u, v, 1.0]
            assert got[v, u] == pytest.approx(np.linalg.norm(point))


def test_vsd_by_hand():
    # 1 x 6 image; a huge focal length makes distance == depth (to 1e-12). diameter 0.1 m, delta 15 mm.
    K_far = np.array([[1e7, 0, 2.5], [0, 1e7, 0], [0, 0, 1]])
    scene = np.array([[1.00, 1.00, 0.90, 0.0, 1.00, 1.00]])
    gt = np.array([[1.00, 1.00, 1.00, 1.00, 0.0, 1.00]])
    est = np.array([[0.0, 1.003, 1.02, 1.00, 1.00, 1.05]])
    # visib_gt  (gt - scene <= delta or no scene depth, and gt > 0):      T T F T F T   (px 2 occluded)
    # visib_est (same rule for est, or visible in GT and est rendered):   F T F T T T   (px 5 via the GT rule)
    # intersection px 1, 3, 5 (3 pixels); union px 0, 1, 3, 4, 5 (5 pixels) -> 2 pixels cost 1 anyway.
    # |est - gt| / diameter inside: px 1: 0.03, px 3: 0, px 5: 0.5.
    # tau 0.02: px 1 and 5 cost -> (2 + 2) / 5 = 0.8;  tau 0.05: px 5 costs -> (1 + 2) / 5 = 0.6.
    got = vsd(est, gt, scene, K_far, diameter=0.1, taus=[0.02, 0.05]).numpy()
    np.testing.assert_allclose(got, [[0.8, 0.6]], atol=1e-9)
    # Truncated linear cost (ECCVW'16), tau 0.05: px 1 costs 0.03 / 0.05 = 0.6 -> (0.6 + 1 + 2) / 5 = 0.72.
    got = vsd(est, gt, scene, K_far, diameter=0.1, taus=[0.05], cost="tlinear").numpy()
    np.testing.assert_allclose(got, [[0.72]], atol=1e-9)


def test_vsd_identical_poses_empty_and_batched():
    K_far = np.array([[1e7, 0, 1.0], [0, 1e7, 1.0], [0, 0, 1]])
    gt = np.full((3, 3), 1.0)
    scene = gt.copy()
    empty = np.zeros((3, 3))
    got = vsd(np.stack([gt, empty]), np.stack([gt, empty]), scene, K_far, diameter=0.1).numpy()
    np.testing.assert_allclose(got[0], 0.0)  # same surface everywhere
    np.testing.assert_allclose(got[1], 1.0)  # nothing visible: error 1 (BOP)
    assert got.shape == (2, 10)
    with pytest.raises(ValueError, match="disagree"):
        vsd(gt, gt, np.ones((4, 4)), K_far, diameter=0.1)
    with pytest.raises(ValueError, match=">= 0"):
        vsd(-gt, gt, scene, K_far, diameter=0.1)


# ---------------------------------------------------------------------------------------------- matching
def test_match_greedy_by_hand():
    scores = [0.9, 0.8, 0.7]
    errors = [[0.3, 0.1], [0.05, 0.2], [0.02, 0.04]]
    # th 0.25: e0 takes its lowest free error below th, GT1 (0.1); e1 takes GT0 (0.05); e2 finds none.
    # th 0.08: e0 has none below; e1 takes GT0 (0.05); e2 takes GT1 (0.04).
    got = match_greedy(scores, errors, [True, True], [0.25, 0.08])
    assert got.tolist() == [[1, 0, -1], [-1, 0, 1]]
    # GT0 invalid: nobody may take it. th 0.25: e0 -> GT1; e1, e2 -> none.
    assert match_greedy(scores, errors, [False, True], [0.25]).tolist() == [[1, -1, -1]]
    # Score order, not input order, decides: e2 first takes GT0 (0.02), e1 then GT1 (0.2), e0 nothing.
    assert match_greedy([0.1, 0.2, 0.3], errors, [True, True], [0.25]).tolist() == [[-1, 1, 0]]


def test_recall_per_threshold_counts_valid_gt_per_object():
    targets = [
        TargetErrors(1, 1, 5, np.array([0.9]), np.array([True, False]), {"e": np.array([[0.1, 0.0]])}),
        TargetErrors(1, 2, 5, np.array([]), np.array([True]), {"e": np.zeros((0, 1))}),
        TargetErrors(1, 2, 7, np.array([0.5]), np.array([True]), {"e": np.array([[0.3]])}),
    ]
    total, per_obj = recall_per_threshold(targets, "e", [0.2, 0.5])
    # Valid GT: 2 of object 5, 1 of object 7. th 0.2: only obj 5's first; th 0.5: that and obj 7's.
    np.testing.assert_allclose(total, [1 / 3, 2 / 3])
    np.testing.assert_allclose(per_obj[5], [0.5, 0.5])
    np.testing.assert_allclose(per_obj[7], [0.0, 1.0])
    with pytest.raises(ValueError, match="no valid"):
        recall_per_threshold([TargetErrors(1, 1, 5, np.array([]), np.array([False]), {"e": np.zeros((0, 1))})],
                             "e", [0.2])


# ---------------------------------------------------------------------------------------------- evaluate_bop


CUBE_MODEL = Model(trimesh.creation.box(extents=(2 * HALF,) * 3), diameter=2 * HALF * math.sqrt(3))
DX = np.array([1.0, 0.0, 0.0])
Z1 = np.array([0.0, 0.0, 1.0])


def _scene():
    """Frame 1: cube GT g0 at z = 1 (visible) and g1 at x = 0.3 (visib 0.05, invalid), plus object 2 (no target).
    Frame 2: two visible cubes at x = 0 and x = 0.2."""
    I = np.eye(3)
    frames = [
        Frame(1, 1, K, None, None, (Gt(1, I, Z1, 0.9), Gt(1, I, Z1 + 0.3 * DX, 0.05), Gt(2, I, Z1 - 0.3 * DX, 0.5))),
        Frame(1, 2, K, None, None, (Gt(1, I, Z1, 0.8), Gt(1, I, Z1 + 0.2 * DX, 0.7))),
    ]
    targets = [{"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 1},
               {"scene_id": 1, "im_id": 2, "obj_id": 1, "inst_count": 2}]
    estimates = [
        Est(1, 1, 1, 0.5, I, Z1 + 0.03 * DX),  # g0 + 3 cm
        Est(1, 2, 1, 0.9, I, Z1 + 0.01 * DX),  # g0 + 1 cm
        Est(1, 2, 1, 0.8, I, Z1),  # g0 exactly (a duplicate)
        Est(1, 2, 1, 0.6, I, Z1 + 0.2 * DX),  # g1 exactly, but beyond inst_count = 2: dropped
        Est(1, 1, 2, 0.9, I, Z1 - 0.3 * DX),  # object 2 is no target: ignored
    ]
    return estimates, frames, {1: CUBE_MODEL, 2: CUBE_MODEL}, targets


def test_evaluate_bop_by_hand_without_depth():
    # Valid GT: frame 1 g0, frame 2 g0 and g1 -> 3 targets. Diameter d = 0.1 sqrt(3) = 0.1732 m.
    # MSSD / d: frame 1: 0.03 / d = 0.173 (correct for th >= 0.2). Frame 2 keeps the 0.9 and 0.8 estimates:
    #   th 0.05: 0.9's error 0.058 is too big, 0.8 then takes g0; th >= 0.1: 0.9 takes g0, 0.8 finds g0 taken
    #   and g1 too far (0.2 / d = 1.15). So frame 2 always matches 1 of 2; g1 is never matched.
    #   recall = 1/3 for th 0.05..0.15, 2/3 for th 0.2..0.5 -> AR_MSSD = (3/3 + 7 * 2/3) / 10 = 17/30.
    # MSPD: frame 1: 500 * 0.03 / 0.95 = 15.8 px (correct for th >= 20); frame 2: 0.9's 5.3 px fails at
    #   th 5 (0.8 takes g0 instead), succeeds from 10 px. Same pattern -> AR_MSPD = 17/30.
    result = evaluate_bop(*_scene(), image_width=640)
    np.testing.assert_allclose(result["recalls"]["mssd"], [1 / 3] * 3 + [2 / 3] * 7)
    np.testing.assert_allclose(result["recalls"]["mspd"], [1 / 3] * 3 + [2 / 3] * 7)
    assert result["AR_MSSD"] == pytest.approx(17 / 30)
    assert result["AR_MSPD"] == pytest.approx(17 / 30)
    assert result["targets_count"] == 3 and result["estimates_evaluated"] == 3
    # No depth: VSD flagged as not computed (never 0), AR from the other two with a note.
    assert result["AR_VSD"] is None and result["recalls"]["vsd"] is None and not result["vsd_computed"]
    assert result["AR"] == pytest.approx(17 / 30)
    assert any("VSD not computed" in note for note in result["notes"])
    assert result["per_object"] == {1: {"AR_MSSD": pytest.approx(17 / 30), "AR_MSPD": pytest.approx(17 / 30),
                                        "AR_VSD": None, "targets": 3}}


def test_evaluate_bop_mspd_scaled_by_image_width():
    # At width 1280 pixel errors count half: frame 1 7.9 px (correct from 10 px), frame 2 2.6 px (always).
    # th 5: 1/3; th 10..50: 2/3 -> AR_MSPD = (1/3 + 9 * 2/3) / 10.
    result = evaluate_bop(*_scene(), image_width=1280)
    assert result["AR_MSPD"] == pytest.approx((1 / 3 + 9 * 2 / 3) / 10)


def test_evaluate_bop_keeps_top_inst_count_and_never_matches_invalid_gt():
    estimates, frames, models, targets = _scene()
    # A 0.95 estimate exactly on frame 1's invisible g1 takes the single slot of frame 1 (inst_count 1), and
    # g1 may not be matched: frame 1 now contributes nothing -> recall 1/3 at every threshold.
    estimates.append(Est(1, 1, 1, 0.95, np.eye(3), Z1 + 0.3 * DX))
    result = evaluate_bop(estimates, frames, models, targets, image_width=640)
    np.testing.assert_allclose(result["recalls"]["mssd"], [1 / 3] * 10)
    # visib_gt_min >= 0: every target object's instance >= 10 % visible is valid (earlier toolkit): same here.
    assert evaluate_bop(*_scene(), image_width=640, visib_gt_min=0.1)["AR_MSSD"] == pytest.approx(17 / 30)


def test_toolkit_and_visib_fract_rules_disagree_where_inst_count_and_visibility_do():
    """Frame 1: two well visible cubes, the targets ask for one; frame 2: two cubes below 10 % visible, the
    targets ask for both. Every estimate sits exactly on a GT instance."""
    I = np.eye(3)
    frames = [Frame(1, 1, K, None, None, (Gt(1, I, Z1, 0.9), Gt(1, I, Z1 + 0.3 * DX, 0.6))),
              Frame(1, 2, K, None, None, (Gt(1, I, Z1, 0.05), Gt(1, I, Z1 + 0.2 * DX, 0.04)))]
    targets = [{"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 1},
               {"scene_id": 1, "im_id": 2, "obj_id": 1, "inst_count": 2}]
    estimates = [Est(1, 1, 1, 0.9, I, Z1 + 0.3 * DX),  # frame 1's second (less visible) cube: the one kept
                 Est(1, 1, 1, 0.5, I, Z1),  # its first cube, beyond inst_count 1: dropped
                 Est(1, 2, 1, 0.8, I, Z1), Est(1, 2, 1, 0.7, I, Z1 + 0.2 * DX)]
    # Toolkit rule: valid = frame 1's most visible cube + both of frame 2 = 3; the kept frame-1 estimate is on the
    # invalid cube (0.3 m = 1.7 d from the valid one: never correct), frame 2's two match -> recall 2/3.
    toolkit = evaluate_bop(estimates, frames, {1: CUBE_MODEL}, targets, image_width=640)
    assert toolkit["targets_count"] == 3 and toolkit["visib_gt_min"] == -1
    np.testing.assert_allclose(toolkit["recalls"]["mssd"], [2 / 3] * 10)
    np.testing.assert_allclose(toolkit["recalls"]["mspd"], [2 / 3] * 10)
    # visib_fract >= 0.1: valid = frame 1's two cubes (frame 2's are too occluded) = 2; the kept estimate
    # matches the second one -> recall 1/2.
    old = evaluate_bop(estimates, frames, {1: CUBE_MODEL}, targets, image_width=640, visib_gt_min=0.1)
    assert old["targets_count"] == 2 and old["per_object"][1]["targets"] == 2
    np.testing.assert_allclose(old["recalls"]["mssd"], [1 / 2] * 10)
    assert old["AR_MSPD"] == pytest.approx(0.5) and toolkit["AR_MSPD"] == pytest.approx(2 / 3)


def test_toolkit_rule_ranks_by_visibility_and_keeps_scene_gt_order_on_ties():
    I = np.eye(3)
    # Three cubes, visib 0.3, 0.8, 0.3; inst_count 2: the 0.8 one and the first 0.3 one (toolkit: a stable sort).
    frame = Frame(1, 1, K, None, None, tuple(Gt(1, I, Z1 + x * DX, v) for x, v in ((0, 0.3), (0.3, 0.8), (0.6, 0.3))))
    targets = [{"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 2}]
    on = lambda x, score: Est(1, 1, 1, score, I, Z1 + x * DX)
    assert evaluate_bop([on(0, 0.9), on(0.3, 0.8)], [frame], {1: CUBE_MODEL}, targets, image_width=640)["AR"] == 1.0
    third = evaluate_bop([on(0.6, 0.9), on(0.3, 0.8)], [frame], {1: CUBE_MODEL}, targets, image_width=640)
    assert third["AR"] == pytest.approx(0.5)  # the third cube is not valid: only the 0.8 one is found


def test_evaluate_bop_bad_input():
    estimates, frames, models, targets = _scene()
    with pytest.raises(ValueError, match="without a frame"):
        evaluate_bop(estimates, frames[:1], models, targets, image_width=640)
    with pytest.raises(ValueError, match="without a model"):
        evaluate_bop(estimates, frames, {2: CUBE_MODEL}, targets, image_width=640)


class FrontFaceRenderer:
    """Stand-in renderer: depth of the cube's front face (z = t_z - HALF), axis-aligned poses only."""

    def __init__(self, width=64, height=48):
        self.width, self.height = width, height

    def render(self, obj_ids, R, t, K, rgb=True):
        tx, ty, tz = np.asarray(t)[0]
        z = tz - HALF
        v, u = np.mgrid[0 : self.height, 0 : self.width]
        x, y = (u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1]
        inside = (np.abs(x - tx) <= HALF) & (np.abs(y - ty) <= HALF)
        return type("RenderResult", (), {"depth": np.where(inside, z, 0.0)})()


def test_evaluate_bop_vsd_with_stand_in_renderer():
    K_small = np.array([[50.0, 0, 32], [0, 50, 24], [0, 0, 1]])
    I = np.eye(3)
    frame = Frame(1, 1, K_small, None, Path("depth.png"), (Gt(1, I, Z1, 0.9),))
    renderer = FrontFaceRenderer()
    scene_depth = renderer.render([1], I[None], Z1[None], K_small).depth
    targets = [{"scene_id": 1, "im_id": 1, "obj_id": 1, "inst_count": 1}]

    def run(t_est):
        return evaluate_bop([Est(1, 1, 1, 1.0, I, t_est)], [frame], {1: CUBE_MODEL}, targets, renderer,
                            image_width=64, depth_reader=lambda f: scene_depth)

    exact = run(Z1)
    assert exact["vsd_computed"] and exact["AR_VSD"] == pytest.approx(1.0) and exact["AR"] == pytest.approx(1.0)
    assert exact["recalls"]["vsd"].shape == (10, 10) and exact["notes"] == []
    # 30 cm sideways: the front faces do not overlap, VSD = 1 for every tau -> recall 0 everywhere.
    assert run(Z1 + 0.3 * DX)["AR_VSD"] == pytest.approx(0.0)
    # Without a depth_reader the frames' depth files are needed; here the file does not exist.
    no_depth = evaluate_bop([Est(1, 1, 1, 1.0, I, Z1)], [frame], {1: CUBE_MODEL}, targets, renderer, image_width=64)
    assert no_depth["AR_VSD"] is None and "no depth image" in no_depth["notes"][0]


def test_thresholds_are_bops():
    np.testing.assert_allclose(MSSD_THRESHOLDS, np.linspace(0.05, 0.5, 10))
    np.testing.assert_allclose(MSPD_THRESHOLDS, np.arange(5, 55, 5))
