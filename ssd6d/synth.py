"""``python -m ssd6d.synth``: the command line that writes a synthetic BOP dataset (conf/synth.yaml). It builds a
``SceneGenerator`` (``ssd6d.data.synthetic_scenes``) and hands it to ``write_synthetic_dataset``
(``ssd6d.data.synthetic_dataset``); training renders its own scenes (``ssd6d.training.data_source``)."""

from __future__ import annotations

from pathlib import Path

import hydra
from hydra.utils import instantiate, to_absolute_path
from omegaconf import DictConfig, OmegaConf

from ssd6d.configs import CONF_DIR
from ssd6d.data.backgrounds import BackgroundPool
from ssd6d.data.bop import load_models
from ssd6d.data.camera import training_intrinsics
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.data.synthetic_scenes import SceneGenerator


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="synth")
def main(cfg: DictConfig) -> str:
    root = Path(to_absolute_path(cfg.dataset_root))
    obj_ids = OmegaConf.to_container(cfg.obj_ids) if cfg.obj_ids is not None else None
    models = load_models(root, cfg.models_subdir, obj_ids)
    backgrounds = BackgroundPool(to_absolute_path(cfg.backgrounds) if cfg.backgrounds else None)
    scene_config = instantiate(cfg.scene, distance_range=tuple(cfg.scene.distance_range),
                               distractor_size=tuple(cfg.scene.distractor_size), _convert_="all")
    camera = OmegaConf.to_container(cfg.camera) if OmegaConf.is_config(cfg.camera) else cfg.camera
    K = training_intrinsics(root, camera, scene_config.width, scene_config.height)
    generator = SceneGenerator(models, scene_config, backgrounds, K=K)
    out = write_synthetic_dataset(
        to_absolute_path(cfg.out_dir), generator, cfg.num_images, seed=cfg.seed, workers=cfg.workers,
        split=cfg.split, images_per_scene=cfg.images_per_scene, with_depth=cfg.with_depth,
    )
    print(f"synthetic dataset: {out} ({cfg.num_images} images of objects {sorted(models)})")
    return str(out)


if __name__ == "__main__":
    main()
