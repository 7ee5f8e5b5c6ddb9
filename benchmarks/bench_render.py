"""Renders per second of ssd6d.render.Renderer at 299x299 and 640x480 with 1 and 5 objects.

Uses LM-O models with LM-O data (--lmo-dir, by default $SSD6D_LMO_DIR), trimesh primitives otherwise. Each
render makes the shaded pass, the label pass and (for N > 1) one silhouette pass per object; "masks only" skips
the shaded pass (rgb=False). Run: python benchmarks/bench_render.py [--lmo-dir $SSD6D_LMO_DIR]
"""

import argparse
import time
from pathlib import Path

import numpy as np
import trimesh
from lmo_data import add_lmo_dir_argument, checked_lmo_dir
from scipy.spatial.transform import Rotation

from ssd6d.render import Renderer

LMO_IDS = [1, 5, 6, 8, 9]
SIZES = [(299, 299), (640, 480)]
REPEATS = 20


def load_meshes(lmo_dir: Path | None) -> tuple[dict[int, trimesh.Trimesh], str]:
    if lmo_dir is not None:
        models = lmo_dir / "models"
        meshes = {i: trimesh.load(models / f"obj_{i:06d}.ply").apply_scale(0.001) for i in LMO_IDS}
        return meshes, "LM-O models"
    primitives = [
        trimesh.creation.box(extents=(0.08, 0.06, 0.05)),
        trimesh.creation.icosphere(subdivisions=4, radius=0.04),
        trimesh.creation.cylinder(radius=0.03, height=0.1, sections=64),
        trimesh.creation.capsule(height=0.06, radius=0.03),
        trimesh.creation.torus(0.04, 0.015),
    ]
    return dict(zip(LMO_IDS, primitives)), "trimesh primitives (no --lmo-dir, SSD6D_LMO_DIR unset)"


def scene(n: int, width: int, height: int):
    """n objects in a row 0.8 m in front of a Kinect-like camera scaled to the image height."""
    f = 572.0 * height / 480
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    R = Rotation.random(n, random_state=0).as_matrix()
    t = np.stack([np.linspace(-0.15, 0.15, n) if n > 1 else np.zeros(1), np.zeros(n), np.full(n, 0.8)], 1)
    return LMO_IDS[:n], R, t, K


def renders_per_second(renderer: Renderer, args, rgb: bool) -> float:
    renderer.render(*args, rgb=rgb)  # warm-up: context, upload, shader compilation
    start = time.perf_counter()
    for _ in range(REPEATS):
        renderer.render(*args, rgb=rgb)
    return REPEATS / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_dir_argument(parser, ("models",), optional="trimesh primitives")
    args = parser.parse_args()
    meshes, source = load_meshes(checked_lmo_dir(parser, args.lmo_dir, ("models",), optional=True))
    faces = sum(len(m.faces) for m in meshes.values())
    print(f"meshes: {source}, {faces} faces in the 5 objects; {REPEATS} renders per cell")
    print(f"{'size':>9} {'objects':>7} {'rgb+depth+masks /s':>19} {'depth+masks /s':>15}")
    for width, height in SIZES:
        with Renderer(meshes, width, height) as renderer:
            for n in (1, 5):
                args = scene(n, width, height)
                full = renders_per_second(renderer, args, rgb=True)
                masks = renders_per_second(renderer, args, rgb=False)
                print(f"{width:>4}x{height:<4} {n:>7} {full:>19.1f} {masks:>15.1f}")


if __name__ == "__main__":
    main()
