"""Settings written twice, in a dataclass (or a constructor's defaults) and in a conf/ YAML group, stay equal.

Each case names a YAML section and the Python class whose defaults it repeats. Every key of the section that
names a setting of the class must carry the class's default; ``complete`` cases must list every setting too.
Values that are interpolations (``${views}``) are left to Hydra; tuples compare as YAML lists.
(DecoderConfig, ViewConfig and RefineConfig have their own tests: tests/infer/test_config.py,
tests/refine/test_templates.py.)
"""

from __future__ import annotations

import dataclasses
import inspect
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from ssd6d.configs import CONF_DIR
from ssd6d.data.augment import PhotometricAugment
from ssd6d.data.compose import CompositionConfig
from ssd6d.data.synthetic_scenes import SceneConfig
from ssd6d.io import CACHE_DIR, cache_file
from ssd6d.render.view_bank import ViewBankConfig
from ssd6d.training.loop import TrainSettings


def plain(value):
    """Defaults as YAML holds them: tuples as lists, dataclasses as mappings."""
    if dataclasses.is_dataclass(value):
        return plain(dataclasses.asdict(value))
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [plain(v) for v in value]
    return value


def python_defaults(owner) -> dict:
    """``{name: default}`` of a dataclass's fields, or of a class's constructor arguments, that have one."""
    if dataclasses.is_dataclass(owner):
        return {f.name: plain(f.default) for f in dataclasses.fields(owner) if f.default is not dataclasses.MISSING}
    parameters = inspect.signature(owner.__init__).parameters.values()
    return {p.name: plain(p.default) for p in parameters if p.default is not inspect.Parameter.empty}


def yaml_section(path: str, section: str | None) -> dict:
    config = OmegaConf.to_container(OmegaConf.load(Path(CONF_DIR) / path), resolve=False)
    for key in section.split(".") if section else ():
        config = config[key]
    return {k: v for k, v in config.items() if k != "_target_"}


def is_interpolation(value) -> bool:
    return isinstance(value, str) and value.startswith("${")


CASES = [
    # (conf file, section, class, complete: the section lists every setting the class has)
    ("train.yaml", "train", TrainSettings, True),
    ("augment/photometric.yaml", None, PhotometricAugment, True),
    ("synth.yaml", "scene", SceneConfig, True),
    ("data/online.yaml", "scene", SceneConfig, False),
    ("data/composed.yaml", "compose", CompositionConfig, False),
    ("data/composed.yaml", "compose", ViewBankConfig, False),
]


@pytest.mark.parametrize(("path", "section", "owner", "complete"), CASES,
                         ids=[f"{path}:{section or ''}~{owner.__name__}" for path, section, owner, _ in CASES])
def test_yaml_defaults_equal_the_python_defaults(path, section, owner, complete):
    yaml, python = yaml_section(path, section), python_defaults(owner)
    shared = sorted(yaml.keys() & python.keys())
    assert shared, f"{path} {section}: no setting of {owner.__name__}"
    differ = {k: (yaml[k], python[k]) for k in shared if not is_interpolation(yaml[k]) and yaml[k] != python[k]}
    assert not differ, f"{path} {section} vs {owner.__name__} defaults (yaml, python): {differ}"
    if complete:
        assert sorted(python.keys() - yaml.keys()) == [], f"{path} {section} lacks settings of {owner.__name__}"
        assert sorted(yaml.keys() - python.keys()) == [], f"{path} {section} has keys {owner.__name__} lacks"


def test_one_cache_folder():
    """conf/paths/ holds the CLIs' cache folder, equal to the API's (ssd6d.io.CACHE_DIR); every group that caches
    names it, so paths.cache_dir=... moves every cache."""
    assert OmegaConf.load(Path(CONF_DIR) / "paths/default.yaml").cache_dir == CACHE_DIR
    for path, section in (("infer/default.yaml", None), ("refine/base.yaml", None), ("data/composed.yaml", "compose")):
        assert yaml_section(path, section)["cache_dir"] == "${paths.cache_dir}", path
    assert cache_file(None, "x.pt") is None
    assert cache_file("~/c", "x.pt") == Path("~/c/x.pt").expanduser()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        moved = compose("train", overrides=["paths.cache_dir=/scratch/c"])
        defaults = compose("detect", overrides=["checkpoint=x", "input=y"])
    assert moved.data.compose.cache_dir == moved.infer.cache_dir == moved.refine.cache_dir == "/scratch/c"
    assert defaults.infer.cache_dir == defaults.refine.cache_dir == CACHE_DIR
