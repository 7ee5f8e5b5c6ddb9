"""A short version of the demo path (make demo): train a few steps, test on held-out scenes, evaluate; (slow) then
the shipped checkpoint on the real frames."""

import numpy as np
import pytest
from tiny_demo import TINY, tiny_demo

from ssd6d.data.bop import load_frames, read_results_csv
from ssd6d.demo import demo_config, run_demo
from ssd6d.model.checkpoint import read_checkpoint


def test_the_demo_defaults_fit_its_time_budget():
    cfg = demo_config([])
    assert cfg.train.max_minutes <= 15 and cfg.model.backbone == "efficientnet_lite0"
    assert cfg.refine.mode == "rgb" and cfg.demo.real_frames.refine == "rgb" and cfg.demo.test_images > 0
    # test scenes at the camera's full size, the training scenes' camera scaled down
    assert (cfg.demo.test_width, cfg.demo.test_height) == (640, 480) == (4 * cfg.data.width, 4 * cfg.data.height)


def test_short_demo_leaves_checkpoint_logs_overlays_and_metrics(tmp_path_factory):
    check_the_synthetic_test(*tiny_demo(tmp_path_factory.getbasetemp()))


@pytest.mark.slow
def test_short_demo_then_tests_the_shipped_checkpoint_on_the_real_frames(tmp_path):
    report = run_demo([f"demo.run_dir={tmp_path}", *TINY])
    check_the_synthetic_test(tmp_path, report)
    real = tmp_path / "real_frames"
    assert sorted(p.name for p in (real / "overlays").glob("*.png")) == [
        "000002_000003.png", "000002_000008.png", "000002_000017.png"]
    real_estimates = read_results_csv(real / "results.csv")
    assert {e.im_id for e in real_estimates} <= {3, 8, 17}
    assert len(real_estimates) > 3 * 2  # decoded as the checkpoint stores (top 20), not as the demo's top 2
    assert report["real_frames"]["bop"]["targets_count"] > 0
    assert len(report["real_frames"]["stages"]) == report["real_frames"]["bop"]["targets_count"]


def check_the_synthetic_test(tmp_path, report):
    """A demo run's checkpoint, logs, synthetic test split, overlays, results, metrics and stage report."""
    assert (tmp_path / "checkpoints" / "best.pt").is_file()
    assert any((tmp_path / "tensorboard").iterdir())
    frames = load_frames(tmp_path / "test_data", "test")
    assert len(frames) == 2
    assert frames[0].read_rgb().shape == (3, 480, 640)
    # the test camera is the training camera (the checkpoint's K, 160 x 120) scaled 4x: the network sees the same
    trained_K = np.asarray(read_checkpoint(tmp_path / "checkpoints" / "best.pt")["meta"]["K"])
    np.testing.assert_allclose(frames[0].K, trained_K * np.array([[4.0], [4.0], [1.0]]), rtol=1e-4)
    overlays = sorted(p.name for p in (tmp_path / "overlays").glob("*.png"))
    assert overlays == [f"{f.scene_id:06d}_{f.im_id:06d}.png" for f in frames]
    names = {1: "ape", 9: "duck", 11: "glue"}  # conf/dataset/demo.yaml's, which the checkpoint stores
    objects = read_checkpoint(tmp_path / "checkpoints" / "best.pt")["objects"]
    assert {entry["obj_id"]: entry["name"] for entry in objects} == names
    estimates = read_results_csv(tmp_path / "results.csv")
    assert len(estimates) == 4  # top_k 2 per image at threshold 0: the untrained net still detects
    assert {e.obj_id for e in estimates} <= set(names)
    assert (tmp_path / "eval" / "metrics.md").read_text() == report["markdown"]
    assert set(report["paper"]) <= set(names.values())
    assert (tmp_path / "eval" / "plots" / "f1_vs_threshold.png").is_file()
    # the stage report of every valid target of the test scenes
    assert (tmp_path / "eval" / "stages.md").is_file() and (tmp_path / "eval" / "stage_recall.png").is_file()
    assert len(report["stages"]) == report["bop"]["targets_count"]
