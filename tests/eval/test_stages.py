"""ssd6d.eval.stages: the stage report's per-target errors on scenes whose answer is known, its summaries and
files; and ssd6d.diagnose end to end on a tiny demo run's synthetic test split."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hydra import compose, initialize_config_dir
from scipy.spatial.transform import Rotation

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import Frame, GtInstance, object_model_from_mesh
from ssd6d.eval.stages import (
    STAGES,
    StageObject,
    TargetStages,
    approx_ar,
    frame_stages,
    grouped_rows,
    write_stage_report,
)
from ssd6d.infer.detections import Detections, concatenate

K = np.array([[572.4, 0.0, 320.0], [0.0, 573.6, 240.0], [0.0, 0.0, 1.0]])
MODEL = object_model_from_mesh(1, trimesh.creation.box(extents=(0.08, 0.05, 0.03)))
OBJECT = StageObject.of(MODEL)


def projected_box(R, t) -> np.ndarray:
    """xyxy box of the mesh's vertices under (R, t) (the box's corners bound it exactly)."""
    cam = MODEL.mesh.vertices @ R.T + t
    uv = cam[:, :2] / cam[:, 2:] * K[[0, 1], [0, 1]] + K[:2, 2]
    return np.concatenate([uv.min(0), uv.max(0)])


R_GT = Rotation.from_euler("xyz", [30, -20, 50], degrees=True).as_matrix()
T_GT = np.array([0.05, -0.03, 0.8])
BOX = projected_box(R_GT, T_GT)
GT = GtInstance(1, R_GT, T_GT, bbox_obj=BOX, bbox_visib=BOX, visib_fract=0.9)
FRAME = Frame(2, 7, K, Path("unused.png"), None, 1.0, (GT,))
TARGET = [{"scene_id": 2, "im_id": 7, "obj_id": 1, "inst_count": 1}]


def pool(rotations, t, box=BOX, best=0, score=0.9) -> Detections:
    """One detection of object 1 whose pool holds ``rotations`` (P, 3, 3), all at ``t``."""
    R = torch.as_tensor(np.stack(rotations))[None]
    P = R.shape[1]
    return Detections(torch.as_tensor(box)[None], torch.tensor([1]), torch.tensor([score], dtype=torch.float64), R,
                      torch.as_tensor(t).expand(1, P, 3).clone(), torch.linspace(1, 0, P)[None].double(),
                      torch.tensor([best]))


def wrong(angle_deg: float) -> np.ndarray:
    return Rotation.from_rotvec([0, 0, np.radians(angle_deg)]).as_matrix() @ R_GT


def test_a_pool_holding_the_truth_reports_its_best_at_zero_and_the_top_where_it_is():
    network = pool([wrong(40), wrong(90), R_GT, wrong(-60)], T_GT, best=0)
    refined = pool([wrong(40), wrong(90), R_GT, wrong(-60)], T_GT, best=1)
    (record,) = frame_stages(FRAME, TARGET, network, refined, {1: OBJECT}, 640)
    assert record.detected and record.detected_visib
    assert record.mssd["pool_best"] == pytest.approx(0.0, abs=1e-9)
    assert record.mssd["refined_best"] == pytest.approx(0.0, abs=1e-9)
    assert record.mspd["pool_best"] == pytest.approx(0.0, abs=1e-6)
    # a 40 degree turn about the camera's z: the box's corner moves 2 sin(20 deg) times its distance to the axis
    corners = MODEL.mesh.vertices @ R_GT.T
    expected = 2 * np.sin(np.radians(20)) * np.hypot(corners[:, 0], corners[:, 1]).max() / MODEL.diameter
    assert record.mssd["top"] == pytest.approx(expected, rel=1e-6)
    assert record.mssd["chosen"] > record.mssd["top"]  # the 90 degree one was chosen
    assert record.depth_ratio == pytest.approx(1.0)


def test_a_verification_that_picks_the_first_hypothesis_reports_chosen_equal_to_top():
    detections = pool([wrong(25), R_GT, wrong(5)], T_GT * 1.04, best=0)
    (record,) = frame_stages(FRAME, TARGET, detections, detections, {1: OBJECT}, 640)
    assert record.mssd["chosen"] == record.mssd["top"] and record.mspd["chosen"] == record.mspd["top"]
    assert record.mssd["pool_best"] == record.mssd["refined_best"] < record.mssd["top"]
    assert record.depth_ratio == pytest.approx(1.04)


def test_the_box_with_the_true_rotation_gives_the_depth_within_one_percent():
    # the pool's top hypothesis is at the wrong depth and rotation; the box is the true one
    detections = pool([wrong(30)], T_GT * np.array([1.1, 0.9, 1.2]))
    (record,) = frame_stages(FRAME, TARGET, detections, detections, {1: OBJECT}, 640)
    assert record.depth_ratio == pytest.approx(1.2)
    assert abs(math.log(record.depth_ratio_gt_R)) < 0.01


def test_a_box_off_the_object_is_a_miss_at_every_stage():
    far = BOX + np.array([200.0, 0.0, 200.0, 0.0])
    detections = pool([R_GT], T_GT, box=far)
    (record,) = frame_stages(FRAME, TARGET, detections, detections, {1: OBJECT}, 640)
    assert not record.detected and not record.detected_visib
    assert all(record.mssd[s] == math.inf and record.mspd[s] == math.inf for s in STAGES)
    assert math.isnan(record.depth_ratio)


def test_the_visible_box_and_the_whole_box_are_matched_separately():
    visible = BOX.copy()
    visible[2] = BOX[0] + 0.4 * (BOX[2] - BOX[0])  # the left 40 % is visible
    frame = Frame(2, 7, K, Path("unused.png"), None, 1.0, (GtInstance(1, R_GT, T_GT, BOX, visible, 0.4),))
    whole = pool([R_GT], T_GT)
    (record,) = frame_stages(frame, TARGET, whole, whole, {1: OBJECT}, 640)
    assert record.detected and not record.detected_visib
    part = pool([R_GT], T_GT, box=visible)
    (record,) = frame_stages(frame, TARGET, part, part, {1: OBJECT}, 640)
    assert record.detected_visib and not record.detected


def test_the_best_scored_detection_is_the_one_matched():
    good = pool([R_GT], T_GT, score=0.4)
    bad = pool([wrong(90)], T_GT, score=0.8)
    both = concatenate([bad, good])
    (record,) = frame_stages(FRAME, TARGET, both, both, {1: OBJECT}, 640)
    assert record.mssd["top"] > 0.3  # the 0.8 detection, not the right one


def record(obj_id, visib, mssd_value, chosen=None):
    errors = dict.fromkeys(STAGES, mssd_value)
    if chosen is not None:
        errors["chosen"] = chosen
    return TargetStages(1, 1, obj_id, visib, math.isfinite(mssd_value), True, errors, dict(errors), 1.1, 1.0)


def test_approx_ar_counts_the_thresholds_each_error_passes():
    # 0.12 is below 8 of the 10 thresholds 0.05 ... 0.5, 0.32 below 4, a miss below none
    records = [record(1, 0.9, 0.12), record(1, 0.9, 0.32), record(1, 0.9, math.inf)]
    assert approx_ar(records, "mssd", "top") == pytest.approx((0.8 + 0.4 + 0.0) / 3)


def test_rows_group_by_object_and_visible_fraction(tmp_path):
    # chosen 0.2 passes 6 of the 10 thresholds 0.05 ... 0.5
    records = [record(1, 0.95, 0.02, chosen=0.2), record(5, 0.3, math.inf), record(5, 0.6, 0.04)]
    by_object, by_visibility = grouped_rows(records, {1: "ape"})
    assert list(by_object) == ["ape", "5", "all"] and list(by_visibility) == ["< 0.5", "0.5 - 0.8", ">= 0.8", "all"]
    assert by_object["ape"]["refined_best"] == 1.0 and by_object["ape"]["chosen"] == pytest.approx(0.6)
    assert by_object["ape"]["chosen / refined_best"] == pytest.approx(0.6)
    assert by_object["5"]["recall"] == 0.5 and by_visibility["< 0.5"]["refined_best"] == 0.0
    assert by_object["all"]["depth err top"] == pytest.approx(math.log(1.1))
    markdown = write_stage_report(records, tmp_path, {1: "ape"})
    assert "| **all** | 3 |" in markdown
    lines = (tmp_path / "targets.csv").read_text().splitlines()
    assert len(lines) == 4 and lines[0].startswith("scene_id,im_id,obj_id,visib_fract,detected")
    assert (tmp_path / "stage_recall.png").stat().st_size > 0
    with pytest.raises(ValueError, match="no valid ground-truth"):
        write_stage_report([], tmp_path)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    from tiny_demo import tiny_demo_run

    return tiny_demo_run(tmp_path_factory.getbasetemp())


def diagnose(demo_run, tmp_path, *overrides):
    from ssd6d.detect import typed_keys
    from ssd6d.diagnose import diagnose as run

    overrides = [f"checkpoint={demo_run / 'checkpoints' / 'best.pt'}", f"dataset_root={demo_run / 'test_data'}",
                 f"out_dir={tmp_path}", "infer.score_threshold=0.0", "infer.top_k=4", "infer.cache_dir=null",
                 "refine.cache_dir=null", *overrides]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("diagnose", overrides=overrides)
    return run(cfg, typed_keys(overrides))


def test_diagnose_reports_every_target_of_a_synthetic_split(demo_run, tmp_path):
    from ssd6d.data.bop import load_frames
    from ssd6d.eval.report import dataset_targets

    result = diagnose(demo_run, tmp_path, "refine=none")
    frames = load_frames(demo_run / "test_data")
    assert len(result["records"]) == sum(t["inst_count"] for t in dataset_targets(demo_run / "test_data", frames))
    for r in result["records"]:  # unrefined: the chosen pose is the top one, and the pool's best is no worse
        assert r.mssd["chosen"] == r.mssd["top"] and r.mssd["pool_best"] <= r.mssd["top"]
    for name in ("stages.md", "targets.csv", "stage_recall.png", "pools.pt"):
        assert (tmp_path / name).is_file()
    pools = torch.load(tmp_path / "pools.pt")
    assert len(pools) == len(frames) and pools[0]["refined"]["pool_R"].shape[-2:] == (3, 3)


def test_diagnose_with_a_first_hypothesis_verification_reports_chosen_equal_to_top(demo_run, tmp_path,
                                                                                   monkeypatch):
    from ssd6d import pipeline

    def first_hypothesis(image, K, R, t, obj_ids, templates, config, depth=None, **options):
        selection = real(image, K, R, t, obj_ids, templates, config, depth, **options)
        selection.index = torch.zeros_like(selection.index)
        selection.pool_R, selection.pool_t = R.double(), t.double()  # and no refinement at all
        return selection

    real = pipeline.refine_and_select
    monkeypatch.setattr(pipeline, "refine_and_select", first_hypothesis)
    # coarse templates (42 views, not 642): what is checked is which pose is chosen, not how well it aligns;
    # 16 boxes a frame, so that a 4-step network's boxes hit a target at all
    records = diagnose(demo_run, tmp_path, "refine=rgb", "refine.depth_search=0", "refine.rgb.n_rounds=1",
                       "refine.templates.view_level=1", "infer.top_k=16")["records"]
    detected = [r for r in records if r.detected]
    assert detected, "the tiny run detects nothing at threshold 0"
    for r in detected:
        assert r.mssd["chosen"] == pytest.approx(r.mssd["top"]) and r.mssd["refined_best"] == r.mssd["pool_best"]


def test_the_ground_truth_rotations_depth_reads_a_box_cut_by_the_image_edge_from_its_sides_inside():
    """An object reaching past the right edge of a 640 x 480 image, its box cut there (as boxes of masks are):
    with the image's height given, the fit with the true rotation takes the depth from the whole vertical extent
    and reads z / z_gt = 1; read as a whole box it puts the object too far."""
    t = np.array([0.33, -0.03, 0.6])
    box = projected_box(R_GT, t)
    assert box[2] > 660 and 0 < box[0] and 0 < box[1] and box[3] < 480
    cut = np.minimum(box, [640, 480, 640, 480])
    frame = Frame(2, 7, K, Path("unused.png"), None, 1.0, (GtInstance(1, R_GT, t, cut, cut, 0.8),))
    detections = pool([R_GT], t * 1.1, box=cut)
    (record,) = frame_stages(frame, TARGET, detections, detections, {1: OBJECT}, 640, 480)
    assert record.depth_ratio_gt_R == pytest.approx(1.0, abs=1e-3)
    (as_whole,) = frame_stages(frame, TARGET, detections, detections, {1: OBJECT}, 640)
    assert as_whole.depth_ratio_gt_R > 1.03
