"""The Python API (``ssd6d.load_detector``, ``ssd6d.evaluate_results``) on the real LM-O frames shipped in the
package, checked against the pipeline the command lines run and against the frames' ground truth."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

import ssd6d
from ssd6d.assets import LMO_FRAMES_ROOT
from ssd6d.data.bop import PoseEstimate, load_frames, write_results_csv
from ssd6d.eval.pose import add
from ssd6d.infer import DecoderConfig
from ssd6d.inputs import checked_image
from ssd6d.pipeline import detect_image

INFER = {"score_threshold": 0.3}  # the README's example: the rest as the checkpoint stores it


@pytest.fixture(scope="module")
def detector(tmp_path_factory):
    return ssd6d.load_detector("lmo", infer={**INFER, "cache_dir": str(tmp_path_factory.mktemp("tables"))})


@pytest.fixture(scope="module")
def frames():
    return load_frames(LMO_FRAMES_ROOT, "test")


def test_poses_match_the_pipeline_and_find_objects(detector, frames):
    frame = frames[0]
    poses = detector(frame.rgb_path, frame.K, refine="none")
    rgb = checked_image(frame.rgb_path)  # as every door reads an image
    reference = detect_image(detector.detector, rgb, frame.K)
    assert len(poses) == len(reference) > 0
    assert [p.obj_id for p in poses] == reference.obj_ids.tolist()
    assert all(p.name in {"ape", "can", "cat", "driller", "duck", "eggbox", "glue", "holepuncher"} for p in poses)
    assert all(a.score >= b.score for a, b in itertools.pairwise(poses))
    np.testing.assert_allclose(np.stack([p.box for p in poses]), reference.boxes.numpy())
    for p in poses:
        assert p.R.shape == (3, 3) and p.t.shape == (3,) and 0.2 < p.t[2] < 3.0  # metres, in front
        np.testing.assert_allclose(p.R @ p.R.T, np.eye(3), atol=1e-5)
    # the same image as an array, a [0, 1] float tensor and a (3, H, W) uint8 one (as torchvision.io.read_image
    # gives it) gives the same poses
    for tensor in (frame.read_rgb(), torch.from_numpy(rgb).permute(2, 0, 1)):
        same = detector(tensor, frame.K, refine="none")
        assert [(p.obj_id, p.score) for p in same] == [(p.obj_id, p.score) for p in poses]
    # the pipeline finds some real objects: at least one pose within a diameter of its ground truth
    models = detector.models
    close = [float(add(torch.from_numpy(p.R), torch.from_numpy(p.t), torch.from_numpy(g.R), torch.from_numpy(g.t),
                       torch.from_numpy(models[g.obj_id].mesh.vertices)))
             < models[g.obj_id].diameter for p in poses for g in frame.instances if g.obj_id == p.obj_id]
    assert any(close)


def test_a_partial_infer_keeps_the_rest_of_the_stored_decoding(detector, tmp_path):
    """As ``detect infer.score_threshold=0.3`` does: the stored top_k 20 and max_per_class 2 stay."""
    stored = detector.meta["inference"]["decoder"]
    assert (stored["top_k"], stored["max_per_class"]) == (20, 2)  # what the shipped checkpoint was tested with
    expected = DecoderConfig.of(stored, score_threshold=0.3, cache_dir=detector.detector.decoder.config.cache_dir)
    assert detector.detector.decoder.config == expected


def test_default_intrinsics_are_the_checkpoints_scaled(detector, frames):
    """LM-O frames are 640 x 480 like the checkpoint's training camera: K=None is the same K."""
    frame = frames[0]
    assert np.allclose(np.asarray(detector.meta["K"]), frame.K, atol=0.5)
    with_k = detector(frame.rgb_path, frame.K, refine="none")
    without = detector(frame.rgb_path, refine="none")
    assert [p.obj_id for p in without] == [p.obj_id for p in with_k]


def test_evaluate_results_scores_the_api_poses(detector, frames, tmp_path):
    estimates = [PoseEstimate(f.scene_id, f.im_id, p.obj_id, p.score, p.R, p.t, 1.0)
                 for f in frames for p in detector(f.rgb_path, f.K, refine="none")]
    write_results_csv(tmp_path / "results.csv", estimates)
    metrics = ssd6d.evaluate_results(tmp_path / "results.csv", LMO_FRAMES_ROOT)
    assert 0.0 < metrics["bop"]["AR"] < 1.0
    # a wrong translation scores lower: the metric can fail
    shifted = [PoseEstimate(e.scene_id, e.im_id, e.obj_id, e.score, e.R, e.t + 0.3, 1.0) for e in estimates]
    write_results_csv(tmp_path / "shifted.csv", shifted)
    assert ssd6d.evaluate_results(tmp_path / "shifted.csv", LMO_FRAMES_ROOT)["bop"]["AR"] < metrics["bop"]["AR"]


def test_bad_inputs_are_named(detector):
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        detector(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="needs depth"):
        detector(np.zeros((48, 64, 3), np.uint8), refine="rgbd")
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        ssd6d.nope  # noqa: B018
