"""Issue 30's acceptance check: do your own objects train as well as a hand-made BOP folder?

The demo's three meshes (ape, duck, glue: ``ssd6d/assets/lmo_demo``), as a new user would have them, loose OBJ
files, go through ``python -m ssd6d.objects add`` (units, symmetries and names found, not given) and
``+exp=custom objects=... camera=<LM-O's camera.json>`` with the demo's steps and settings, and the checkpoint is
scored on the demo's 24 held-out synthetic scenes (``ssd6d.demo.test_on_held_out_scenes``). The demo's own
training scores detection F1 96.8 % there (README, docs/results.md); the check passes within 5 points.

    python experiments/custom_objects_vs_demo.py runs/exp/custom_vs_demo [overrides of the training config ...]

The demo's settings are put over +exp=custom's recipe whole (everything but what names the objects: the dataset
group and data.root, data.obj_ids, data.camera), and checked to compose to the demo's config. The step budget is
the demo's 1400 steps whatever the load (train.max_minutes=null: the demo's 12-minute cap would cut a loaded
machine's run short). The held-out scenes are rendered from the new folder's objects, with the demo's stream and
settings; that they are the demo's own scenes (the same objects at the same poses, ids 1, 9, 11 -> 1, 2, 3) is
checked against the demo's, rendered from the shipped folder.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf, open_dict

from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import load_frames
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.demo import TEST_SEED_OFFSET, demo_config, test_on_held_out_scenes
from ssd6d.objects import main as objects_main
from ssd6d.train import train

DEMO_F1 = 0.968  # the demo's own training on its held-out scenes (README, docs/results.md, 2026-12-20)
TOLERANCE = 0.05
DEMO_NAMES = {1: "ape", 9: "duck", 11: "glue"}
OBJECT_KEYS = ("root", "obj_ids", "camera")  # what names the objects in data: custom's; the rest is the recipe
RECIPE_KEYS = ("seed", "views", "model", "loss", "optim", "augment", "infer", "refine", "torch_threads", "train",
               "test", "demo")


def loose_obj_files(folder: Path) -> list[Path]:
    """The demo's meshes as OBJ files named after their objects (vertex colours kept), as a user has them."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for obj_id, name in DEMO_NAMES.items():
        mesh = trimesh.load(LMO_DEMO_ROOT / "models" / f"obj_{obj_id:06d}.ply", process=False)
        mesh.export(folder / f"{name}.obj")
        paths.append(folder / f"{name}.obj")
    return paths


def demo_recipe_on(custom: DictConfig, demo: DictConfig) -> DictConfig:
    """``custom`` with every setting of ``demo`` but what names the objects."""
    cfg = custom.copy()
    data = demo.data.copy()
    for key in OBJECT_KEYS:
        data[key] = custom.data[key]
    with open_dict(cfg):
        for key in RECIPE_KEYS:
            OmegaConf.update(cfg, key, demo[key], merge=False)
        OmegaConf.update(cfg, "data", data, merge=False)
    return cfg


def check_same_settings(cfg: DictConfig, demo: DictConfig) -> None:
    """Every setting of the run but the objects' is the demo's (resolved)."""
    ours, theirs = (OmegaConf.to_container(c, resolve=True) for c in (cfg, demo))
    for c in (ours, theirs):
        for key in OBJECT_KEYS:
            c["data"].pop(key)
        for key in ("dataset", "objects", "camera"):
            c.pop(key, None)
    assert ours == theirs, "the run's settings differ from the demo's"


def check_same_scenes(ours: Path, demo_cfg: DictConfig, run_dir: Path) -> str:
    """Render the demo's held-out scenes from the shipped folder and compare their ground truth with ``ours``."""
    data = instantiate(demo_cfg.data, width=demo_cfg.demo.test_width, height=demo_cfg.demo.test_height,
                       _convert_="all")
    theirs = write_synthetic_dataset(run_dir / "demo_test_data", data.generator, demo_cfg.demo.test_images,
                                     seed=demo_cfg.seed + TEST_SEED_OFFSET, split="test", with_depth=False)
    new_id = {obj_id: i + 1 for i, obj_id in enumerate(DEMO_NAMES)}
    worst_t, count = 0.0, 0
    for a, b in zip(load_frames(ours, "test"), load_frames(theirs, "test"), strict=True):
        assert [i.obj_id for i in a.instances] == [new_id[i.obj_id] for i in b.instances], (a.im_id, "objects")
        for x, y in zip(a.instances, b.instances):
            assert np.allclose(x.R, y.R, atol=1e-6), (a.im_id, "rotations")
            worst_t = max(worst_t, float(np.abs(x.t - y.t).max()))
            count += 1
    return f"the demo's held-out scenes: {count} instances, the same objects and rotations, t within {worst_t:.2g} m"


def main(run_dir: Path, overrides: list[str]) -> float:
    started = time.perf_counter()
    run_dir = run_dir.resolve()
    meshes = loose_obj_files(run_dir / "meshes")
    objects_main(["add", *map(str, meshes), "--out", str(run_dir / "my_objects")])
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        custom = compose("train", overrides=["+exp=custom", f"objects={run_dir / 'my_objects'}",
                                             f"camera={LMO_DEMO_ROOT / 'camera.json'}"])
    demo = demo_config(["train.max_minutes=null", *overrides])
    cfg = demo_recipe_on(custom, demo)
    check_same_settings(cfg, demo)
    print(f"training +exp=custom on {run_dir / 'my_objects'} with the demo's settings ({cfg.train.steps} steps)")
    (run_dir / "train").mkdir(exist_ok=True)
    train(cfg, run_dir / "train")
    trained = time.perf_counter()
    report = test_on_held_out_scenes(cfg, run_dir / "train" / "checkpoints" / "best.pt", run_dir)
    print(check_same_scenes(run_dir / "test_data", demo, run_dir))
    f1 = float(np.mean([row["F1"] for row in report["paper"].values()]))
    verdict = "within" if abs(f1 - DEMO_F1) <= TOLERANCE else "NOT within"
    print(f"detection F1 {100 * f1:.1f} % against the demo's {100 * DEMO_F1:.1f} %: {verdict} "
          f"{100 * TOLERANCE:.0f} points; training {(trained - started) / 60:.1f} min, "
          f"all {(time.perf_counter() - started) / 60:.1f} min")
    return f1


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "runs/exp/custom_vs_demo"), sys.argv[2:])
