"""The evaluation report and ``python -m ssd6d.evaluate``: perfect and perturbed estimates, bad rows, outputs."""

import json
import subprocess
import sys

import numpy as np
import pytest

from ssd6d.data.bop import Detection2D, PoseEstimate, load_frames, write_detections_json, write_results_csv
from ssd6d.eval.report import write_report

PERFECT = {"F1": 1.0, "AP": 1.0, "IoU": 1.0, "VSS": 1.0, "ADD": 1.0, "ADD-S": 1.0}


def estimates_from_gt(root, shift=lambda obj_id: 0.0, score=1.0):
    return [
        PoseEstimate(f.scene_id, f.im_id, g.obj_id, score, g.R, g.t + np.array([shift(g.obj_id), 0.0, 0.0]))
        for f in load_frames(root, "test") for g in f.instances
    ]


def gt_detections(root, score=1.0):
    """The right boxes: each GT instance's amodal box (scene_gt_info.json's bbox_obj), one per GT estimate."""
    return [Detection2D(f.scene_id, f.im_id, g.obj_id, score, g.bbox_obj) for f in load_frames(root, "test")
            for g in f.instances]


def test_ground_truth_scores_perfectly(toy_dataset, tmp_path):
    write_results_csv(tmp_path / "gt.csv", estimates_from_gt(toy_dataset))
    write_detections_json(tmp_path / "detections.json", gt_detections(toy_dataset))
    report = write_report(toy_dataset, tmp_path / "gt.csv", tmp_path / "out", names={},
                              detections=tmp_path / "detections.json")
    for row in report["paper"].values():
        assert row == PERFECT
    assert "network boxes of" in report["notes"][0]
    assert report["bop"]["AR_MSSD"] == 1.0 and report["bop"]["AR_MSPD"] == 1.0
    assert report["bop"]["vsd_computed"] and report["bop"]["AR_VSD"] == 1.0  # the synthetic split has depth
    for name in ("metrics.md", "paper_metrics.csv", "bop_metrics.csv", "metrics.json"):
        assert (tmp_path / "out" / name).is_file()
    pngs = sorted(p.name for p in (tmp_path / "out" / "plots").glob("*.png"))
    assert pngs == ["add_recall.png", "f1_vs_threshold.png", "precision_recall.png", "rotation_error.png",
                    "translation_error.png"]


def test_known_shift_gives_the_implied_recalls(toy_dataset, tmp_path):
    from ssd6d.data.bop import load_models

    diameters = {i: m.diameter for i, m in load_models(toy_dataset).items()}
    # 0.22 x diameter along x: ADD = 0.22 d fails the 0.1 d test; MSSD passes the thresholds 0.25 .. 0.5 (6 of 10).
    write_results_csv(tmp_path / "shift.csv", estimates_from_gt(toy_dataset, lambda o: 0.22 * diameters[o]))
    report = write_report(toy_dataset, tmp_path / "shift.csv", tmp_path / "out", names={})
    for row in report["paper"].values():
        assert row["ADD"] == 0.0
    assert report["bop"]["AR_MSSD"] == pytest.approx(0.6)


def test_f1_counts_false_positives_and_misses(toy_dataset, tmp_path):
    gt = estimates_from_gt(toy_dataset)
    kept = gt[1:]  # one instance missed
    far = [PoseEstimate(e.scene_id, e.im_id, e.obj_id, 0.9, e.R, e.t + np.array([0.0, 0.0, 0.3])) for e in gt[:1]]
    write_results_csv(tmp_path / "mixed.csv", kept + far)  # ... and one estimate twice as far away: wrong box
    report = write_report(toy_dataset, tmp_path / "mixed.csv", tmp_path / "out", names={})
    obj = str(gt[0].obj_id)
    num_gt = sum(e.obj_id == gt[0].obj_id for e in gt)
    # Best threshold keeps only the correct ones (score 1.0 > 0.9): TP = num_gt - 1, no FP.
    assert report["paper"][obj]["F1"] == pytest.approx(2 * (num_gt - 1) / (num_gt - 1 + num_gt))


@pytest.mark.parametrize(
    "change, message",
    [({"obj_id": 7}, "line 2: object 7 is not a model"), ({"im_id": 999}, r"line 2: image \(scene 0, im 999\)")],
)
def test_rows_naming_what_the_dataset_lacks_are_errors(toy_dataset, tmp_path, change, message):
    e = estimates_from_gt(toy_dataset)[0]
    fields = {"scene_id": e.scene_id, "im_id": e.im_id, "obj_id": e.obj_id, "score": 1.0, "R": e.R, "t": e.t}
    fields |= change
    write_results_csv(tmp_path / "bad.csv", [PoseEstimate(**fields)])
    with pytest.raises(ValueError, match=message):
        write_report(toy_dataset, tmp_path / "bad.csv", tmp_path / "out")


@pytest.mark.slow  # ~30 s; tests/eval/test_bop_lmo.py covers the BOP half on these frames by default
def test_ground_truth_of_real_lmo_frames_scores_perfectly(lmo_dir, tmp_path):
    frames = load_frames(lmo_dir)
    write_results_csv(tmp_path / "gt.csv", [PoseEstimate(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t)
                                            for f in frames for g in f.instances])
    report = write_report(lmo_dir, tmp_path / "gt.csv", tmp_path / "out")
    assert set(report["paper"]) == {"ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"}
    for row in report["paper"].values():  # no detections file: pose IoU is not computed
        assert row == PERFECT | {"IoU": None}
    assert report["bop"]["AR"] == 1.0
    assert report["bop"]["AR_VSD"] is None and not report["bop"]["vsd_computed"]  # LM-O slice: no depth
    assert "| **mean** | n/a | 100.0 | 100.0 | 100.0 |" in (tmp_path / "out" / "metrics.md").read_text()


def test_evaluate_cli_prints_and_writes_the_report(toy_dataset, tmp_path):
    write_results_csv(tmp_path / "gt.csv", estimates_from_gt(toy_dataset))
    write_detections_json(tmp_path / "detections.json", gt_detections(toy_dataset))
    out = subprocess.run(
        [sys.executable, "-m", "ssd6d.evaluate", f"dataset_root={toy_dataset}", f"results={tmp_path / 'gt.csv'}",
         f"detections={tmp_path / 'detections.json'}", "targets=visib_fract", f"out_dir={tmp_path / 'report'}"],
        check=False, capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "| **mean** | 100.0 | 100.0 | 100.0 | 100.0 | 100.0 | 100.0 |" in out.stdout
    assert "visib_fract >= 0.1" in out.stdout
    # the toy split has no test_targets_bop19.json: the report says where its targets came from, and warns
    assert "Targets from the ground truth (test_targets_bop19.json not found" in out.stdout
    assert "test_targets_bop19.json not found: the targets are made from the ground truth" in out.stderr
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert metrics["bop"]["AR_MSSD"] == 1.0 and metrics["bop"]["targets"] == "visib_fract"
    assert metrics["paper_meta"]["detections"] == str(tmp_path / "detections.json")
