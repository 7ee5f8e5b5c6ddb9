"""``+exp=tejani``: the paper's third setting (Tejani et al.'s six objects, BOP's IC-MI) composes as +exp=linemod
with IC-MI's objects and test split; no data ships, and without it training stops at once, saying what to give."""

import re

import pytest
import trimesh
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf
from training.toy_bop import write_kinect_camera

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import object_model_from_mesh, write_models
from ssd6d.train import train

TEJANI_OBJECTS = [1, 2, 3, 4, 5, 6]  # camera, coffee cup, joystick, juice carton, milk, shampoo


def compose_train(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides)


@pytest.fixture(scope="module")
def icmi_standin(tmp_path_factory):
    """An IC-MI-shaped BOP root: models/ with objects 1..6 (small boxes of different sizes) and camera.json, no
    images."""
    root = tmp_path_factory.mktemp("bop") / "icmi"
    boxes = {i: trimesh.creation.box(extents=(0.04 + 0.01 * i, 0.05, 0.03)) for i in TEJANI_OBJECTS}
    write_models(root, {i: object_model_from_mesh(i, mesh) for i, mesh in boxes.items()})
    return write_kinect_camera(root)


def test_tejani_is_the_linemod_setting_on_the_six_icmi_objects(icmi_standin):
    cfg = compose_train(["+exp=tejani", f"data.root={icmi_standin}"])
    linemod = compose_train(["+exp=linemod", f"data.root={icmi_standin}"])
    assert list(cfg.data.obj_ids) == TEJANI_OBJECTS and len(cfg.data.obj_ids) == 6
    assert cfg.model.backbone == "inception_v4" and cfg.model.image_size == 299 and cfg.model.freeze_backbone
    assert cfg.optim.optimizer._target_ == "torch.optim.Adam" and cfg.optim.optimizer.lr == 3e-4
    assert cfg.train.steps == linemod.train.steps == 100000
    # only the objects and the test split differ from +exp=linemod
    differing = {key for key in cfg if OmegaConf.select(cfg, key) != OmegaConf.select(linemod, key)}
    assert differing == {"dataset", "data", "test", "infer"}
    assert cfg.dataset.name == "icmi" and linemod.dataset.name == "lm"  # conf/dataset/
    assert {k for k in cfg.data if cfg.data[k] != linemod.data[k]} == {"obj_ids"}
    # tested after training on IC-MI's real test scenes, decoded as +exp=lmo's (the labels are ray-relative)
    assert cfg.test.root == str(icmi_standin) and cfg.test.split == "test"
    assert (cfg.infer.score_threshold, cfg.infer.top_k, cfg.infer.off_axis) == (0.3, 20, True)


def test_tejani_builds_the_papers_classes_from_an_icmi_root(icmi_standin):
    cfg = compose_train(["+exp=tejani", f"data.root={icmi_standin}", "data.compose.cache_dir=null"])
    data = instantiate(cfg.data, _convert_="all")
    assert data.obj_ids == TEJANI_OBJECTS and data.labeler.num_classes == 6
    assert (data.labeler.num_views, data.labeler.num_inplanes) == (337, 19)  # level-3 hemisphere, -45..45 every 5


def test_tejani_without_data_says_which_folder_to_give(tmp_path):
    cfg = compose_train(["+exp=tejani"])
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with pytest.raises(Exception, match=r"data\.root is not set: the folder of the BOP dataset IC-MI \(Tejani "
                                        r"et al\.\), data\.root=/path/to/bop/icmi, with models/models_info\.json"):
        train(cfg, run_dir)
    assert list(run_dir.iterdir()) == []  # stopped before anything was written


def test_tejani_with_a_missing_folder_names_it_and_what_it_should_hold(tmp_path):
    missing = tmp_path / "bop" / "icmi"
    cfg = compose_train(["+exp=tejani", f"data.root={missing}"])
    with pytest.raises(Exception, match=rf"dataset root {re.escape(str(missing))} does not exist \(expected a BOP dataset folder "
                                        r"with models/models_info\.json\)"):
        train(cfg, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_linemod_without_data_says_what_to_give(tmp_path):
    cfg = compose_train(["+exp=linemod"])
    with pytest.raises(ValueError, match=r"data\.root is not set: give the folder of the BOP dataset .*"
                                         r"data\.root=/path/to/bop/<dataset> \(with models/models_info\.json"):
        train(cfg, tmp_path)
