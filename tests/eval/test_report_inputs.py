"""What ``write_report`` says about its inputs: where the targets came from, boxes that are not boxes of
the image (corners where BOP has [x, y, w, h]), rows given twice."""

import json
import shutil
import warnings

import numpy as np
import pytest

from eval.test_report import estimates_from_gt, gt_detections
from ssd6d.data.bop import Detection2D, load_frames, load_models, write_detections_json, write_results_csv
from ssd6d.eval.report import write_report
from ssd6d.eval.report_checks import check_detections_in_dataset

WIDTH, HEIGHT = 160, 120  # the toy dataset's images (tests/eval/conftest.py)


def caught_messages(call) -> tuple[object, list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = call()
    return result, [str(w.message) for w in caught]


def test_without_the_targets_file_evaluate_warns_and_the_note_says_where_the_targets_came_from(toy_dataset, tmp_path):
    root = tmp_path / "toy"
    shutil.copytree(toy_dataset, root)
    frames = load_frames(root)
    write_results_csv(tmp_path / "gt.csv", estimates_from_gt(root))
    with pytest.warns(UserWarning, match=r"test_targets_bop19.json not found: the targets are made from the ground "
                                         r"truth of all 6 images of the split"):
        made = write_report(root, tmp_path / "gt.csv", tmp_path / "made", names={})
    assert "Targets from the ground truth (test_targets_bop19.json not found" in made["markdown"]
    assert made["bop"]["targets_file"] is None and made["bop"]["targets_count"] == 15  # every instance

    # BOP's file, listing the first three images only: those are scored, and the note names the file
    listed = frames[:3]
    targets = {}
    for f in listed:
        for g in f.instances:
            targets[(f.scene_id, f.im_id, g.obj_id)] = targets.get((f.scene_id, f.im_id, g.obj_id), 0) + 1
    (root / "test_targets_bop19.json").write_text(json.dumps(
        [{"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for (s, i, o), n in targets.items()]))
    report, messages = caught_messages(lambda: write_report(root, tmp_path / "gt.csv", tmp_path / "file", names={}))
    assert not [m for m in messages if "not found" in m]
    assert f"Targets from {root / 'test_targets_bop19.json'}. Valid ground truth" in report["markdown"]
    assert "not found" not in report["markdown"]
    assert report["bop"]["targets_file"] == str(root / "test_targets_bop19.json")
    assert report["bop"]["targets_count"] == sum(len(f.instances) for f in listed) < 15


def test_boxes_written_as_corners_are_refused_naming_the_entry_and_bops_format(toy_dataset, tmp_path):
    detections = gt_detections(toy_dataset)
    corners = [{"scene_id": d.scene_id, "image_id": d.im_id, "category_id": d.obj_id, "score": 1.0,
                "bbox": d.box.tolist()} for d in detections]  # [x1, y1, x2, y2] where BOP has [x, y, w, h]
    path = tmp_path / "corners.json"
    path.write_text(json.dumps(corners))
    # read as [x, y, w, h], a box reaches to x1 + x2, y1 + y2: the first one more than half an image past the border
    first = next(i for i, d in enumerate(detections)
                 if d.box[0] + d.box[2] > 1.5 * WIDTH or d.box[1] + d.box[3] > 1.5 * HEIGHT)
    write_results_csv(tmp_path / "gt.csv", estimates_from_gt(toy_dataset))
    x1, y1, x2, y2 = (f"{v:g}" for v in detections[first].box)
    with pytest.raises(ValueError, match=rf"corners.json: detection {first}: 'bbox' \[{x1}, {y1}, {x2}, {y2}\] is "
                                         r"not a box of image .*more than half the 160 x 120 image past its border\. "
                                         r"BOP boxes are \[x, y, w, h\]"):
        write_report(toy_dataset, tmp_path / "gt.csv", tmp_path / "out", detections=path)


@pytest.mark.parametrize("box, problem", [
    ([170.0, 10.0, 190.0, 30.0], "it lies outside the 160 x 120 image"),
    ([10.0, -80.0, 40.0, 20.0], r"it reaches from \(10, -80\) to \(40, 20\), more than half"),
])
def test_boxes_outside_the_image_or_far_past_it_are_refused(toy_dataset, tmp_path, box, problem):
    frame, models = load_frames(toy_dataset)[0], load_models(toy_dataset)
    detection = Detection2D(frame.scene_id, frame.im_id, 1, 0.5, np.array(box))
    with pytest.raises(ValueError, match=rf"d.json: detection 0: .*{problem}"):
        check_detections_in_dataset([detection], [frame], models, tmp_path / "d.json")


def test_a_whole_objects_box_reaching_a_little_past_the_border_is_kept(toy_dataset, tmp_path):
    frame, models = load_frames(toy_dataset)[0], load_models(toy_dataset)
    # an object the image cuts: its whole box reaches 30 px past the right and 20 px past the top border
    detection = Detection2D(frame.scene_id, frame.im_id, 1, 0.5, np.array([140.0, -20.0, 190.0, 40.0]))
    check_detections_in_dataset([detection], [frame], models, tmp_path / "d.json")


def test_rows_given_twice_are_reported_and_scored_as_given(toy_dataset, tmp_path):
    estimates, boxes = estimates_from_gt(toy_dataset), gt_detections(toy_dataset)
    write_results_csv(tmp_path / "twice.csv", estimates + estimates)
    write_detections_json(tmp_path / "twice.json", boxes + boxes)
    report, messages = caught_messages(lambda: write_report(
        toy_dataset, tmp_path / "twice.csv", tmp_path / "out", names={}, detections=tmp_path / "twice.json"))
    rows = f"{tmp_path / 'twice.csv'}: 15 of 30 rows repeat an earlier one exactly: they are kept and scored"
    entries = f"{tmp_path / 'twice.json'}: 15 of 30 entries repeat an earlier one exactly"
    assert [m for m in messages if m.startswith(rows)] and [m for m in messages if m.startswith(entries)]
    assert any(note.startswith(rows) for note in report["notes"]) and rows in report["markdown"]
    for row in report["paper"].values():  # each instance found once, its repeat a false positive at the same score
        assert row["F1"] == pytest.approx(2 / 3)
    once = write_report(toy_dataset, tmp_path / "twice.csv", tmp_path / "again", names={})
    assert any(note.startswith(rows) for note in once["notes"])  # without a detections file too
