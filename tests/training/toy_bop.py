"""Small stand-ins for training tests: a BOP root of two trimesh primitives (fast to load and render) and
a dataset of random images with random boxes in the ``ssd6d.data.dataset`` sample format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh
from torch.utils.data import Dataset

from ssd6d.data.bop import object_model_from_mesh, write_models
from ssd6d.data.synthetic_scenes import KINECT_HEIGHT, KINECT_K, KINECT_WIDTH
from ssd6d.io import write_camera_json


def _coloured(mesh: trimesh.Trimesh, rgb) -> trimesh.Trimesh:
    mesh.visual.vertex_colors = np.tile([*rgb, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    return mesh


def write_toy_bop_root(root: Path) -> Path:
    """``root/models`` with object 3 (a red box) and object 7 (a green cone), metres in, millimetres on disk,
    and ``root/camera.json``: LM-O's Kinect at 640 x 480 (``write_kinect_camera``)."""
    box = _coloured(trimesh.creation.box(extents=(0.08, 0.05, 0.03)), (200, 40, 40))
    cone = _coloured(trimesh.creation.cone(radius=0.03, height=0.08, sections=16), (40, 200, 40))
    write_models(root, {3: object_model_from_mesh(3, box), 7: object_model_from_mesh(7, cone)})
    return write_kinect_camera(root)


def write_kinect_camera(root: Path) -> Path:
    """``root/camera.json`` of LM-O's Kinect (``ssd6d.data.synthetic_scenes.KINECT_K``, 640 x 480), the camera training
    renders with; returns ``root``."""
    write_camera_json(root / "camera.json", KINECT_K, KINECT_WIDTH, KINECT_HEIGHT)
    return root


# Overrides that make a training run tiny: 64 px renders of the toy objects, a few steps, no workers.
TINY_OVERRIDES = [
    "data.num_images=4", "data.val_images=2", "data.width=64", "data.height=48", "views.level=1",
    "views.inplane_min_deg=-30", "views.inplane_max_deg=30", "views.inplane_step_deg=15",
    "data.scene.max_objects=2", "data.scene.distance_range=[0.3,0.5]", "data.scene.min_visib_pixels=10",
    "model.image_size=64", "augment=none", "train.batch_size=2", "train.num_workers=0", "train.steps=4",
    "train.log_every=1", "train.val_every=2", "train.checkpoint_every=2", "train.progress=false",
    "data.compose.bank_view_level=0", "data.compose.crop_size=32", "data.compose.num_lights=1",
    "data.compose.cache_dir=null", "data.compose.workers=0",
]


class RandomDetectionDataset(Dataset):
    """``length`` samples: uniform noise images (3, S, S) with 1-2 random boxes of random labels."""

    def __init__(self, length: int, image_size: int, num_classes: int, num_views: int, num_inplanes: int,
                 seed: int = 0):
        self.length, self.size, self.seed = length, image_size, seed
        self.num_classes, self.num_views, self.num_inplanes = num_classes, num_views, num_inplanes

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict:
        g = torch.Generator().manual_seed(self.seed * 1000 + index)
        m = int(torch.randint(1, 3, (1,), generator=g))
        corner = torch.rand(m, 2, generator=g) * self.size * 0.5
        size = self.size * (0.2 + 0.3 * torch.rand(m, 2, generator=g))
        return {
            "image": torch.rand(3, self.size, self.size, generator=g),
            "boxes": torch.cat([corner, corner + size], dim=1),
            "labels": torch.randint(1, self.num_classes + 1, (m,), generator=g),
            "views": torch.randint(0, self.num_views, (m,), generator=g),
            "inplanes": torch.randint(0, self.num_inplanes, (m,), generator=g),
        }
