"""BOP metrics on the real LM-O slice: symmetric models, GT against itself and GT with known perturbations.

The BOP JSON files are read directly here (scene_gt.json: cam_R_m2c row-major, cam_t_m2c mm;
scene_gt_info.json: visib_fract; models_eval/models_info.json: diameters and symmetries in mm), so these tests
do not depend on ssd6d.data; the last test glues evaluate_bop to the real loader.
"""

import json

import cv2
import numpy as np
import pytest
import trimesh

from eval.standins import Est, Frame, Gt, Model
from ssd6d.eval.bop import MSPD_THRESHOLDS, MSSD_THRESHOLDS, evaluate_bop
from ssd6d.eval.bop_errors import mssd, symmetry_transformations
from ssd6d.eval.pose import add, adds, is_add_correct

MM = 1000.0


@pytest.fixture(scope="module")
def lmo(lmo_dir):
    info = json.loads((lmo_dir / "models_eval" / "models_info.json").read_text())
    models = {}
    for key, entry in info.items():
        mesh = trimesh.load(lmo_dir / "models_eval" / f"obj_{int(key):06d}.ply", process=False)
        mesh.apply_scale(1 / MM)
        syms = np.array(entry.get("symmetries_discrete", []), dtype=float).reshape(-1, 4, 4)
        syms[:, :3, 3] /= MM
        models[int(key)] = Model(mesh, entry["diameter"] / MM, syms)
    scene = lmo_dir / "test" / "000002"
    gts = json.loads((scene / "scene_gt.json").read_text())
    gt_info = json.loads((scene / "scene_gt_info.json").read_text())
    cameras = json.loads((scene / "scene_camera.json").read_text())
    frames = []
    for im, im_gts in gts.items():
        instances = tuple(
            Gt(g["obj_id"], np.array(g["cam_R_m2c"]).reshape(3, 3), np.array(g["cam_t_m2c"]) / MM, i["visib_fract"])
            for g, i in zip(im_gts, gt_info[im])
        )
        K = np.array(cameras[im]["cam_K"]).reshape(3, 3)
        frames.append(Frame(2, int(im), K, scene / "rgb" / f"{int(im):06d}.png", None, instances))
    targets = json.loads((lmo_dir / "test_targets_bop19.json").read_text())
    return models, frames, targets


def _add_recall(pairs, estimates, models, fraction=0.1):
    """ADD recall at fraction x diameter of estimate i against target i's GT, one batched call per object."""
    correct = []
    for obj_id in {g.obj_id for _, g in pairs}:
        rows = [(e, g) for (_, g), e in zip(pairs, estimates) if g.obj_id == obj_id]
        errors = add(np.stack([e.R for e, _ in rows]), np.stack([e.t for e, _ in rows]),
                     np.stack([g.R for _, g in rows]), np.stack([g.t for _, g in rows]), models[obj_id].mesh.vertices)
        correct += is_add_correct(errors, models[obj_id].diameter, fraction).tolist()
    return float(np.mean(correct))


def _target_gts(frames, targets):
    """(frame, GT instance) of each target (LM-O has one instance per object and image)."""
    frame_of = {(f.scene_id, f.im_id): f for f in frames}
    out = []
    for target in targets:
        frame = frame_of[(target["scene_id"], target["im_id"])]
        (gt,) = [g for g in frame.instances if g.obj_id == target["obj_id"]]
        out.append((frame, gt))
    return out


@pytest.mark.parametrize("obj_id", [10, 11])
def test_symmetric_model_adds_and_mssd_vanish_but_add_does_not(lmo, obj_id):
    models, frames, _ = lmo
    model = models[obj_id]
    gt = next(g for f in frames for g in f.instances if g.obj_id == obj_id)
    S = model.symmetries_discrete[0]
    R_sym, t_sym = gt.R @ S[:3, :3], gt.R @ S[:3, 3] + gt.t  # GT composed with the symmetry
    points, d = model.mesh.vertices, model.diameter
    # The symmetry is approximate and maps vertices between vertices: ADD-S stays ~1 % of the diameter
    # (measured 1.3 % for the eggbox, 1.1 % for the glue); we allow 2 %, far below the 10 % acceptance.
    assert adds(R_sym, t_sym, gt.R, gt.t, points).item() < 0.02 * d
    # MSSD takes the symmetry itself: exactly 0 up to rounding.
    syms = symmetry_transformations(model.symmetries_discrete)
    assert mssd(R_sym, t_sym, gt.R, gt.t, points, syms).item() < 1e-9
    # Without symmetry awareness the same pose is far off.
    assert add(R_sym, t_sym, gt.R, gt.t, points).item() > 0.25 * d
    assert mssd(R_sym, t_sym, gt.R, gt.t, points, symmetry_transformations()).item() > 0.4 * d


def test_gt_against_itself_scores_one(lmo):
    models, frames, targets = lmo
    estimates = [Est(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t) for f in frames for g in f.instances]
    result = evaluate_bop(estimates, frames, models, targets)  # image width read from the RGB files
    assert result["targets_count"] == len(targets) == 150
    np.testing.assert_array_equal(result["recalls"]["mssd"], np.ones(10))
    np.testing.assert_array_equal(result["recalls"]["mspd"], np.ones(10))
    assert result["AR"] == 1.0 and result["AR_VSD"] is None  # the slice has no depth
    pairs = _target_gts(frames, targets)
    assert _add_recall(pairs, [Est(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t) for f, g in pairs], models) == 1.0


def _mspd_reference(model, frame, gt, t_est):
    """Max projected distance with cv2.projectPoints, min over {identity, discrete symmetries}."""
    points = np.asarray(model.mesh.vertices)
    proj = lambda R, t: cv2.projectPoints(points, cv2.Rodrigues(R)[0], t, frame.K, None)[0][:, 0]
    est = proj(gt.R, t_est)
    poses = [(gt.R, gt.t)] + [(gt.R @ S[:3, :3], gt.R @ S[:3, 3] + gt.t) for S in model.symmetries_discrete]
    return min(np.linalg.norm(est - proj(R, t), axis=1).max() for R, t in poses)


def test_gt_with_known_translation_offsets(lmo):
    models, frames, targets = lmo
    # Target i's estimate is its GT moved by k_i x diameter along the camera x axis.
    ks = np.array([0.03, 0.12, 0.23, 0.37, 0.6])
    pairs = _target_gts(frames, targets)
    estimates, shifts = [], []
    for i, (frame, gt) in enumerate(pairs):
        k = ks[i % len(ks)]
        t_est = gt.t + np.array([k * models[gt.obj_id].diameter, 0.0, 0.0])
        estimates.append(Est(frame.scene_id, frame.im_id, gt.obj_id, 1.0, gt.R, t_est))
        shifts.append(k)
    shifts = np.array(shifts)
    result = evaluate_bop(estimates, frames, models, targets)
    # A pure translation moves every vertex by k d: MSSD / d = k, correct at thresholds above k.
    expected_mssd = (shifts[None, :] < MSSD_THRESHOLDS[:, None]).mean(axis=1)
    np.testing.assert_allclose(result["recalls"]["mssd"], expected_mssd)
    # e.g. k = 0.23 alone: thresholds 0.25..0.5 -> recall 0.6.
    assert (0.23 < MSSD_THRESHOLDS).mean() == pytest.approx(0.6)
    # MSPD against an independent cv2 projection (the images are 640 px wide: no rescaling).
    px = np.array([_mspd_reference(models[g.obj_id], f, g, e.t) for (f, g), e in zip(pairs, estimates)])
    expected_mspd = (px[None, :] < MSPD_THRESHOLDS[:, None]).mean(axis=1)
    np.testing.assert_allclose(result["recalls"]["mspd"], expected_mspd)
    assert 0 < result["AR_MSPD"] < 1
    # ADD at 0.1 d: only the k = 0.03 estimates pass.
    assert _add_recall(pairs, estimates, models) == pytest.approx(np.mean(shifts < 0.1))


def test_evaluate_bop_with_the_real_loader(lmo_dir, lmo):
    """The loader's types give the same scores as the JSON read here (perturbed GT, first 40 targets)."""
    bop_io = pytest.importorskip("ssd6d.data.bop")
    models = bop_io.load_models(lmo_dir, "models_eval")
    targets = bop_io.load_targets(lmo_dir)[:40]
    frames = bop_io.load_frames(lmo_dir, "test", targets)
    estimates = [
        bop_io.PoseEstimate(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t + [0.1 * (i % 4) * models[g.obj_id].diameter, 0, 0])
        for i, (f, g) in enumerate(_target_gts(frames, targets))
    ]
    result = evaluate_bop(estimates, frames, models, targets)
    json_models, json_frames, _ = lmo
    reference = evaluate_bop(
        [Est(e.scene_id, e.im_id, e.obj_id, e.score, e.R, e.t) for e in estimates], json_frames, json_models, targets)
    assert result["targets_count"] == 40
    np.testing.assert_allclose(result["recalls"]["mssd"], reference["recalls"]["mssd"])
    np.testing.assert_allclose(result["recalls"]["mspd"], reference["recalls"]["mspd"])
    # Shifts 0, 0.1, 0.2, 0.3 x d in turn: MSSD recall at th 0.05 is 1/4, at 0.5 all.
    assert result["recalls"]["mssd"][0] == pytest.approx(0.25) and result["recalls"]["mssd"][-1] == 1.0
    assert result["AR_VSD"] is None and "VSD not computed" in result["notes"][0]


def test_vsd_with_the_real_renderer(lmo):
    """VSD end to end on frame 3's 8 targets, the scene depth rendered from all GT poses (no sensor depth)."""
    renderer_module = pytest.importorskip("ssd6d.render.renderer")
    models, frames, targets = lmo
    frame = next(f for f in frames if f.im_id == 3)
    targets = [t for t in targets if t["im_id"] == 3]
    with renderer_module.Renderer({i: m.mesh for i, m in models.items()}, 640, 480) as renderer:
        scene = renderer.render([g.obj_id for g in frame.instances], np.stack([g.R for g in frame.instances]),
                                np.stack([g.t for g in frame.instances]), frame.K, rgb=False).depth

        def run(offset_in_diameters):
            estimates = [Est(2, 3, g.obj_id, 1.0, g.R, g.t + [0, 0, offset_in_diameters * models[g.obj_id].diameter])
                         for g in frame.instances]
            return evaluate_bop(estimates, [frame], models, targets, renderer, depth_reader=lambda f: scene)

        exact, behind = run(0.0), run(0.3)
    assert exact["vsd_computed"] and exact["AR_VSD"] == 1.0 and exact["AR"] == 1.0
    # 0.3 d further away: every overlapping pixel differs by about 0.3 d, so for tau <= 0.25 all of them cost
    # and the VSD error is ~1 (recall 0 at every threshold); larger taus forgive the depth offset.
    assert np.all(behind["recalls"]["vsd"][:5] == 0.0)
    assert behind["recalls"]["vsd"][-1, -1] == 1.0
