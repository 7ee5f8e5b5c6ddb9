"""Picture of rendered ground truth on a real LM-O photo: docs/render_overlay_lmo.png.

``python -m ssd6d.data.gt_overlay LMO_DIR OUT.png`` renders the ground-truth poses of LM-O test
scene 2, frame 3, and blends the visible silhouettes into the photo. The frame and the models are read by
``ssd6d.data.bop`` (metres; it is the only reader of BOP's files and millimetres).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import skimage.io
import skimage.util

from ssd6d.data.bop import load_models, load_scene
from ssd6d.io import atomic_path, read_rgb
from ssd6d.render.overlay import overlay_masks
from ssd6d.render.renderer import Renderer


def render_lmo_overlay(lmo_dir: Path, scene: int = 2, frame: int = 3) -> np.ndarray:
    """Real LM-O photo with the silhouettes rendered at its ground-truth poses; (H, W, 3) float32."""
    (gt_frame,) = [f for f in load_scene(lmo_dir, scene, "test") if f.im_id == frame]
    obj_ids = [g.obj_id for g in gt_frame.instances]
    models = load_models(lmo_dir, obj_ids=sorted(set(obj_ids)))
    meshes = {i: m.mesh for i, m in models.items()}
    R = np.stack([g.R for g in gt_frame.instances])
    t = np.stack([g.t for g in gt_frame.instances])
    image, K = read_rgb(gt_frame.rgb_path), gt_frame.K
    with Renderer(meshes, image.shape[1], image.shape[0]) as renderer:
        result = renderer.render(obj_ids, R, t, K, rgb=False)
    return overlay_masks(image, result.masks_visib)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("lmo_dir", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args()
    picture = skimage.util.img_as_ubyte(render_lmo_overlay(args.lmo_dir))
    with atomic_path(args.out) as tmp:  # no half-written picture
        skimage.io.imsave(tmp, picture, check_contrast=False)


if __name__ == "__main__":
    main()
