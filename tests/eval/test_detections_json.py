"""BOP's 2D detection results JSON: writer, validating reader, Detections -> boxes, and ssd6d.detect writing it."""

import json

import cv2
import numpy as np
import pytest
import torch
import trimesh
from hydra import compose, initialize_config_dir

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import (
    BopFormatError,
    Detection2D,
    object_model_from_mesh,
    read_detections_json,
    read_results_csv,
    write_detections_json,
    write_models,
)
from ssd6d.eval.paper_records import link_detections
from ssd6d.infer.detections import Detections


def test_boxes_are_written_as_coco_xywh_and_read_back(tmp_path):
    detections = [Detection2D(2, 7, 5, 0.75, np.array([10.0, 20.0, 30.5, 60.0]), 0.125),
                  Detection2D(2, 8, 1, 0.5, np.array([0.0, 0.0, 0.0, 0.0]))]
    write_detections_json(tmp_path / "d.json", detections)
    entries = json.loads((tmp_path / "d.json").read_text())
    # Top-left corner and size, w = x2 - x1 (COCO's, as BOP's 2D detection task reads it), ints where integral.
    assert entries[0] == {"scene_id": 2, "image_id": 7, "category_id": 5, "score": 0.75, "bbox": [10, 20, 20.5, 40],
                          "time": 0.125}
    assert entries[1]["bbox"] == [0, 0, 0, 0] and entries[1]["time"] == -1.0
    back = read_detections_json(tmp_path / "d.json")
    assert [(d.scene_id, d.im_id, d.obj_id, d.score, d.time) for d in back] == [(2, 7, 5, 0.75, 0.125),
                                                                               (2, 8, 1, 0.5, -1.0)]
    np.testing.assert_array_equal(back[0].box, [10.0, 20.0, 30.5, 60.0])
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically: no temporary left
    write_detections_json(tmp_path / "empty.json", [])
    assert read_detections_json(tmp_path / "empty.json") == []


def test_other_methods_files_with_extra_keys_and_no_time_read(tmp_path):
    (tmp_path / "cnos.json").write_text(json.dumps([{"scene_id": 2, "image_id": 3, "category_id": 1, "score": 0.9,
                                                      "bbox": [1, 2, 3, 4], "segmentation": {"counts": [], "size": [0, 0]}}]))
    (d,) = read_detections_json(tmp_path / "cnos.json")
    assert d.time == -1.0 and d.box.tolist() == [1.0, 2.0, 4.0, 6.0]


GOOD = {"scene_id": 2, "image_id": 3, "category_id": 1, "score": 0.9, "bbox": [1, 2, 3, 4], "time": 0.1}


@pytest.mark.parametrize("content, message", [
    ({"a": 1}, "expected a JSON list of detections, got dict"),
    ([GOOD, {k: v for k, v in GOOD.items() if k != "bbox"}], "detection 1: missing key 'bbox'"),
    ([GOOD, GOOD | {"image_id": True}], "detection 1: 'image_id' must be an integer"),
    ([GOOD | {"category_id": 1.0}], "detection 0: 'category_id' must be an integer"),
    ([GOOD | {"score": "high"}], "detection 0: 'score' must be a finite number"),
    ([GOOD | {"bbox": [1, 2, 3]}], "detection 0: 'bbox' has 3 values, expected 4"),
    ([GOOD | {"bbox": [10, 20, 5, -1]}], r"detection 0: 'bbox' must be \[x, y, width, height\].*width, height >= 0"),
    ([GOOD, "box"], "detection 1: expected a JSON object"),
])
def test_malformed_files_name_the_file_and_the_entry(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(content))
    with pytest.raises(BopFormatError, match=f"{path}: {message}"):
        read_detections_json(path)


def test_a_missing_file_or_an_xywh_box_given_as_xyxy_is_an_error(tmp_path):
    with pytest.raises(BopFormatError, match="missing.json: file not found"):
        read_detections_json(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="x2 >= x1"):
        write_detections_json(tmp_path / "d.json", [Detection2D(1, 1, 1, 0.5, np.array([50.0, 50.0, 20.0, 20.0]))])
    assert not (tmp_path / "d.json").exists()


def test_detections_give_one_box_per_pose_estimate_in_the_same_order():
    N, P = 3, 2
    R = torch.eye(3).expand(N, P, 3, 3).clone()
    t = torch.tensor([0.0, 0.0, 1.0]).expand(N, P, 3).clone()
    boxes = torch.tensor([[1.0, 2.0, 3.0, 4.0], [10.0, 10.0, 20.0, 30.0], [5.0, 5.0, 6.0, 7.0]])
    dets = Detections(boxes, torch.tensor([4, 2, 4]), torch.tensor([0.9, 0.8, 0.3]), R, t, torch.ones(N, P),
                      torch.zeros(N, dtype=torch.long))
    boxes_2d, poses = dets.to_detections_2d(1, 5, 0.25), dets.to_pose_estimates(1, 5, 0.25)
    assert [(d.obj_id, d.score, d.time) for d in boxes_2d] == [(e.obj_id, e.score, e.time) for e in poses]
    np.testing.assert_array_equal(np.stack([d.box for d in boxes_2d]), boxes.double().numpy())
    assert link_detections(boxes_2d, poses) == [0, 1, 2]
    assert Detections.empty(P).to_detections_2d(1, 5) == []


def test_detect_writes_the_network_boxes_next_to_the_results(tmp_path):
    from ssd6d.detect import detect
    from ssd6d.model.checkpoint import save_checkpoint
    from ssd6d.model.ssd6d import build_ssd6d

    models = {2: object_model_from_mesh(2, trimesh.creation.box(extents=(0.1, 0.06, 0.04)))}
    write_models(tmp_path / "dataset", models)
    torch.manual_seed(0)
    config = {"backbone": "mobilenetv3_small_100", "num_classes": 1, "num_views": 25, "num_inplanes": 3,
              "image_size": 64}
    meta = {"obj_ids": [2], "view_level": 1, "hemisphere": True, "inplane_min_deg": -10.0,
            "inplane_max_deg": 10.0, "inplane_step_deg": 10.0, "image_size": 64,
            "K": [[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]], "width": 320, "height": 240,
            "dataset_root": str(tmp_path / "dataset")}
    checkpoint = save_checkpoint(tmp_path / "tiny.pt", build_ssd6d(**config), config, meta)
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "000004.png"),
                np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("detect", overrides=[f"checkpoint={checkpoint}", f"input={tmp_path / 'images'}",
                                           f"out_dir={tmp_path / 'out'}", f"infer.cache_dir={tmp_path / 'cache'}",
                                           "infer.score_threshold=0.0", "infer.top_k=3", "overlays=false"])
    estimates = read_results_csv(detect(cfg))
    boxes = read_detections_json(tmp_path / "out" / "detections.json")
    assert len(boxes) == len(estimates) == 3
    assert [(d.scene_id, d.im_id, d.obj_id, d.score) for d in boxes] == [
        (e.scene_id, e.im_id, e.obj_id, e.score) for e in estimates]
    assert all(d.time == e.time > 0 for d, e in zip(boxes, estimates))
    assert all((d.box[2:] > d.box[:2]).all() for d in boxes)
    assert link_detections(boxes, estimates) == [0, 1, 2]
