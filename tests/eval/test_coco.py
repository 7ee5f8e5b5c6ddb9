"""COCO-style detection AP (``ssd6d.eval.coco``): a case computed by hand, the paper's AP beside COCO's AP50 on the
same boxes, the ground truth made from scene_gt_info.json as the BOP toolkit makes it, and ``evaluate``'s printed
COCO AP against pycocotools run by hand on the same files."""

import json
import re
import sys

import cv2
import numpy as np
import pytest
import torch
import torchvision.ops
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from eval.standins import Frame
from eval.test_report import estimates_from_gt, gt_detections
from ssd6d.data.bop import Detection2D, GtInstance, write_detections_json, write_results_csv
from ssd6d.eval.coco import coco_detection_ap, coco_ground_truth, coco_results
from ssd6d.eval.detection import average_precision_per_class
from ssd6d.evaluate import main as evaluate_main


def _ground_truth(boxes_of_object: dict[int, list]) -> dict:
    """COCO ground truth of xywh boxes, all in one 200 x 200 image."""
    annotations = []
    for obj_id, boxes in boxes_of_object.items():
        for box in boxes:
            annotations.append({"id": len(annotations) + 1, "image_id": 0, "category_id": obj_id, "bbox": box,
                                "area": box[2] * box[3], "iscrowd": 0})
    return {"images": [{"id": 0, "width": 200, "height": 200}], "annotations": annotations,
            "categories": [{"id": obj_id, "name": str(obj_id)} for obj_id in boxes_of_object]}


def test_a_case_computed_by_hand():
    # Two boxes of object 1. Detection 0.9 is the first exactly (IoU 1); detection 0.8 covers 62 of the second's
    # 100 rows (IoU 0.62). At the IoU thresholds 0.5, 0.55, 0.6 both are right: precision 1 to recall 1, AP 1.
    # At 0.65 ... 0.95 (7 thresholds) only the first: precision 1 to recall 0.5, then nothing; COCO samples the
    # curve at the 101 recalls 0, 0.01, ..., 1, of which 51 are <= 0.5: AP 51/101.
    boxes = [[0, 0, 100, 100], [100, 100, 100, 100]]
    gt = _ground_truth({1: boxes})
    results = [{"image_id": 0, "category_id": 1, "score": 0.9, "bbox": [0, 0, 100, 100]},
               {"image_id": 0, "category_id": 1, "score": 0.8, "bbox": [100, 100, 100, 62]}]
    ap = coco_detection_ap(gt, results)
    assert ap["AP50"] == pytest.approx(1.0, abs=1e-12)
    assert ap["AP75"] == pytest.approx(51 / 101, abs=1e-12)
    assert ap["AP"] == pytest.approx((3 * 1.0 + 7 * 51 / 101) / 10, abs=1e-12)
    # An object with a box and no detection has AP 0: COCO's AP is the mean over the objects, halved.
    halved = coco_detection_ap(_ground_truth({1: boxes, 2: [[0, 0, 9, 9]]}), results)
    assert halved == pytest.approx({k: v / 2 for k, v in ap.items()}, abs=1e-12)
    assert coco_detection_ap(gt, []) == {"AP": 0.0, "AP50": 0.0, "AP75": 0.0}  # no detections
    assert coco_detection_ap(_ground_truth({1: []}), results) == {"AP": None, "AP50": None, "AP75": None}


def _random_case(seed: int):
    """Three images, three objects: each box found by a jittered detection (or missed), plus false positives;
    distinct scores, all boxes in the 200 x 200 image."""
    rng = np.random.default_rng(seed)
    gt, dets = [], []
    for image in range(3):
        for obj_id in (1, 2, 3):
            for _ in range(rng.integers(1, 4)):
                x, y, w, h = rng.uniform(0, 100), rng.uniform(0, 100), rng.uniform(20, 90), rng.uniform(20, 90)
                gt.append((image, obj_id, [x, y, x + w, y + h]))
                if rng.random() < 0.8:
                    dx, dy = rng.normal(0, 0.15 * w), rng.normal(0, 0.15 * h)
                    dets.append((image, obj_id, [x + dx, y + dy, x + dx + w, y + dy + h]))
            for _ in range(rng.integers(0, 3)):
                x, y = rng.uniform(0, 150, 2)
                dets.append((image, obj_id, [x, y, x + rng.uniform(10, 50), y + rng.uniform(10, 50)]))
    scores = rng.permutation(len(dets)) / len(dets) + 0.01
    return gt, [(i, o, b, s) for (i, o, b), s in zip(dets, scores)]


def test_the_papers_ap_and_cocos_ap50_on_the_same_boxes():
    gt, dets = _random_case(seed=2)
    boxes, gt_boxes = np.array([d[2] for d in dets]), np.array([g[2] for g in gt])
    labels, gt_labels = [d[1] for d in dets], [g[1] for g in gt]
    images, gt_images = [d[0] for d in dets], [g[0] for g in gt]
    # The two match alike unless an IoU is 0.5 exactly (the paper takes > 0.5, COCO >= 0.5): none is near it.
    same = (np.array(images)[:, None] == gt_images) & (np.array(labels)[:, None] == gt_labels)
    iou = torchvision.ops.box_iou(torch.tensor(boxes), torch.tensor(gt_boxes)).numpy()[same]
    assert not ((iou > 0.49) & (iou < 0.51)).any()
    coco_gt = {"images": [{"id": i, "width": 200, "height": 200} for i in range(3)],
               "annotations": [{"id": k + 1, "image_id": i, "category_id": o, "bbox": [b[0], b[1], b[2] - b[0],
                                b[3] - b[1]], "area": 1.0, "iscrowd": 0} for k, (i, o, b) in enumerate(gt)],
               "categories": [{"id": o, "name": str(o)} for o in (1, 2, 3)]}
    results = [{"image_id": i, "category_id": o, "score": s, "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]]}
               for i, o, b, s in dets]
    ap50 = coco_detection_ap(coco_gt, results)["AP50"]
    args = (boxes, [d[3] for d in dets], labels, images, gt_boxes, gt_labels, gt_images)
    # The paper's matching with COCO's 101-point interpolation is COCO's AP50 ...
    coco101 = average_precision_per_class(*args, interpolation="coco101")
    assert np.mean(list(coco101.values())) == pytest.approx(ap50, abs=1e-9)
    # ... and the paper's AP, the exact area under the same curve, differs from it by less than 1/101 per object
    # (101 samples of a falling step curve against its integral), here by some thousandths.
    paper = average_precision_per_class(*args)
    differences = [abs(paper[o] - coco101[o]) for o in (1, 2, 3)]
    assert max(differences) <= 1 / 101 and 0.001 < max(differences)
    assert abs(np.mean(list(paper.values())) - ap50) <= 1 / 101


def test_the_ground_truth_is_the_toolkits_whole_object_box_in_the_image(tmp_path):
    cv2.imwrite(str(tmp_path / "000001.png"), np.zeros((120, 160, 3), np.uint8))
    R, t = np.eye(3), np.zeros(3)
    instances = (
        # partly outside the image on the left: the whole object's box is cut at x = 0
        GtInstance(1, R, t, bbox_obj=np.array([-20.0, 10, 40, 50]), bbox_visib=np.array([0.0, 20, 30, 40]),
                   visib_fract=0.6),
        # 5 % visible: marked "ignore" by the toolkit, which pycocotools does not honour; it counts
        GtInstance(2, R, t, bbox_obj=np.array([100.0, 60, 150, 110]), bbox_visib=np.array([140.0, 100, 150, 110]),
                   visib_fract=0.05),
        GtInstance(2, R, t, bbox_obj=np.array([-1.0] * 4), bbox_visib=np.array([-1.0] * 4), visib_fract=0.0),
        GtInstance(7, R, t, bbox_obj=np.array([0.0, 0, 10, 10]), bbox_visib=np.array([0.0, 0, 10, 10]),
                   visib_fract=1.0),  # not one of the objects evaluated
    )
    frame = Frame(2, 1, np.eye(3), tmp_path / "000001.png", None, instances)
    amodal = coco_ground_truth([frame], {1, 2})
    assert amodal["images"] == [{"id": 0, "scene_id": 2, "im_id": 1, "width": 160, "height": 120}]
    assert [(a["id"], a["category_id"], a["bbox"]) for a in amodal["annotations"]] == [
        (1, 1, [0.0, 10.0, 40.0, 40.0]), (2, 2, [100.0, 60.0, 50.0, 50.0])]
    modal = coco_ground_truth([frame], {1, 2}, boxes="modal")
    assert [a["bbox"] for a in modal["annotations"]] == [[0.0, 20.0, 30.0, 20.0], [140.0, 100.0, 10.0, 10.0]]
    assert [c["id"] for c in amodal["categories"]] == [1, 2]
    without_info = Frame(2, 1, np.eye(3), tmp_path / "000001.png", None, (GtInstance(1, R, t),))
    assert coco_ground_truth([without_info], {1}) is None
    # Detections keep their boxes as given, in the ground truth's images only
    detections = [Detection2D(2, 1, 1, 0.5, np.array([-5.0, 10, 40, 50])), Detection2D(2, 9, 1, 0.5, np.zeros(4))]
    assert coco_results(detections, amodal) == [{"image_id": 0, "category_id": 1, "score": 0.5,
                                                  "bbox": [-5.0, 10.0, 45.0, 40.0]}]
    with pytest.raises(ValueError, match="COCO boxes must be one of"):
        coco_ground_truth([frame], {1}, boxes="visible")


def _by_hand(root, detections_json) -> np.ndarray:
    """pycocotools on the dataset's scene_gt_info.json and the detections file, read as plain JSON: the toolkit's
    amodal boxes (bbox_obj [x, y, w = last column - first, h] cut at the image border), every instance with a
    visible pixel, the 160 x 120 images of every scene."""
    images, annotations = [], []
    for scene in sorted((root / "test").iterdir()):
        infos, gts = (json.loads((scene / f"{n}.json").read_text()) for n in ("scene_gt_info", "scene_gt"))
        for im_id in sorted(gts, key=int):
            images.append({"id": len(images), "width": 160, "height": 120, "key": (int(scene.name), int(im_id))})
            for gt, info in zip(gts[im_id], infos[im_id]):
                if info["bbox_visib"] == [-1, -1, -1, -1]:
                    continue
                x, y, w, h = info["bbox_obj"]
                x1, y1, x2, y2 = max(x, 0), max(y, 0), min(x + w + 1, 160), min(y + h + 1, 120)
                annotations.append({"id": len(annotations) + 1, "image_id": images[-1]["id"], "iscrowd": 0,
                                    "category_id": gt["obj_id"], "bbox": [x1, y1, x2 - x1, y2 - y1], "area": 1.0})
    gt = COCO()
    gt.dataset = {"images": images, "annotations": annotations, "categories": [{"id": 1}, {"id": 2}]}
    gt.createIndex()
    image_of = {im["key"]: im["id"] for im in images}
    results = [dict(d, image_id=image_of[(d["scene_id"], d["image_id"])])
               for d in json.loads(detections_json.read_text())]
    evaluation = COCOeval(gt, gt.loadRes(results), "bbox")
    evaluation.evaluate()
    evaluation.accumulate()
    evaluation.summarize()
    return evaluation.stats[:3]


def test_evaluate_prints_the_coco_ap_that_pycocotools_gives_by_hand(toy_dataset, tmp_path, monkeypatch, capsys):
    # The toy split's boxes, a few pixels off, some missing, plus one wrong box a frame: an AP well inside (0, 1)
    rng = np.random.default_rng(1)
    estimates, detections = [], []
    for e, d in zip(estimates_from_gt(toy_dataset), gt_detections(toy_dataset)):
        if rng.random() < 0.8:
            estimates.append(e)
            detections.append(Detection2D(d.scene_id, d.im_id, d.obj_id, rng.uniform(0.3, 1), d.box + rng.normal(0, 3, 4)))
    for e in estimates_from_gt(toy_dataset)[::3]:
        estimates.append(e)
        detections.append(Detection2D(e.scene_id, e.im_id, e.obj_id, rng.uniform(0, 0.7), np.array([0.0, 0, 30, 30])))
    write_results_csv(tmp_path / "results.csv", estimates)
    write_detections_json(tmp_path / "detections.json", detections)
    out = tmp_path / "report"
    monkeypatch.setattr(sys, "argv", ["evaluate", f"dataset_root={toy_dataset}", f"results={tmp_path / 'results.csv'}",
                                      f"detections={tmp_path / 'detections.json'}", f"out_dir={out}"])
    evaluate_main()
    printed = capsys.readouterr().out
    row = re.search(r"\| amodal \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|", printed)
    expected = _by_hand(toy_dataset, tmp_path / "detections.json")
    assert 0.2 < expected[0] < expected[1] < 1  # a case where the thresholds differ
    assert [float(v) for v in row.groups()] == [round(100 * v, 1) for v in expected]
    coco = json.loads((out / "metrics.json").read_text())["coco"]
    assert [coco[k] for k in ("AP", "AP50", "AP75")] == pytest.approx(expected, abs=1e-12)
    assert coco["detections"] == len(detections) and coco["boxes"] == "amodal"
