"""Synthetic-data throughput: images/s of write_synthetic_dataset with 1 and 2 worker processes at
299x299 and 640x480 (LM-O models with LM-O data: --lmo-dir, by default $SSD6D_LMO_DIR; else trimesh
primitives).

Worker start-up (spawn, imports, mesh upload) is measured separately and excluded from the rate.
Run: python benchmarks/bench_synth.py [images_per_setting] [--lmo-dir $SSD6D_LMO_DIR]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from lmo_data import add_lmo_dir_argument, checked_lmo_dir

from ssd6d.data.bop import load_models, object_model_from_mesh
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator


def models(lmo_dir: Path | None):
    if lmo_dir is not None:
        return load_models(lmo_dir, "models"), "LM-O models (8)"
    meshes = [trimesh.creation.box(extents=(0.08, 0.06, 0.05)), trimesh.creation.icosphere(4, 0.04),
              trimesh.creation.cylinder(0.03, 0.1, sections=64), trimesh.creation.torus(0.04, 0.015)]
    for m in meshes:
        m.visual.vertex_colors = np.tile([180, 120, 60, 255], (len(m.vertices), 1)).astype(np.uint8)
    return {i + 1: object_model_from_mesh(i + 1, m) for i, m in enumerate(meshes)}, "trimesh primitives (4)"


def rate(generator: SceneGenerator, workers: int, count: int) -> tuple[float, float]:
    """(images/s in steady state, start-up seconds) for ``count`` images after a 2-image warm-up run."""
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_synthetic_dataset(Path(tmp), generator, num_images=2 * workers or 2, workers=workers,
                                progress=False)
        warm = time.perf_counter() - start
        start = time.perf_counter()
        write_synthetic_dataset(Path(tmp) / "b", generator, num_images=count, workers=workers, progress=False)
        total = time.perf_counter() - start
    # The second run pays start-up again; subtract the warm-up run's share of it.
    startup = max(0.0, warm - 2 * (total / count)) if workers else 0.0
    return count / max(total - startup, 1e-9), startup


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("count", nargs="?", type=int, default=24, help="images per setting (default 24)")
    add_lmo_dir_argument(parser, ("models",), optional="trimesh primitives")
    args = parser.parse_args()
    count = args.count
    objects, name = models(checked_lmo_dir(parser, args.lmo_dir, ("models",), optional=True))
    print(f"synthesis throughput, {name}, 1-4 objects per image, {count} images per setting")
    print(f"{'size':>9} {'workers':>8} {'images/s':>9} {'start-up s':>11}")
    for width, height in [(299, 299), (640, 480)]:
        generator = SceneGenerator(objects, SceneConfig(width=width, height=height))
        for workers in (1, 2):
            images_per_s, startup = rate(generator, workers, count)
            print(f"{width}x{height:<4} {workers:>8} {images_per_s:>9.2f} {startup:>11.1f}")


if __name__ == "__main__":
    main()
