"""``python -m ssd6d.train``: train SSD-6D on synthetic renders of a BOP dataset's models (conf/train.yaml).

    python -m ssd6d.train data.root=/path/to/bop/lmo            # small backbone, online renders
    python -m ssd6d.train +exp=linemod data.root=/path/to/bop/lm  # the paper's settings
    python -m ssd6d.train +exp=demo                             # a few CPU minutes
    python -m ssd6d.train -m +exp=demo loss.alpha=1.0,1.5       # a sweep, runs/multirun/<time>/<job>
    torchrun --nproc_per_node=2 -m ssd6d.train +exp=demo        # DistributedDataParallel
    python -m ssd6d.train +exp=demo resume=runs/<time>          # continue a run at its step
    python -m ssd6d.train +exp=demo resume=runs/<time> train.steps=4000 optim.optimizer.lr=1e-4

Each run writes ``runs/<time>/``: ``config.yaml`` (resolved), ``tensorboard/``, ``checkpoints/{last,best}.pt``,
and with ``test`` set (``+exp=lmo``) ``test/``: the best checkpoint detected, refined and evaluated on a BOP split.
Returns the best validation ``train.monitor`` value, for sweeps.

``resume=`` continues with the checkpoint's weights, optimiser state and step, under the optimiser, schedule,
``train`` settings, loss and augmentation configured now (changes to optimiser and schedule are printed,
``ssd6d.training.loop``); it stops with a ValueError when the model, the labels (meta) or the data settings
(``data_settings``) differ from the checkpoint's, or when ``train.steps`` leaves nothing to train.
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import ssd6d.assets  # noqa: F401  (registers ${ssd6d_demo_root:})
from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import read_object_names
from ssd6d.eval.stages import stage_summary
from ssd6d.infer import DecoderConfig
from ssd6d.model.checkpoint import resolve_checkpoint
from ssd6d.model.objects import object_entries
from ssd6d.pipeline import test_checkpoint
from ssd6d.refine import RefineConfig
from ssd6d.training.batches import CollateWithTargets, validation_loader
from ssd6d.training.checkpoints import resume_checkpoint_path
from ssd6d.training.data_source import batch_source
from ssd6d.training.distributed import (
    barrier,
    launched_rank,
    setup_distributed,
    teardown_distributed,
    wrap_model,
)
from ssd6d.training.loop import Trainer, TrainSettings

# Ranks > 0 of a torchrun launch write nothing: no Hydra output folder of their own (their clock could
# name a different run directory than rank 0's).
NON_MAIN_RANK_OVERRIDES = ["hydra.run.dir=.", "hydra.output_subdir=null", "hydra/job_logging=disabled",
                           "hydra/hydra_logging=disabled"]


# data keys that say where the data is or how fast it is made, not what it is: a resumed run may change them
# (a run may continue on another machine; the meshes are compared through the checkpoint's objects)
# (online and pregenerated batches are the same scenes; composed ones differ by their compose settings);
# camera says where the intrinsics come from: what they are, the meta's K, is compared
CUTOUT_KEYS = ("cutout_dir", "cutout_p", "max_cutouts")  # data.compose's, compared only where cut-outs are on
RUNTIME_DATA_KEYS = ("root", "folder", "batches", "background_dir", "workers", "camera", "compose.cache_dir",
                     "compose.workers", "compose.prefetch")


def architecture_config(model_cfg: DictConfig, num_classes: int, num_views: int, num_inplanes: int) -> dict:
    """The ``build_ssd6d`` arguments a checkpoint stores: the model group without ``_target_`` and the
    weights source (``pretrained``), plus the label counts."""
    config = OmegaConf.to_container(model_cfg, resolve=True)
    for key in ("_target_", "pretrained"):
        config.pop(key, None)
    return dict(config, num_classes=num_classes, num_views=num_views, num_inplanes=num_inplanes)


def data_settings(data_cfg: DictConfig) -> dict:
    """The data group as checkpoints keep it for resume checks: resolved, without ``RUNTIME_DATA_KEYS``, and
    without ``compose`` unless the batches are composed (an experiment's compose settings are unused then), and
    without the cut-out keys (``CUTOUT_KEYS``) while cut-outs are off, so files from before them resume."""
    settings = OmegaConf.to_container(data_cfg, resolve=True)
    if batch_source(settings.get("batches"), settings.get("compose"), settings.get("folder")) != "composed":
        settings.pop("compose", None)
    compose = settings.get("compose") or {}
    if not (compose.get("cutout_dir") and compose.get("cutout_p")):  # no cut-outs: the data of files from before them
        for key in CUTOUT_KEYS:
            compose.pop(key, None)
    for dotted in RUNTIME_DATA_KEYS:
        *parents, key = dotted.split(".")
        group = settings
        for parent in parents:
            group = group.get(parent) or {}
        group.pop(key, None)
    return settings


def inference_settings(cfg: DictConfig) -> dict:
    """The decoding (infer group) and refinement (refine group) settings of the test stage, as checkpoints
    keep them in ``extra["inference"]``: ``ssd6d.load_detector`` starts from them."""
    return {"decoder": asdict(DecoderConfig.of(OmegaConf.to_container(cfg.infer, resolve=True))),
            "refine": asdict(RefineConfig.of(OmegaConf.to_container(cfg.refine, resolve=True)))}


def object_names(cfg: DictConfig) -> dict[int, str] | None:
    """The objects' names the checkpoint stores: the dataset group's (``dataset.names``, conf/dataset/), else
    the dataset folder's ``models/names.json`` (``python -m ssd6d.objects add`` writes it); None without either
    (``ssd6d.model.objects.object_name`` names them)."""
    names = OmegaConf.select(cfg, "dataset.names")
    if names is not None:
        return {int(k): str(v) for k, v in names.items()}
    root = OmegaConf.select(cfg, "data.root", throw_on_missing=False)
    return (read_object_names(root) or None) if root is not None else None


def train(cfg: DictConfig, run_dir: Path) -> float:
    """Build everything from ``cfg``, train, return the best validation score. Rank 0 writes to ``run_dir``."""
    if OmegaConf.is_missing(cfg.data, "root"):  # ??? (conf/exp/linemod.yaml); ${ssd6d_required:...} says more
        raise ValueError("data.root is not set: give the folder of the BOP dataset whose models are rendered, "
                         "data.root=/path/to/bop/<dataset> (with models/models_info.json and the models' .ply)")
    inference = inference_settings(cfg)  # checks the infer and refine groups before training
    from ssd6d.environment import use_threads  # detect's and the API's rule: null = the cores not busy
    use_threads(cfg.torch_threads)
    context = setup_distributed(cfg.device)
    try:
        data = instantiate(cfg.data, _convert_="all")  # checks the root and object ids before loading meshes
        if context.is_main:
            OmegaConf.save(cfg, run_dir / "config.yaml", resolve=True)
            data.prepare()
        barrier(context)

        torch.manual_seed(cfg.seed)  # the same initial weights on every rank
        labeler = data.labeler
        model = instantiate(cfg.model, num_classes=labeler.num_classes, num_views=labeler.num_views,
                            num_inplanes=labeler.num_inplanes, _convert_="all")
        model_config = architecture_config(cfg.model, labeler.num_classes, labeler.num_views, labeler.num_inplanes)
        priors = model.priors(data.image_size)

        settings = TrainSettings(**cfg.train)
        collate = CollateWithTargets(priors)
        train_batches = data.train_batches(collate, settings.batch_size, settings.num_workers, context.rank,
                                           context.world_size, context.device)
        val_loader = (validation_loader(data.val_dataset(), collate, settings.batch_size, settings.num_workers)
                      if context.is_main else None)

        model = wrap_model(model, context)
        optimizer = instantiate(cfg.optim.optimizer)([p for p in model.parameters() if p.requires_grad])
        scheduler = instantiate(cfg.optim.scheduler)(optimizer) if cfg.optim.scheduler is not None else None
        trainer = Trainer(model, instantiate(cfg.loss), optimizer, scheduler, instantiate(cfg.augment, _convert_="all"),
                          train_batches, val_loader, priors, context, run_dir, model_config, data.meta, settings,
                          objects=object_entries(data.models, data.meta["obj_ids"], object_names(cfg)),
                          data_config=data_settings(cfg.data), inference=inference, seed=cfg.seed)
        if cfg.resume is not None:
            trainer.restore(resume_checkpoint_path(cfg.resume))
        elif cfg.get("init_weights"):
            trainer.start_from_weights(resolve_checkpoint(cfg.init_weights))
        if context.is_main:
            print(f"run directory: {run_dir.resolve()} (from step {trainer.step} to {settings.steps}, "
                  f"{context.world_size} process(es) on {context.device})")
        score = trainer.fit()
    finally:
        teardown_distributed()
    if cfg.test is not None and cfg.test.split is None and context.is_main:
        print("no test split (dataset.test_split is null): the test stage is skipped")
    elif cfg.test is not None and context.is_main:
        report = test_checkpoint(run_dir / "checkpoints" / "best.pt", cfg.test.root, run_dir / "test",
                                 inference["decoder"], cfg.test.split, inference["refine"])
        print(report["markdown"])
        if report["stages"]:
            print(stage_summary(report["stages"]))
    return score


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="train")
def main(cfg: DictConfig) -> float:
    return train(cfg, Path(HydraConfig.get().runtime.output_dir))


if __name__ == "__main__":
    if launched_rank() > 0:
        sys.argv += NON_MAIN_RANK_OVERRIDES
    main()
