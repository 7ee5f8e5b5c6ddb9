"""Fixtures of the evaluation tests."""

import numpy as np
import pytest
import trimesh

from ssd6d.data.bop import object_model_from_mesh
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator


@pytest.fixture(scope="session")
def toy_dataset(tmp_path_factory):
    """A small synthetic BOP test split of two coloured primitives (ids 1, 2)."""
    meshes = [trimesh.creation.box(extents=(0.08, 0.05, 0.03)), trimesh.creation.cone(0.03, 0.08, sections=24)]
    models = {}
    for obj_id, mesh in enumerate(meshes, start=1):
        mesh.visual.vertex_colors = np.tile([60 * obj_id, 200, 90, 255], (len(mesh.vertices), 1)).astype(np.uint8)
        models[obj_id] = object_model_from_mesh(obj_id, mesh)
    config = SceneConfig(width=160, height=120, min_objects=2, max_objects=3, distance_range=(0.3, 0.5),
                         border_margin=-0.15, min_visib_fract=0.5)
    root = tmp_path_factory.mktemp("toy")
    write_synthetic_dataset(root, SceneGenerator(models, config), num_images=6, seed=3, split="test", progress=False)
    return root
