"""python -m ssd6d.detect with a tiny untrained checkpoint: CSV + overlays, forced / no detections, bad input,
and the Python API beside it: the same settings and input checks through either door."""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import trimesh
from hydra import compose, initialize_config_dir

import ssd6d
from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import object_model_from_mesh, read_results_csv, write_models
from ssd6d.detect import detect, image_ids, typed_keys
from ssd6d.infer import DecoderConfig
from ssd6d.model.checkpoint import save_checkpoint
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.refine import RefineConfig, RgbRefineConfig

OBJ_IDS = [2, 4]
K = [[500.0, 0.0, 160.0], [0.0, 500.0, 120.0], [0.0, 0.0, 1.0]]  # of 320 x 240 training images


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("detect")
    models = {
        2: object_model_from_mesh(2, trimesh.creation.box(extents=(0.1, 0.06, 0.04))),
        4: object_model_from_mesh(4, trimesh.creation.cylinder(radius=0.03, height=0.08)),
    }
    write_models(root / "dataset", models)
    torch.manual_seed(0)
    config = {
        "backbone": "mobilenetv3_small_100",
        "num_classes": 2,
        "num_views": 25,
        "num_inplanes": 3,
        "image_size": 64,
    }
    meta = {
        "obj_ids": OBJ_IDS,
        "view_level": 1,
        "hemisphere": True,
        "inplane_min_deg": -10.0,
        "inplane_max_deg": 10.0,
        "inplane_step_deg": 10.0,
        "image_size": 64,
        "K": K,
        "width": 320,
        "height": 240,
        "dataset_root": str(root / "dataset"),
    }
    checkpoint = save_checkpoint(root / "tiny.pt", build_ssd6d(**config), config, meta)
    images = root / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    for name in ("000003.png", "frame.jpg"):
        cv2.imwrite(str(images / name), rng.integers(0, 255, (240, 320, 3), dtype=np.uint8))
    return root, checkpoint, images


def run(setup, tmp_path, *overrides):
    root, checkpoint, images = setup
    overrides = [f"checkpoint={checkpoint}", f"input={images}", f"out_dir={tmp_path}",
                 f"infer.cache_dir={root / 'cache'}", *overrides]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("detect", overrides=overrides)
    return detect(cfg, typed_keys(overrides))  # as the command line does


def test_forced_detections_write_csv_and_overlays(setup, tmp_path):
    csv = run(setup, tmp_path, "infer.score_threshold=0.0", "infer.top_k=3")
    estimates = read_results_csv(csv)
    assert len(estimates) == 6
    assert sorted({e.im_id for e in estimates}) == [1, 3]  # numeric name, else the folder index
    assert all(e.obj_id in OBJ_IDS and e.t[2] > 0 and e.time > 0 for e in estimates)
    for name in ("000003", "frame"):
        overlay = cv2.imread(str(tmp_path / "overlays" / f"{name}.png"))
        assert overlay.shape == (240, 320, 3)
    original = cv2.imread(str(setup[2] / "000003.png"))
    assert (overlay != original).any()


def test_no_detections_gives_an_empty_csv_and_a_labelled_overlay(setup, tmp_path):
    csv = run(setup, tmp_path, "infer.score_threshold=1.0", "render_outlines=false")
    assert read_results_csv(csv) == []
    overlay = cv2.imread(str(tmp_path / "overlays" / "000003.png"))
    original = cv2.imread(str(setup[2] / "000003.png"))
    changed = (overlay != original).any(axis=2)
    assert changed.any() and changed[:40].mean() > 10 * max(changed[40:].mean(), 1e-9)  # only the top text


def test_intrinsics_file_must_match_the_image_size(setup, tmp_path):
    camera = tmp_path / "camera.json"
    camera.write_text(
        json.dumps({"fx": 500.0, "fy": 500.0, "cx": 320.0, "cy": 240.0, "width": 640, "height": 480})
    )
    with pytest.raises(ValueError, match="640 x 480 images, but the image is 320 x 240"):
        run(setup, tmp_path, f"intrinsics={camera}", "overlays=false", "on_error=stop")
    camera.write_text(json.dumps({"fx": 500.0}))
    with pytest.raises(ValueError, match="camera.json"):
        run(setup, tmp_path, f"intrinsics={camera}", "overlays=false")


def test_unreadable_image_is_named(setup, tmp_path):
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not a png")
    with pytest.raises(ValueError, match="broken.png: not a readable image"):
        run(setup, tmp_path / "out", f"input={broken}", "on_error=stop")
    with pytest.raises(RuntimeError, match="every image of .*broken.png failed"):
        run(setup, tmp_path / "out", f"input={broken}")
    with pytest.raises(FileNotFoundError, match="neither an image file nor a folder"):
        run(setup, tmp_path / "out", f"input={tmp_path / 'missing.png'}")


def test_rgb_refinement_verifies_every_pool_and_keeps_a_finite_pose(setup, tmp_path):
    plain = read_results_csv(run(setup, tmp_path / "plain", "infer.score_threshold=0.0", "infer.top_k=2",
                                 "overlays=false"))
    refined = read_results_csv(run(setup, tmp_path / "rgb", "infer.score_threshold=0.0", "infer.top_k=2",
                                   "overlays=false", "refine=rgb"))
    assert [(e.im_id, e.obj_id, e.score) for e in refined] == [(e.im_id, e.obj_id, e.score) for e in plain]
    assert all(np.isfinite(e.R).all() and np.isfinite(e.t).all() and e.t[2] > 0 for e in refined)
    # Verification picks by contour agreement, not by the network's pool score: some choice changes.
    assert any(not np.allclose(a.R, b.R) or not np.allclose(a.t, b.t) for a, b in zip(plain, refined))


def test_rgbd_refinement_needs_and_reads_depth(setup, tmp_path):
    with pytest.raises(ValueError, match="refine=rgbd needs depth"):
        run(setup, tmp_path, "refine=rgbd")
    depth_dir = tmp_path / "depth"
    depth_dir.mkdir()
    for name in ("000003", "frame"):
        cv2.imwrite(str(depth_dir / f"{name}.png"), np.full((240, 320), 800, np.uint16))  # a wall at 0.8 m
    refined = read_results_csv(run(setup, tmp_path / "out", "infer.score_threshold=0.0", "infer.top_k=1",
                                   "overlays=false", "refine=rgbd", f"depth={depth_dir}"))
    assert len(refined) == 2 and all(np.isfinite(e.t).all() for e in refined)
    cv2.imwrite(str(depth_dir / "frame.png"), np.zeros((10, 10), np.uint16))
    with pytest.raises(ValueError, match="frame.png: depth is 10 x 10, the image 320 x 240"):
        run(setup, tmp_path / "bad", "refine=rgbd", f"depth={depth_dir}", "overlays=false", "on_error=stop")


@pytest.fixture
def folder_with_a_corrupt_image(setup, tmp_path):
    """The two good images of ``setup`` around a corrupt one (sorted: 000003.png, 000005.png, frame.jpg)."""
    _, _, images = setup
    folder = tmp_path / "images"
    folder.mkdir()
    for name in ("000003.png", "frame.jpg"):
        (folder / name).write_bytes((images / name).read_bytes())
    (folder / "000005.png").write_bytes(b"\x89PNG truncated")
    return folder


def test_a_corrupt_image_is_skipped_and_the_others_keep_their_results(setup, folder_with_a_corrupt_image,
                                                                      tmp_path, capsys):
    csv = run(setup, tmp_path / "out", f"input={folder_with_a_corrupt_image}", "infer.score_threshold=0.0",
              "infer.top_k=2", "overlays=false")
    assert sorted({e.im_id for e in read_results_csv(csv)}) == [2, 3]  # frame.jpg is image 2 by its index
    printed = capsys.readouterr().out
    assert "000005.png: skipped (ValueError: " in printed
    assert "1 of 3 image(s) skipped (on_error=skip): 000005.png" in printed


def test_on_error_stop_ends_the_run_but_writes_the_results_of_the_images_done(setup, folder_with_a_corrupt_image,
                                                                              tmp_path):
    with pytest.raises(ValueError, match="000005.png: not a readable image"):
        run(setup, tmp_path / "out", f"input={folder_with_a_corrupt_image}", "infer.score_threshold=0.0",
            "infer.top_k=2", "overlays=false", "on_error=stop")
    assert {e.im_id for e in read_results_csv(tmp_path / "out" / "results.csv")} == {3}
    with pytest.raises(ValueError, match="on_error must be one of"):
        run(setup, tmp_path / "out", "on_error=ignore")


def test_intrinsics_scaled_by_other_factors_in_x_and_y_are_warned_about(setup, tmp_path):
    square, wide = tmp_path / "square", tmp_path / "wide"
    for folder, size in ((square, (320, 320)), (wide, (640, 480))):
        folder.mkdir()
        cv2.imwrite(str(folder / "1.png"), np.zeros((size[1], size[0], 3), np.uint8))
    with pytest.warns(UserWarning, match=r"320 x 240 images; scaled to 320 x 320 by 1 in x and 1.33 in y"):
        run(setup, tmp_path / "out", f"input={square}", "overlays=false")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same aspect (x 2 in both): no warning
        run(setup, tmp_path / "out", f"input={wide}", "overlays=false")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_a_missing_gpu_is_named_as_such(setup, tmp_path):
    with pytest.raises(ValueError, match="device='cuda' but no CUDA GPU is available"):
        run(setup, tmp_path, "device=cuda")


def test_a_run_folder_given_as_checkpoint_is_named_a_folder(setup, tmp_path):
    _, checkpoint, _ = setup
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "best.pt").write_bytes(checkpoint.read_bytes())
    with pytest.raises(IsADirectoryError, match=r"run is a folder, not a checkpoint file; it holds .*best.pt"):
        run(setup, tmp_path / "out", f"checkpoint={run_dir}")


# Every door gives the same answer (issue 29): the API and the CLI share the settings rule and the input checks.

STORED = {  # what a trained checkpoint stores of its test stage: these differ from the library defaults
    "decoder": {"score_threshold": 0.0, "top_k": 3, "max_per_class": 1, "top_views": 3, "top_inplanes": 3},
    "refine": {"mode": "none", "rescore": True, "depth_search": 0.05, "templates": {"view_level": 1, "size": 64},
               "rgb": {"n_rounds": 2, "n_iters": 2}},
}


@pytest.fixture(scope="module")
def tested(setup):
    """``setup``'s checkpoint with stored test settings (``STORED``, caches in its folder)."""
    root, checkpoint, _ = setup
    stored = {"decoder": dict(STORED["decoder"], cache_dir=str(root / "cache")),
              "refine": dict(STORED["refine"], cache_dir=str(root / "cache"))}
    path = root / "tested.pt"
    torch.save(dict(torch.load(checkpoint, weights_only=False), extra={"inference": stored}), path)
    return path


def test_the_api_and_the_cli_give_the_same_poses_for_the_same_partial_settings(setup, tested, tmp_path):
    """``infer={"score_threshold": 0.05}`` keeps the stored top_k 3 and max_per_class 1 (one box per class:
    2), and ``refine="rgb"`` is the stored refinement in mode rgb (rescored), through either door."""
    _, _, images = setup
    detector = ssd6d.load_detector(tested, infer={"score_threshold": 0.05}, threads=1)
    config = detector.detector.decoder.config
    assert (config.score_threshold, config.top_k, config.max_per_class, config.top_views) == (0.05, 3, 1, 3)
    poses = detector(images / "000003.png", refine="rgb")
    cli = [e for e in read_results_csv(run(setup, tmp_path, f"checkpoint={tested}", "infer.score_threshold=0.05",
                                           "refine=rgb", "threads=1", "overlays=false")) if e.im_id == 3]
    assert len(poses) == len(cli) == 2
    assert [p.obj_id for p in poses] == [e.obj_id for e in cli]
    np.testing.assert_allclose([p.score for p in poses], [e.score for e in cli], rtol=1e-5)
    np.testing.assert_allclose(np.stack([p.t for p in poses]), np.stack([e.t for e in cli]), atol=1e-5)
    np.testing.assert_allclose(np.stack([p.R for p in poses]), np.stack([e.R for e in cli]), atol=1e-5)
    # rescored, as stored: the scores are the network's times the verification's, below the unrefined ones
    plain = detector(images / "000003.png", refine="none")
    assert all(p.score < q.score for p, q in zip(sorted(poses, key=lambda p: p.obj_id),
                                                 sorted(plain, key=lambda p: p.obj_id)))
    assert detector.refine.mode == "none" and detector.refine.rescore  # the stored default of each call


def test_a_mode_or_a_partial_mapping_starts_from_the_stored_refinement(setup, tested):
    detector = ssd6d.load_detector(tested, refine={"rgb": {"n_rounds": 5}})
    assert (detector.refine.mode, detector.refine.rescore, detector.refine.rgb) == (
        "none", True, RgbRefineConfig(n_rounds=5, n_iters=2))
    assert ssd6d.load_detector(tested, refine="rgbd").refine.templates.view_level == 1
    untested = ssd6d.load_detector(setup[1], infer={"top_k": 2})  # nothing stored: the library defaults
    assert untested.detector.decoder.config == DecoderConfig(top_k=2) and untested.refine == RefineConfig("none")


def test_images_with_other_names_get_numbers_no_numeric_name_holds(setup, tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()
    for name in ("000001.png", "b.png"):
        (folder / name).write_bytes((setup[2] / "000003.png").read_bytes())
    csv = run(setup, tmp_path / "out", f"input={folder}", "infer.score_threshold=0.0", "infer.top_k=1",
              "overlays=false")
    assert sorted(e.im_id for e in read_results_csv(csv)) == [1, 2]
    assert (tmp_path / "out" / "image_ids.csv").read_text() == "im_id,file\n1,000001.png\n2,b.png\n"
    names = [Path(n) for n in ("000001.png", "000002.png", "a.png", "b.png", "c.png", "000007.png")]
    assert image_ids(sorted(names)) == [1, 2, 7, 3, 4, 5]  # a, b, c: their places 3, 4, 5, past 1, 2, 7
    assert image_ids([Path("x.png"), Path("y.png")]) == [0, 1]
    with pytest.raises(ValueError, match="0001.png and 1.png are both image 1; rename one"):
        image_ids([Path("0001.png"), Path("1.png")])


def test_a_camera_json_value_that_is_not_a_number_names_the_file_and_the_key(setup, tmp_path):
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps({"fx": "500", "fy": 500.0, "cx": 160.0, "cy": 120.0, "width": 320, "height": 240}))
    with pytest.raises(ValueError, match=r"camera.json: fx must be a number \(pixels\), got '500'"):
        run(setup, tmp_path, f"intrinsics={camera}", "overlays=false")


def test_an_image_too_small_is_refused_through_both_doors(setup, tmp_path):
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.zeros((1, 1, 3), np.uint8))
    with pytest.raises(ValueError, match=r"tiny.png: the image is 1 x 1 pixels; at least 16 x 16 is needed"):
        run(setup, tmp_path / "out", f"input={tiny}", "on_error=stop")
    detector = ssd6d.load_detector(setup[1])
    for image in (np.zeros((1, 1, 3), np.uint8), np.zeros((0, 0, 3), np.uint8)):
        with pytest.raises(ValueError, match="at least 16 x 16 is needed"):
            detector(image)


def test_the_api_checks_depth_and_k_as_the_cli_does(setup):
    detector = ssd6d.load_detector(setup[1])
    image = np.zeros((240, 320, 3), np.uint8)
    for depth, message in ((np.full((120, 160), 0.8), "depth is 160 x 120, the image 320 x 240"),
                           (np.full((320, 240), 0.8), "depth is 240 x 320, the image 320 x 240"),
                           (np.full((240, 320), 800.0), "median depth is 800, more than 20 m: millimetres")):
        with pytest.raises(ValueError, match=message):
            detector(image, refine="rgbd", depth=depth)
    with pytest.raises(ValueError, match="fx = 500, fy = -500 must be positive"):
        detector(image, K=np.diag([500.0, -500.0, 1.0]))
    with pytest.raises(ValueError, match="K must be a .3, 3. matrix of numbers"):
        detector(image, K=[["500", "a", "b"], [0, 500, 120], [0, 0, 1]])


def test_threads_are_set_through_both_doors(setup, tmp_path, capsys):
    run(setup, tmp_path, "threads=2", "overlays=false")
    assert torch.get_num_threads() == 2 and "; 2 CPU thread(s)" in capsys.readouterr().out
    assert ssd6d.load_detector(setup[1], threads=1).threads == torch.get_num_threads() == 1
    with pytest.raises(ValueError, match="threads must be a positive integer or null"):
        run(setup, tmp_path, "threads=0")


def test_an_output_folder_that_cannot_be_written_is_refused_before_any_work(setup, tmp_path, monkeypatch):
    locked = tmp_path / "locked"
    locked.mkdir()
    access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != locked and access(path, mode))
    with pytest.raises(ValueError, match=r"out_dir=.*locked: the output folder is not writable"):
        run(setup, locked)
    assert not any(locked.iterdir())


@pytest.mark.slow  # a subprocess imports the whole package; the in-process tests above check the error
def test_the_command_line_names_an_output_folder_it_cannot_make_without_a_traceback(setup, tmp_path):
    (tmp_path / "a_file").write_text("")
    _, checkpoint, images = setup
    result = subprocess.run([sys.executable, "-m", "ssd6d.detect", f"checkpoint={checkpoint}", f"input={images}",
                             f"out_dir={tmp_path / 'a_file' / 'run'}"], capture_output=True, text=True, timeout=300,
                            check=False)
    assert result.returncode == 1
    assert "a_file/run: cannot create the output folder (Not a directory)" in result.stderr
    assert "Traceback" not in result.stderr and "handler" not in result.stderr


def test_detect_reads_the_checkpoint_file_once(setup, tmp_path, monkeypatch):
    """One read gives the network, the objects and the stored settings (issue 28: it used to read it twice)."""
    import ssd6d.pipeline

    reads, read = [], ssd6d.pipeline.read_checkpoint
    monkeypatch.setattr(ssd6d.pipeline, "read_checkpoint", lambda *a, **k: reads.append(a[0]) or read(*a, **k))
    run(setup, tmp_path, "infer.score_threshold=1.0", "render_outlines=false")
    assert reads == [setup[1]]


def test_a_bop_scene_folder_gives_its_scene_id_and_a_given_one_wins(setup, tmp_path):
    """``<split>/000002/rgb`` is scene 2 (so evaluate finds the images); any other folder scene 0."""
    import shutil

    root, checkpoint, images = setup
    scene = tmp_path / "test" / "000002" / "rgb"
    shutil.copytree(images, scene)
    for overrides, expected in (([], 2), (["scene_id=5"], 5)):
        out = tmp_path / f"out{expected}"
        csv = run((root, checkpoint, scene), out, "infer.score_threshold=0.0", "infer.top_k=1",
                  "render_outlines=false", *overrides)
        assert {e.scene_id for e in read_results_csv(csv)} == {expected}
    plain = run(setup, tmp_path / "plain", "infer.score_threshold=0.0", "infer.top_k=1", "render_outlines=false")
    assert {e.scene_id for e in read_results_csv(plain)} == {0}
