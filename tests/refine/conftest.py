"""Fixtures for the refine tests (scenes are described in refine_scenes)."""

import pytest

from refine.refine_scenes import OBJ_IDS, SceneMaker
from ssd6d.data.bop import load_models
from ssd6d.refine import TemplateConfig, Templates


@pytest.fixture(scope="session")
def eval_models(lmo_dir):
    return load_models(lmo_dir, "models_eval", obj_ids=OBJ_IDS)


@pytest.fixture(scope="session")
def refine_templates(eval_models):
    """The refiners' view templates of the decimated meshes, from the user cache (content-addressed: ~10 s per
    object the first time)."""
    return Templates.build({k: m.mesh for k, m in eval_models.items()}, TemplateConfig())


@pytest.fixture(scope="session")
def make_scene(lmo_dir):
    maker = SceneMaker(lmo_dir)
    yield maker
    maker.close()
