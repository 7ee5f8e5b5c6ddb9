"""Picture of rendered ground truth on a real LM-O photo: docs/render_overlay_lmo.png.

``python -m ssd6d.render.overlay_lmo LMO_DIR OUT.png`` renders the ground-truth poses of LM-O test
scene 2, frame 3, and blends the visible silhouettes into the photo.
Conventions: BOP models and translations in millimetres are converted to metres when read here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import skimage.io
import skimage.util
import trimesh

from ssd6d.io import atomic_path
from ssd6d.render.overlay import overlay_masks
from ssd6d.render.renderer import Renderer


def render_lmo_overlay(lmo_dir: Path, scene: int = 2, frame: int = 3) -> np.ndarray:
    """Real LM-O photo with the silhouettes rendered at its ground-truth poses; (H, W, 3) float32."""
    scene_dir = lmo_dir / "test" / f"{scene:06d}"
    gts = json.loads((scene_dir / "scene_gt.json").read_text())[str(frame)]
    K = np.array(json.loads((scene_dir / "scene_camera.json").read_text())[str(frame)]["cam_K"]).reshape(3, 3)
    image = skimage.io.imread(scene_dir / "rgb" / f"{frame:06d}.png")
    obj_ids = [gt["obj_id"] for gt in gts]
    meshes = {
        i: trimesh.load(lmo_dir / "models" / f"obj_{i:06d}.ply").apply_scale(0.001) for i in set(obj_ids)
    }
    R = np.array([gt["cam_R_m2c"] for gt in gts]).reshape(-1, 3, 3)
    t = np.array([gt["cam_t_m2c"] for gt in gts]) * 0.001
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
