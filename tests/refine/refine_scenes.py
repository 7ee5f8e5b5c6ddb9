"""Fixtures for the refine tests: LM-O models, renderers and synthetic scenes with known ground truth.

Scenes: one LM-O object (full coloured mesh) at a random pose 0.35-0.5 m away, rendered at twice the size
over a background photo (``BackgroundPool``) and area-downsampled, so its outline is anti-aliased like a
camera's; the renderer's anti-aliasing against black is removed first by extending the object's colours
over its rim. Depth (at the image size): the object, a table plane 25 cm behind its centre (behind even
the driller) and optionally a bar halfway to the camera occluding part of it. The refiners render the decimated ``models_eval`` meshes, so the model differs from
the scene as it would in practice. Poses follow ssd6d: metres, x_cam = R @ x_model + t, OpenCV camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
import trimesh
from scipy import ndimage
from scipy.spatial.transform import Rotation

from ssd6d.data.backgrounds import BackgroundPool
from ssd6d.data.bop import load_models
from ssd6d.render.renderer import Renderer

WIDTH, HEIGHT = 320, 240
K = np.array([[286.2, 0.0, 162.6], [0.0, 286.8, 121.0], [0.0, 0.0, 1.0]])  # LM-O's Kinect at half size
OBJ_IDS = (1, 5, 6, 8, 9)  # ape, can, cat, driller, duck
TABLE, OCCLUDER = 100, 101  # extra scene mesh ids


@dataclass
class Scene:
    """image (3, H, W) float RGB in [0, 1]; depth (H, W) metres; obj_id; ground truth R (3, 3), t (3,)."""

    image: torch.Tensor
    depth: torch.Tensor
    obj_id: int
    R: np.ndarray
    t: np.ndarray


class SceneMaker:
    """Renders Scenes; rng-driven, so a seed fixes every scene."""

    def __init__(self, lmo_dir):
        meshes = {k: m.mesh for k, m in load_models(lmo_dir, "models", obj_ids=OBJ_IDS).items()}
        meshes[TABLE] = trimesh.creation.box(extents=(2.0, 2.0, 0.01))
        meshes[OCCLUDER] = trimesh.creation.box(extents=(0.02, 0.4, 0.02))
        self.rgb_renderer = Renderer(meshes, 2 * WIDTH, 2 * HEIGHT)
        self.depth_renderer = Renderer(meshes, WIDTH, HEIGHT)
        self.backgrounds = BackgroundPool()

    def close(self):
        self.rgb_renderer.close()
        self.depth_renderer.close()

    def __call__(self, rng: np.random.Generator, obj_id: int, occluder: bool = False) -> Scene:
        R = Rotation.random(random_state=rng).as_matrix()
        t = np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.04, 0.04), rng.uniform(0.35, 0.5)])
        return Scene(self._image(rng, obj_id, R, t), self._depth(obj_id, R, t, occluder), obj_id, R, t)

    def _image(self, rng, obj_id, R, t) -> torch.Tensor:
        K2 = K * np.array([[2.0], [2.0], [1.0]])
        K2[:2, 2] += 0.5  # pixel centres: u_2x = 2 u + 0.5
        render = self.rgb_renderer.render([obj_id], R[None], t[None], K2)
        mask = render.masks_full[0]
        # Rim pixels are blended with the renderer's black background: give them the nearest interior colour.
        _, (rows, cols) = ndimage.distance_transform_edt(~ndimage.binary_erosion(mask), return_indices=True)
        background = self.backgrounds.sample(rng, 2 * WIDTH, 2 * HEIGHT).astype(np.float32) / 255.0
        image = np.where(mask[..., None], render.rgb[rows, cols], background)
        image = cv2.resize(image, (WIDTH, HEIGHT), interpolation=cv2.INTER_AREA)
        return torch.from_numpy(image).permute(2, 0, 1).float().clamp(0, 1)

    def _depth(self, obj_id, R, t, occluder) -> torch.Tensor:
        ids, Rs, ts = [obj_id, TABLE], [R, np.eye(3)], [t, np.array([0.0, 0.0, t[2] + 0.25])]
        if occluder:  # a vertical bar halfway to the camera, over one side of the object
            ids.append(OCCLUDER)
            Rs.append(np.eye(3))
            ts.append(t * 0.5 + np.array([0.02, 0.0, 0.0]))  # 2-6 cm right of the centre
        render = self.depth_renderer.render(ids, np.stack(Rs), np.stack(ts), K, rgb=False)
        return torch.from_numpy(render.depth)


# A refinement prior as tight as ``perturb``'s starts (the defaults leave rotation and depth free for the pool's
# box-derived starts; from these starts they improve 75 % of test_contour's cases, this prior 80 % or more).
NEAR_TRUTH_PRIOR = (0.3, 0.3, 0.3, 0.02, 0.02, 0.03)


def perturb(rng: np.random.Generator, R: np.ndarray, t: np.ndarray, count: int):
    """``count`` poses rotated 5-15 deg about random axes (through the object origin) and shifted 1-3 cm
    in random directions: R (count, 3, 3), t (count, 3)."""
    axes = rng.normal(size=(count, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.radians(rng.uniform(5.0, 15.0, size=count))
    shifts = rng.normal(size=(count, 3))
    shifts *= rng.uniform(0.01, 0.03, size=(count, 1)) / np.linalg.norm(shifts, axis=1, keepdims=True)
    return Rotation.from_rotvec(axes * angles[:, None]).as_matrix() @ R, t + shifts
