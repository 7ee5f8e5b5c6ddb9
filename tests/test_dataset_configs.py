"""conf/dataset/: each BOP dataset's root, objects, names, camera and test split in one place, which the
experiments pick (and the command line can: +dataset=lmo, dataset=icmi)."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import ssd6d.assets  # noqa: F401  (registers ${ssd6d_demo_root:})
from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.configs import CONF_DIR
from ssd6d.model.objects import object_name
from ssd6d.train import object_names

LMO_OBJECTS = [1, 5, 6, 8, 9, 10, 11, 12]
DATASETS = sorted(p.stem for p in (Path(CONF_DIR) / "dataset").glob("*.yaml"))


def compose_train(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides)


def test_the_five_datasets_say_the_same_things():
    assert DATASETS == ["custom", "demo", "icmi", "lm", "lmo"]  # custom: your own objects (ssd6d.objects add)
    for name in DATASETS:
        cfg = compose_train([f"+dataset={name}", "data.root=/r"])
        assert cfg.dataset.name == name and set(cfg.dataset) == {"name", "names", "test_split"}
        assert cfg.data.camera is None  # <root>/camera.json (custom: unless camera= says)
        if cfg.data.obj_ids is not None:
            assert set(cfg.data.obj_ids) <= set(cfg.dataset.names)  # every trained object has its name


@pytest.mark.parametrize("exp", ["lmo", "lmo_cpu"])
def test_lmo_experiments_take_lmo_from_the_dataset_group_and_the_root_from_the_command_line(exp):
    cfg = compose_train([f"+exp={exp}", "data.root=/path/to/bop/lmo"])
    assert cfg.dataset.name == "lmo" and list(cfg.data.obj_ids) == LMO_OBJECTS
    assert cfg.data.root == cfg.test.root == "/path/to/bop/lmo" and cfg.test.split == "test"
    # the names the checkpoint stored before the group (ssd6d.model.objects.object_name): unchanged
    assert object_names(cfg) == {i: object_name(i) for i in LMO_OBJECTS}


def test_the_demo_and_linemod_take_theirs():
    demo = compose_train(["+exp=demo"])
    assert Path(demo.data.root) == LMO_DEMO_ROOT and list(demo.data.obj_ids) == [1, 9, 11]
    assert object_names(demo) == {1: "ape", 9: "duck", 11: "glue"} and demo.test is None
    linemod = compose_train(["+exp=linemod", "data.root=/r"])
    assert linemod.dataset.name == "lm" and linemod.data.obj_ids is None and linemod.test is None
    assert object_names(compose_train(["data.root=/r"])) is None  # no dataset group: object_name's names
    assert compose_train(["+exp=lmo_cpu", "dataset=icmi", "data.root=/r"]).data.obj_ids == [1, 2, 3, 4, 5, 6]
