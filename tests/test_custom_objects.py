"""Your own objects end to end: mesh files the test makes -> ``objects add`` -> ``train +exp=custom objects=...
camera=...`` (a few steps of the small backbone) -> ``detect`` on a photo rendered of them. And what
``+exp=custom`` composes to: the CPU recipe of ``+exp=lmo_cpu`` on the folder and camera given."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from hydra import compose, initialize_config_dir
from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import OmegaConf
from test_objects_cli import coloured, textured_box
from training.toy_bop import TINY_OVERRIDES

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import read_results_csv
from ssd6d.data.camera import scale_intrinsics
from ssd6d.detect import detect, typed_keys
from ssd6d.io import write_camera_json, write_png
from ssd6d.objects import main as objects_main
from ssd6d.pipeline import LoadedCheckpoint
from ssd6d.train import object_names, train

CAMERA_K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])  # a 320 x 240 camera
# the tiny training of the toy tests, on the small backbone without its ImageNet weights, one tile
TINY_CUSTOM = [*TINY_OVERRIDES, "model=small", "model.pretrained=false", "data.tiles=1", "train.val_every=4"]


def compose_train(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides)


@pytest.fixture(scope="module")
def objects(tmp_path_factory):
    """A folder ``objects add`` made of a textured box (OBJ, metres) and a blue can (PLY, millimetres), and
    a camera.json of a 320 x 240 camera beside it."""
    base = tmp_path_factory.mktemp("custom")
    can = coloured(trimesh.creation.cylinder(radius=30, height=90, sections=24), (40, 40, 200))
    can.export(base / "can.ply")
    objects_main(["add", str(textured_box(base / "crate.obj")), str(base / "can.ply"), "--out", str(base / "objects")])
    write_camera_json(base / "camera.json", CAMERA_K, 320, 240)
    return base


def test_custom_is_the_cpu_recipe_on_the_folder_and_camera_given(objects, monkeypatch):
    monkeypatch.chdir(objects)  # camera= is a path from where you type
    cfg = compose_train(["+exp=custom", "objects=objects", "camera=camera.json"])
    recipe = compose_train(["+exp=lmo_cpu", "data.root=/lmo"])
    for key in ("model", "views", "train", "infer", "refine", "optim", "augment"):
        assert cfg[key] == recipe[key], key
    assert OmegaConf.masked_copy(cfg.data, ["scene", "compose", "width", "height", "tiles"]) == \
        OmegaConf.masked_copy(recipe.data, ["scene", "compose", "width", "height", "tiles"])
    assert cfg.data.root == "objects" and cfg.data.camera == str(objects / "camera.json")
    assert cfg.test.split is None and object_names(cfg) == {1: "crate", 2: "can"}
    fields = compose_train(["+exp=custom", "objects=objects", "camera.fx=500", "camera.fy=500", "camera.cx=320",
                            "camera.cy=240", "camera.width=640", "camera.height=480"])
    assert fields.data.camera == {"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 640, "height": 480}
    with pytest.raises(ValueError, match=r"objects is not set: the folder python -m ssd6d.objects add wrote"):
        OmegaConf.to_container(compose_train(["+exp=custom"]).data, resolve=True)
    none = compose_train(["+exp=custom", "objects=objects"])  # no camera: the folder's camera.json, named if missing
    with pytest.raises(InstantiationException, match=r"objects/camera\.json not found: .*camera=<camera\.json or photo"):
        instantiate(none.data, _convert_="all")


def test_mesh_files_to_a_detector_in_three_commands(objects, tmp_path, capsys):
    camera = objects / "camera.json"
    run = tmp_path / "run"
    run.mkdir()
    train(compose_train(["+exp=custom", f"objects={objects / 'objects'}", f"camera={camera}", *TINY_CUSTOM]), run)
    assert "no test split (dataset.test_split is null): the test stage is skipped" in capsys.readouterr().out

    checkpoint = LoadedCheckpoint.read(run / "checkpoints" / "best.pt")
    meta = checkpoint.meta
    assert meta["names"] == {1: "crate", 2: "can"}  # the mesh files' names
    np.testing.assert_allclose(meta["K"], scale_intrinsics(CAMERA_K, 64 / 320, 48 / 240))  # the camera given
    can = next(entry for entry in checkpoint.payload["objects"] if entry["obj_id"] == 2)
    assert len(can["symmetries_continuous"]) == 1 and can["vertex_colors"] is not None  # self-contained

    # a photo of the objects, rendered with the camera at its own size
    cfg = compose_train(["+exp=custom", f"objects={objects / 'objects'}", f"camera={camera}", *TINY_CUSTOM,
                         "data.scene.min_objects=2", "data.scene.distance_range=[0.4,0.6]"])
    scene = instantiate(cfg.data, width=320, height=240, _convert_="all").generator.generate(7, 0)
    assert len(scene.instances) >= 1
    write_png(tmp_path / "photos" / "photo.png", scene.rgb)

    overrides = [f"checkpoint={run / 'checkpoints' / 'best.pt'}", f"input={tmp_path / 'photos'}",
                 f"out_dir={tmp_path / 'detect'}", "infer.score_threshold=0.0", "infer.top_k=3", "refine=none",
                 "infer.cache_dir=null"]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        results = detect(compose("detect", overrides=overrides), typed_keys(overrides))
    estimates = read_results_csv(results)
    assert len(estimates) == 3 and {e.obj_id for e in estimates} <= {1, 2}
    assert all(abs(np.linalg.det(e.R) - 1) < 1e-3 and e.t[2] > 0 for e in estimates)
    assert (tmp_path / "detect" / "overlays" / "photo.png").is_file()
    assert Path(tmp_path / "detect" / "detections.json").is_file()
