"""``python -m ssd6d.evaluate`` refuses results CSVs that would be scored wrongly without a word: R that is not
a rotation, non-finite numbers, t in the wrong unit. Each error names the file and the line."""

import re
import sys

import numpy as np
import pytest

from ssd6d.data.bop import BopFormatError, PoseEstimate, load_frames, read_results_csv, write_results_csv

REFLECT_Z = np.diag([1.0, 1.0, -1.0])


def ground_truth_estimates(root):
    return [PoseEstimate(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t) for f in load_frames(root, "test")
            for g in f.instances]


def evaluate(root, csv, out, monkeypatch, capsys) -> tuple[int, str]:
    """``python -m ssd6d.evaluate`` in this process (Hydra's command line, without the interpreter's start):
    the exit status and stderr."""
    from ssd6d.evaluate import main

    monkeypatch.setattr(sys, "argv", ["ssd6d.evaluate", f"dataset_root={root}", f"results={csv}", f"out_dir={out}"])
    with pytest.raises(SystemExit) as exit_info:
        main()
    return exit_info.value.code, capsys.readouterr().err


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda e: {"R": 2 * e.R}, r"line 3: 'R' is not a rotation matrix: max \|R\^T R - I\| = 3"),
        (lambda e: {"R": np.arange(1.0, 10.0).reshape(3, 3)}, "line 3: 'R' is not a rotation matrix"),
        (lambda e: {"R": e.R @ REFLECT_Z}, r"line 3: 'R' is not a rotation matrix: a reflection \(det < 0\)"),
        (lambda e: {"R": np.where(np.eye(3) > 0, np.nan, e.R)}, "line 3: 'R' must be finite"),
        (lambda e: {"t": e.t * np.array([1.0, np.nan, 1.0])}, "line 3: 't' must be finite"),
        (lambda e: {"score": float("inf")}, "line 3: 'score' must be finite"),
    ],
    ids=["2R", "1..9", "reflection", "nan-R", "nan-t", "inf-score"],
)
def test_evaluate_names_the_file_and_line_of_a_row_that_is_not_a_pose(toy_dataset, tmp_path, change, message,
                                                                      monkeypatch, capsys):
    good, bad = ground_truth_estimates(toy_dataset)[:2]
    fields = {"scene_id": bad.scene_id, "im_id": bad.im_id, "obj_id": bad.obj_id, "score": 1.0, "R": bad.R,
              "t": bad.t} | change(bad)
    csv = tmp_path / "bad.csv"
    write_results_csv(csv, [good, PoseEstimate(**fields)])
    status, stderr = evaluate(toy_dataset, csv, tmp_path / "report", monkeypatch, capsys)
    assert status == 1
    assert any(re.search(f"{re.escape(str(csv))}: {message}", line) for line in stderr.splitlines()), stderr[-2000:]
    assert not (tmp_path / "report" / "metrics.json").exists()


def test_evaluate_hints_at_the_unit_of_a_results_file_in_metres(toy_dataset, tmp_path, monkeypatch, capsys):
    in_metres = [PoseEstimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R, e.t / 1000.0)
                 for e in ground_truth_estimates(toy_dataset)]
    csv = tmp_path / "metres.csv"
    write_results_csv(csv, in_metres)
    status, stderr = evaluate(toy_dataset, csv, tmp_path / "report", monkeypatch, capsys)
    assert status == 1
    assert f"{csv}: the median estimate depth is" in stderr
    assert "written in metres?" in stderr and "BOP results hold t in millimetres" in stderr


def test_one_wild_translation_among_plausible_ones_is_a_wrong_pose_not_a_unit_error(toy_dataset, tmp_path):
    from ssd6d.eval.report_checks import check_depth_units

    frames = load_frames(toy_dataset, "test")
    estimates = ground_truth_estimates(toy_dataset)
    estimates[0] = PoseEstimate(0, estimates[0].im_id, estimates[0].obj_id, 1.0, estimates[0].R, np.array([0, 0, 1e-4]))
    check_depth_units(estimates, frames, "results.csv")  # the median is still at the ground truth's depths
    with pytest.raises(ValueError, match="too large"):
        check_depth_units([PoseEstimate(0, 0, 1, 1.0, np.eye(3), np.array([0, 0, 500.0]))], frames, "results.csv")


def test_rotations_rounded_like_bop_files_are_accepted_and_slightly_wrong_ones_refused(tmp_path):
    rng = np.random.default_rng(0)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = Q * np.sign(np.linalg.det(Q))
    rows = {"rounded": np.round(R, 3), "scaled": 1.02 * R}
    for name, matrix in rows.items():
        (tmp_path / f"{name}.csv").write_text(
            "scene_id,im_id,obj_id,score,R,t,time\n"
            f"1,2,3,0.5,{' '.join(map(str, matrix.ravel()))},1 2 800,-1\n")
    assert np.allclose(read_results_csv(tmp_path / "rounded.csv")[0].R, np.round(R, 3))
    with pytest.raises(BopFormatError, match=r"scaled.csv: line 2: 'R' is not a rotation matrix"):
        read_results_csv(tmp_path / "scaled.csv")
