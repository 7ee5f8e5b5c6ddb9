"""The report with a 2D detections file (network boxes) and the two target rules, on the toy dataset."""

import json
import shutil

import cv2
import numpy as np
import pytest
import torch
import torchvision.ops

from eval.test_report import estimates_from_gt, gt_detections
from ssd6d.data.bop import Detection2D, load_frames, load_models, write_detections_json, write_results_csv
from ssd6d.eval.paper_records import link_detections, paper_records
from ssd6d.eval.report import write_report


@pytest.fixture(scope="module")
def models(toy_dataset):
    return load_models(toy_dataset)


def _write(tmp_path, estimates, detections=None):
    write_results_csv(tmp_path / "results.csv", estimates)
    if detections is None:
        return tmp_path / "results.csv", None
    write_detections_json(tmp_path / "detections.json", detections)
    return tmp_path / "results.csv", tmp_path / "detections.json"


def test_a_wrong_pose_in_a_right_box_is_found_but_fails_pose_iou(toy_dataset, models, tmp_path):
    # Object 1's poses are 1.5 diameters off along the camera x axis: their renderings share no pixel column
    # with the ground truth's (or leave the image), so pose IoU = 0; object 2's poses are exact.
    shift = lambda obj_id: 1.5 * models[1].diameter if obj_id == 1 else 0.0
    results, detections = _write(tmp_path, estimates_from_gt(toy_dataset, shift), gt_detections(toy_dataset))
    report = write_report(toy_dataset, results, tmp_path / "out", names={}, detections=detections)
    wrong, right = report["paper"]["1"], report["paper"]["2"]
    assert wrong["F1"] == 1.0 and wrong["AP"] == 1.0  # the network's boxes found every instance ...
    assert wrong["IoU"] == 0.0 and wrong["VSS"] == 0.0 and wrong["ADD"] == 0.0  # ... its poses are wrong
    assert right == {"F1": 1.0, "AP": 1.0, "IoU": 1.0, "VSS": 1.0, "ADD": 1.0, "ADD-S": 1.0}
    # Without the detections file the rendered boxes are the detections: object 1 is then not found at all.
    plain = write_report(toy_dataset, results, tmp_path / "plain", names={})
    assert plain["paper"]["1"]["F1"] < 0.5 and plain["paper"]["1"]["IoU"] is None
    assert plain["paper"]["2"]["F1"] == 1.0 and plain["paper"]["2"]["IoU"] is None
    assert "No detections file: detection F1/AP are computed from the boxes of the estimates' rendered poses" in (
        tmp_path / "plain" / "metrics.md").read_text()


def _projected_box(model, R, t, K, width, height) -> np.ndarray:
    """Box of the projected mesh vertices (cv2), clipped to the image: a reference independent of rendering."""
    uv = cv2.projectPoints(np.asarray(model.mesh.vertices), cv2.Rodrigues(R)[0], t, K, None)[0][:, 0]
    return np.clip(np.concatenate([uv.min(0), uv.max(0)]), 0, [width, height, width, height])


def test_pose_iou_is_the_iou_of_the_rendered_boxes(toy_dataset, models):
    from ssd6d.render.renderer import Renderer

    # A third of a diameter off in x: overlapping boxes, IoU well between 0 and 1.
    frames = load_frames(toy_dataset)
    estimates = estimates_from_gt(toy_dataset, lambda obj_id: 0.3 * models[obj_id].diameter)
    with Renderer({i: m.mesh for i, m in models.items()}, 160, 120) as renderer:
        records = paper_records(estimates, frames, models, renderer, gt_detections(toy_dataset))
    expected = {1: [], 2: []}
    for frame in frames:
        for g in frame.instances:
            est = _projected_box(models[g.obj_id], g.R, g.t + [0.3 * models[g.obj_id].diameter, 0, 0], frame.K, 160, 120)
            ref = _projected_box(models[g.obj_id], g.R, g.t, frame.K, 160, 120)
            expected[g.obj_id].append(torchvision.ops.box_iou(torch.tensor(est[None]), torch.tensor(ref[None])).item())
    for obj_id, ious in expected.items():
        assert records[obj_id]["is_tp"].all() and len(records[obj_id]["iou"]) == len(ious)
        # Rendered masks cover whole pixels: boxes within a pixel of the projected ones (objects ~20-45 px).
        np.testing.assert_allclose(records[obj_id]["iou"], ious, atol=0.05)  # measured: <= 0.032
        assert 0.2 < min(ious) and max(ious) < 0.9


def test_boxes_and_estimates_that_do_not_pair_are_named(toy_dataset, tmp_path):
    detections = gt_detections(toy_dataset)
    results, path = _write(tmp_path, estimates_from_gt(toy_dataset), detections[1:])
    d = detections[0]
    n = sum((e.scene_id, e.im_id, e.obj_id) == (d.scene_id, d.im_id, d.obj_id) for e in detections)
    message = (rf"detections.json and .*results.csv do not pair one box to one estimate: \(scene {d.scene_id}, "
               rf"im {d.im_id}, obj {d.obj_id}\) has {n - 1} detection\(s\) and {n} estimate\(s\)")
    with pytest.raises(ValueError, match=message):
        write_report(toy_dataset, results, tmp_path / "out", detections=path)
    stray = Detection2D(0, 999, 1, 0.5, np.array([0.0, 0.0, 5.0, 5.0]))
    _, path = _write(tmp_path, [], [*detections, stray])
    with pytest.raises(ValueError, match=rf"detections.json: detection {len(detections)}: image \(scene 0, im 999\)"):
        write_report(toy_dataset, results, tmp_path / "out", detections=path)


def test_boxes_pair_with_estimates_by_score_rank_within_image_and_object():
    box = np.zeros(4)
    dets = [Detection2D(0, 1, 1, s, box) for s in (0.2, 0.9, 0.5)] + [Detection2D(0, 1, 2, 0.3, box)]
    estimates = [Detection2D(0, 1, 2, 0.7, box)] + [Detection2D(0, 1, 1, s, box) for s in (0.5, 0.1, 0.8)]
    assert link_detections(dets, estimates) == [2, 3, 1, 0]  # 0.2 <-> 0.1, 0.9 <-> 0.8, 0.5 <-> 0.5; obj 2


def test_the_toolkit_rule_counts_inst_count_instances_the_old_rule_every_visible_one(toy_dataset, tmp_path):
    # A targets file asking for one instance per (image, object): the toy split has 15 instances (all >= 10 %
    # visible) in 8 (image, object) pairs, several objects twice or three times in an image.
    root = tmp_path / "toy"
    shutil.copytree(toy_dataset, root)
    frames = load_frames(root)
    pairs = sorted({(f.scene_id, f.im_id, g.obj_id) for f in frames for g in f.instances})
    assert len(pairs) == 8 and sum(len(f.instances) for f in frames) == 15
    (root / "test_targets_bop19.json").write_text(json.dumps(
        [{"scene_id": s, "im_id": i, "obj_id": o, "inst_count": 1} for s, i, o in pairs]))
    results, _ = _write(tmp_path, estimates_from_gt(root))
    # Equal scores: each target keeps its first estimate, the GT of its first (and most visible) instance.
    toolkit = write_report(root, results, tmp_path / "toolkit", names={})
    old = write_report(root, results, tmp_path / "old", names={}, targets="visib_fract")
    assert toolkit["bop"]["targets_count"] == 8 and toolkit["bop"]["AR_MSSD"] == 1.0
    assert old["bop"]["targets_count"] == 15 and old["bop"]["AR_MSSD"] == pytest.approx(8 / 15)
    assert "inst_count most visible" in toolkit["markdown"] and "visib_fract >= 0.1" in old["markdown"]
    with pytest.raises(ValueError, match="targets must be one of"):
        write_report(root, results, tmp_path / "bad", targets="bop19")
