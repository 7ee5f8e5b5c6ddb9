"""python -m ssd6d.detect with self-contained checkpoints: no dataset needed, ``checkpoint=<shipped name>``,
fp16 exports that detect like the original, and old checkpoints that still read their dataset (real LM-O
frames and meshes from SSD6D_LMO_DIR, tiny untrained networks)."""

import shutil

import cv2
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from torchvision.ops import box_iou

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import load_models, read_results_csv
from ssd6d.detect import detect, intrinsics_for, typed_keys, typed_settings
from ssd6d.model import checkpoint as ckpt
from ssd6d.model.checkpoint import read_checkpoint, save_checkpoint
from ssd6d.model.export import export_checkpoint
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.pipeline import build_detector, detect_image, starting_decoder, starting_refine

OBJ_IDS = [1, 5, 8]  # ape, can, driller
LMO_K = [[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]]  # 640 x 480
CONFIG = {"backbone": "mobilenetv3_small_100", "num_classes": 3, "num_views": 25, "num_inplanes": 3, "image_size": 64}
FRAMES = ("000003.png", "000008.png")


@pytest.fixture(scope="module")
def setup(lmo_dir, tmp_path_factory):
    """A checkpoint trained on a copy of the LM-O models, written with its objects; an old-format copy of it
    (no objects, version 1); two real frames. The dataset copy is deleted before any test runs."""
    folder = tmp_path_factory.mktemp("shipped")
    dataset = folder / "dataset"
    shutil.copytree(lmo_dir / "models", dataset / "models")
    torch.manual_seed(0)
    net = build_ssd6d(**CONFIG)
    with torch.no_grad():
        net.train()(torch.rand(2, 3, 64, 64))  # non-default BatchNorm statistics
    meta = {"obj_ids": OBJ_IDS, "view_level": 1, "hemisphere": True, "inplane_min_deg": -10.0, "inplane_max_deg": 10.0,
                "inplane_step_deg": 10.0, "image_size": 64, "K": LMO_K, "width": 640, "height": 480,
                "dataset_root": str(dataset)}
    checkpoint = save_checkpoint(folder / "best.pt", net.eval(), CONFIG, meta,
                                 objects=load_models(dataset, obj_ids=OBJ_IDS))
    old = read_checkpoint(checkpoint)
    del old["objects"]
    torch.save(dict(old, version=1), folder / "old.pt")
    shutil.rmtree(dataset)
    images = folder / "images"
    images.mkdir()
    for name in FRAMES:
        shutil.copy(lmo_dir / "test" / "000002" / "rgb" / name, images / name)
    return folder, checkpoint, images


def run(setup, out, checkpoint, *overrides):
    folder, _, images = setup
    overrides = [f"checkpoint={checkpoint}", f"input={images}", f"out_dir={out}",
                 f"infer.cache_dir={folder / 'cache'}", *overrides]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("detect", overrides=overrides)
    return detect(cfg, typed_keys(overrides))  # as the command line does


@pytest.fixture
def shipped(setup, tmp_path, monkeypatch):
    """The checkpoint exported with fp16 as the package's ``lmo`` checkpoint."""
    assets = tmp_path / "assets"
    export_checkpoint(setup[1], assets / "lmo.pt", fp16=True)
    monkeypatch.setattr(ckpt, "SHIPPED_CHECKPOINT_DIR", assets)
    return assets / "lmo.pt"


def test_detect_needs_no_dataset_when_the_checkpoint_carries_the_objects(setup, tmp_path):
    folder, checkpoint, _ = setup
    assert not (folder / "dataset").exists()
    csv = run(setup, tmp_path, checkpoint, "infer.score_threshold=0.0", "infer.top_k=3")
    estimates = read_results_csv(csv)
    assert len(estimates) == 6 and sorted({e.im_id for e in estimates}) == [3, 8]
    assert all(e.obj_id in OBJ_IDS and np.isfinite(e.t).all() and e.t[2] > 0 for e in estimates)
    for name in FRAMES:  # outlines rendered from the checkpoint's meshes
        assert cv2.imread(str(tmp_path / "overlays" / name)).shape == (480, 640, 3)


def test_the_shipped_name_runs_the_fp16_export_with_the_same_detections(setup, shipped, tmp_path):
    _, checkpoint, images = setup
    options = ["infer.score_threshold=0.0", "infer.top_k=4", "overlays=false"]
    full = read_results_csv(run(setup, tmp_path / "fp32", checkpoint, *options))
    half = read_results_csv(run(setup, tmp_path / "lmo", "lmo", *options))
    assert len(half) == len(full) == 8
    assert [(e.im_id, e.obj_id) for e in half] == [(e.im_id, e.obj_id) for e in full]
    for a, b in zip(full, half):
        assert b.score == pytest.approx(a.score, abs=2e-3)
        np.testing.assert_allclose(b.t, a.t, rtol=0.02)
    # boxes: every one of the fp32 top 5 is among the fp16 top 10, same class, within half a pixel
    infer = {"score_threshold": 0.0, "top_k": 10, "cache_dir": str(setup[0] / "cache")}
    rgb = cv2.cvtColor(cv2.imread(str(images / FRAMES[0])), cv2.COLOR_BGR2RGB)
    (d32, meta, _), (d16, meta16, _) = build_detector(checkpoint, infer), build_detector("lmo", infer)
    assert meta16["names"] == {1: "ape", 5: "can", 8: "driller"} and meta16["K"] == meta["K"] == LMO_K
    a, b = detect_image(d32, rgb, np.array(LMO_K)), detect_image(d16, rgb, np.array(LMO_K))
    overlap = box_iou(a.boxes[:5], b.boxes)
    match = overlap.argmax(1)
    assert (overlap.max(1).values > 0.98).all()
    assert torch.equal(a.obj_ids[:5], b.obj_ids[match])
    assert (a.boxes[:5] - b.boxes[match]).abs().max() < 0.5


def test_an_unknown_name_lists_the_shipped_ones(setup, shipped, tmp_path):
    with pytest.raises(ValueError, match="'ycbv' is neither a file nor .* available names: lmo"):
        run(setup, tmp_path, "ycbv")
    with pytest.raises(FileNotFoundError, match="missing.pt does not exist .* names: lmo"):
        run(setup, tmp_path, tmp_path / "missing.pt")


def test_the_training_intrinsics_are_scaled_to_each_image(setup, shipped, tmp_path):
    folder, _, images = setup
    small = tmp_path / "small"
    small.mkdir()
    picture = cv2.imread(str(images / FRAMES[0]))
    cv2.imwrite(str(small / FRAMES[0]), cv2.resize(picture, (320, 240), interpolation=cv2.INTER_AREA))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("detect", overrides=["checkpoint=lmo", f"input={small}", f"out_dir={tmp_path / 'out'}",
                                           f"infer.cache_dir={folder / 'cache'}", "infer.score_threshold=0.0",
                                           "infer.top_k=2", "render_outlines=false"])
    estimates = read_results_csv(detect(cfg))
    assert len(estimates) == 2 and all(e.t[2] > 0 for e in estimates)
    K = intrinsics_for((320, 240), np.array(LMO_K), (640, 480), "of the checkpoint", scale=True)
    np.testing.assert_allclose(K, [[286.2057, 0, 162.63055], [0, 286.785215, 121.024495], [0, 0, 1]])


def test_an_old_checkpoint_reads_its_models_from_a_dataset(setup, lmo_dir, tmp_path):
    old = setup[0] / "old.pt"
    with pytest.raises(FileNotFoundError, match="old.pt carries no object models .* give dataset_root"):
        run(setup, tmp_path, old)
    estimates = read_results_csv(run(setup, tmp_path, old, f"dataset_root={lmo_dir}",
                                     "infer.score_threshold=0.0", "infer.top_k=1", "overlays=false"))
    assert len(estimates) == 2 and all(e.obj_id in OBJ_IDS for e in estimates)


def test_a_checkpoint_trained_on_tiles_detects_on_tiles(setup, tmp_path):
    """meta ``tiles`` (``data.tiles`` of its training) makes detection cut each image into that grid."""
    folder, checkpoint, images = setup
    payload = read_checkpoint(checkpoint)
    tiled = tmp_path / "tiled.pt"
    torch.save(dict(payload, meta=dict(payload["meta"], tiles=3)), tiled)
    infer = {"score_threshold": 0.0, "top_k": 4, "cache_dir": str(folder / "cache")}
    (whole, _, _), (tiles, meta, _) = build_detector(checkpoint, infer), build_detector(tiled, infer)
    assert (whole.tiles, tiles.tiles, meta["tiles"]) == (1, 3, 3)
    rgb = cv2.cvtColor(cv2.imread(str(images / FRAMES[0])), cv2.COLOR_BGR2RGB)
    a, b = detect_image(whole, rgb, np.array(LMO_K)), detect_image(tiles, rgb, np.array(LMO_K))
    assert len(a) == len(b) == 4 and not torch.allclose(a.boxes, b.boxes)
    assert (b.boxes[:, 2] - b.boxes[:, 0]).max() < (a.boxes[:, 2] - a.boxes[:, 0]).max()  # tile-sized boxes
    estimates = read_results_csv(run(setup, tmp_path / "out", tiled, "infer.score_threshold=0.0", "infer.top_k=2",
                                     "overlays=false"))
    assert len(estimates) == 4 and all(e.t[2] > 0 for e in estimates)


def test_typed_keys_name_what_the_command_line_set():
    assert typed_keys(["checkpoint=lmo", "refine=rgb", "infer.top_k=5", "+extra.key=1",
                       "refine.rgb.prior_sigma=[0.3,0.3]"]) == {
        "checkpoint", "refine", "infer.top_k", "extra.key", "refine.rgb.prior_sigma"}


def test_stored_settings_fill_what_was_not_typed():
    def typed(*overrides):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose("detect", overrides=["checkpoint=x", "input=y", *overrides])
        keys = typed_keys(overrides)
        return typed_settings(cfg.infer, "infer", keys), typed_settings(cfg.refine, "refine", keys)

    stored = {"decoder": {"score_threshold": 0.1, "top_k": 20},  # an older checkpoint: no max_per_class stored
              "refine": {"mode": "rgb", "rescore": True, "rgb": {"n_rounds": 8, "prior_sigma": [0.3] * 6}}}
    infer, refine = typed("refine=none", "infer.top_k=5")
    assert (infer, refine) == ({"top_k": 5}, {"mode": "none"})
    decoder = starting_decoder(stored, infer)
    assert (decoder.score_threshold, decoder.top_k, decoder.max_per_class) == (0.1, 5, None)
    refinement = starting_refine(stored, refine)
    assert (refinement.mode, refinement.rescore, refinement.rgb.prior_sigma) == ("none", True, (0.3,) * 6)
    assert starting_refine(stored, typed("infer.top_k=5")[1]).mode == "rgb"
    refinement = starting_refine(stored, typed("refine.rgb.n_rounds=2")[1])
    assert (refinement.mode, refinement.rgb.n_rounds, refinement.rgb.n_iters) == ("rgb", 2, 4)
    assert refinement.rgb.prior_sigma == (0.3,) * 6
    assert typed("paths.cache_dir=/scratch") == ({"cache_dir": "/scratch"}, {"cache_dir": "/scratch"})


def test_a_checkpoint_detects_with_its_stored_settings_unless_told_otherwise(setup, tmp_path):
    """The stored decoding (score 0, top 3) replaces the group defaults (0.5, top 100, which find nothing in
    these frames with an untrained net); a typed key or checkpoint_settings=false wins over it."""
    _, checkpoint, _ = setup
    payload = read_checkpoint(checkpoint)
    stored = {"decoder": {"score_threshold": 0.0, "top_k": 3}, "refine": {"mode": "none", "rescore": True}}
    tested = tmp_path / "tested.pt"
    torch.save(dict(payload, extra={"inference": stored}), tested)
    count = {}
    for name, options in {"stored": [], "typed": ["infer.top_k=1"], "groups": ["checkpoint_settings=false"],
                          "groups_typed": ["checkpoint_settings=false", "infer.score_threshold=0.0"]}.items():
        count[name] = len(read_results_csv(run(setup, tmp_path / name, tested, "overlays=false", *options)))
    assert (count["stored"], count["typed"], count["groups"]) == (6, 2, 0)
    assert count["groups_typed"] > 6  # the group's top 100
