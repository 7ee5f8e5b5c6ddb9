"""The training loop: augment on the device, SSD-6D loss, optimiser step; logging, validation, checkpoints.

``step`` counts optimiser steps done; a checkpoint saved at step k resumes with step k + 1 (composed batches
continue at step k + 1, a DataLoader at batch k of its epochs). Every global generator the steps draw from
(torch's CPU and CUDA ones: augmentation, box jitter, dropout; numpy's and python's) is seeded before each step
from (seed, rank, step) (``seed_step_generators``), so a resumed run equals an unbroken one bit for bit with no
generator state to keep in the checkpoint, on every rank. What resuming restores and what the configuration
decides: ``ssd6d.training.resume``; what must not change: ``ssd6d.training.checkpoints.check_resumable``.
Every ``log_every`` steps the loss terms (averaged over ranks) and the learning rate go to TensorBoard;
every ``val_every`` steps and at the end rank 0 validates (``ssd6d.training.validation``) and keeps the
best checkpoint by ``monitor``; ``last.pt`` is written every ``checkpoint_every`` steps and at the end,
the one it replaces kept as ``previous.pt``. No checkpoint is written with non-finite weights.
A non-finite loss on any rank stops every rank at that step with ``NonFiniteLossError``, which names the
newest checkpoint to resume from. The weights of step k are only proven by the loss of step k + 1: when
that is the non-finite one and ``last.pt`` holds step k, ``previous.pt`` takes its place again.
"""

from __future__ import annotations

import math
import os
import random
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from ssd6d.model.box_pose import TRAINING_JITTER
from ssd6d.model.checkpoint import model_from_checkpoint, read_checkpoint, save_checkpoint
from ssd6d.training.batches import TrainingBatch, instance_pose_targets
from ssd6d.training.checkpoints import (
    BEST,
    CHECKPOINT_DIR,
    LAST,
    PREVIOUS,
    check_resumable,
    fixed_setting_changes,
)
from ssd6d.training.distributed import (
    DistributedContext,
    any_rank,
    average_across_ranks,
    broadcast_from_main,
    unwrap_model,
)
from ssd6d.training.resume import (
    Resumable,
    replay_schedule,
    restore_best,
    restore_optimizer_state,
    resume_advice,
)
from ssd6d.training.run_logger import RunLogger
from ssd6d.training.validation import validate


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN or infinite; the message names the step, every loss term and the newest
    checkpoint that can be resumed (``resumable``, None when there is none)."""

    def __init__(self, step: int, losses: dict[str, float], resumable: Resumable | None = None):
        terms = ", ".join(f"{name}={value:.4g}" for name, value in losses.items())
        super().__init__(f"non-finite loss at step {step}: {terms}; training stopped; {resume_advice(resumable)}")
        self.step, self.losses, self.resumable = step, losses, resumable


class NonFiniteWeightsError(FloatingPointError):
    """Weights became NaN or infinite with every loss finite (the last step's update): nothing is written."""

    def __init__(self, step: int, parameter: str, checkpoint: str, resumable: Resumable | None = None):
        super().__init__(f"non-finite weights after step {step} (first: {parameter}); {checkpoint} not written; "
                         f"{resume_advice(resumable)}")
        self.step, self.parameter, self.resumable = step, parameter, resumable


def seed_step_generators(seed: int, rank: int, step: int) -> None:
    """Seed torch's (CPU and every CUDA device), numpy's and python's global generators from (seed, rank, step):
    what training step ``step`` draws is then the same whether the run got there unbroken or resumed."""
    state = np.random.SeedSequence([seed, rank, step]).generate_state(1, np.uint64)[0]
    torch.manual_seed(int(state))
    np.random.seed(int(state) & 0xFFFF_FFFF)
    random.seed(int(state))


@dataclass(frozen=True)
class TrainSettings:
    """How long and how often. ``max_minutes`` (None = no limit) ends the run early, as if at ``steps``."""

    steps: int = 20000
    batch_size: int = 16
    num_workers: int = 2
    log_every: int = 20
    val_every: int = 500
    checkpoint_every: int = 500
    max_minutes: float | None = None
    monitor: str = "val/mean_accuracy"
    monitor_mode: str = "max"
    grad_clip_norm: float | None = None
    score_threshold: float = 0.5
    num_pictures: int = 4
    progress: bool = True

    def __post_init__(self):
        if min(self.steps, self.batch_size, self.log_every, self.val_every, self.checkpoint_every) < 1:
            raise ValueError(f"steps, batch_size, log_every, val_every, checkpoint_every must be >= 1: {self}")
        if self.monitor_mode not in ("max", "min"):
            raise ValueError(f"monitor_mode must be 'max' or 'min', got {self.monitor_mode!r}")


class Trainer:
    """Trains ``model`` (an SSD6D, possibly DDP-wrapped, on ``context.device``) on the ``TrainingBatch``es of
    ``train_batches(first_step)`` (``ssd6d.training.batches``: ``ComposedBatches`` or ``LoaderBatches``); rank 0 validates on ``val_loader`` (its batches are kept in memory after the first
    pass) and writes ``run_dir/tensorboard`` and ``run_dir/checkpoints``. ``seed`` with the rank and the step
    seeds the global generators before each step (``seed_step_generators``)."""

    def __init__(
        self,
        model: nn.Module,
        loss_fn: nn.Module,
        optimizer: torch.optim.Optimizer,
        scheduler,
        augment: nn.Module,
        train_batches: Callable[[int], Iterator[TrainingBatch]],
        val_loader: DataLoader | None,
        priors: torch.Tensor,
        context: DistributedContext,
        run_dir: str | Path,
        model_config: dict,
        meta: dict,
        settings: TrainSettings,
        objects: list[dict] | None = None,
        data_config: dict | None = None,
        inference: dict | None = None,
        seed: int = 0,
    ):
        self.seed = seed
        self.model, self.loss_fn, self.optimizer, self.scheduler = model, loss_fn, optimizer, scheduler
        self.augment = augment.to(context.device)
        self.train_batches, self.val_loader, self.priors = train_batches, val_loader, priors
        self.context, self.settings = context, settings
        self.model_config, self.meta = model_config, meta
        self.objects = objects  # the meshes and models_info every checkpoint carries (checkpoint.object_entries)
        self.data_config = data_config  # the data settings a resume must keep (ssd6d.train.data_settings)
        self.inference = inference  # decoding and refinement settings to ship with it (ssd6d.train.inference_settings)
        self.checkpoint_dir = Path(run_dir) / CHECKPOINT_DIR
        self.logger = RunLogger(Path(run_dir) / "tensorboard", enabled=context.is_main)
        self.step = 0
        self.best: float | None = None
        self.resumed: Resumable | None = None  # the checkpoint this run continues
        self.last_steps: list[int] = []  # steps of this run's last.pt and previous.pt, newest first
        self._val_batches: list[TrainingBatch] | None = None

    # ---- state

    def restore(self, path: str | Path) -> None:
        """Continue from checkpoint ``path`` (module docstring): raises ValueError (``check_resumable``)
        before anything changes when the checkpoint cannot be continued with these settings."""
        payload = read_checkpoint(path, map_location=self.context.device)
        check_resumable(payload, path, self.model_config, self.meta, self.data_config, self.objects,
                        self.settings.steps)
        unwrap_model(self.model).load_state_dict(payload["state_dict"])
        changes = restore_optimizer_state(self.optimizer, payload["optimizer"])
        changes += replay_schedule(self.scheduler, payload["scheduler"], payload["step"])
        self.best, best_changes = restore_best(payload["extra"] or {}, self.settings.monitor,
                                               self.settings.monitor_mode)
        changes += best_changes
        self.step = payload["step"]
        self.resumed = (Path(path), self.step)
        if self.context.is_main:
            for change in changes:
                print(f"resume: {change}")

    def start_from_weights(self, path: str | Path) -> None:
        """Start from the network weights of checkpoint ``path`` (a fine-tune): its architecture, labels and
        objects must be this run's, as a resume's (``fixed_setting_changes``; the data may differ); optimiser,
        schedule and step stay new."""
        payload = read_checkpoint(path, map_location=self.context.device)
        changes = fixed_setting_changes(payload, self.model_config, self.meta, None, self.objects)
        if changes:
            listed = "; ".join(f"{key}: {old!r} in the checkpoint, {new!r} configured" for key, old, new in changes)
            raise ValueError(f"init_weights={path}: its network is not this run's: {listed}")
        network = model_from_checkpoint(payload, self.context.device, str(path))  # float32, its fit checked
        unwrap_model(self.model).load_state_dict(network.state_dict())
        if self.context.is_main:
            print(f"init_weights: the network starts from {path}")

    def save(self, name: str) -> None:
        """Write checkpoint ``name`` of the current step (rank 0); ``last.pt``'s former self becomes
        ``previous.pt``. NonFiniteWeightsError, writing nothing, when a weight is not finite."""
        self.check_finite_weights(name)
        path = self.checkpoint_dir / name
        if name == LAST:
            if self.last_steps and self.context.is_main:
                os.replace(path, self.checkpoint_dir / PREVIOUS)
            self.last_steps = [self.step, *self.last_steps[:1]]
        if not self.context.is_main:
            return
        s = self.settings
        extra = {"best": self.best, "monitor": s.monitor, "monitor_mode": s.monitor_mode, "data": self.data_config,
                 "inference": self.inference}
        save_checkpoint(path, self.model, self.model_config, self.meta, self.optimizer, self.step, self.scheduler,
                        extra=extra, objects=self.objects)

    def check_finite_weights(self, name: str) -> None:
        """NonFiniteWeightsError (naming checkpoint ``name``) when a weight is not finite: on every rank, as DDP
        keeps their weights equal."""
        parameters = unwrap_model(self.model).named_parameters()
        bad = next((key for key, p in parameters if not torch.isfinite(p).all()), None)
        if bad is not None:
            raise NonFiniteWeightsError(self.step, bad, name, self.resumable())

    def resumable(self) -> Resumable | None:
        """The newest checkpoint to resume from: this run's last.pt, else the checkpoint it continues."""
        return (self.checkpoint_dir / LAST, self.last_steps[0]) if self.last_steps else self.resumed

    def discard_unproven_last(self) -> None:
        """After a non-finite loss at step ``self.step + 1``: a last.pt of ``self.step`` holds the weights that
        gave it, so previous.pt (or nothing) takes its place."""
        if not self.last_steps or self.last_steps[0] != self.step:
            return
        self.last_steps.pop(0)
        if self.context.is_main:
            last = self.checkpoint_dir / LAST
            if self.last_steps:
                os.replace(self.checkpoint_dir / PREVIOUS, last)
            else:
                last.unlink()

    # ---- steps

    def train_step(self, batch: TrainingBatch) -> dict[str, float]:
        """One optimiser step; returns the loss terms averaged over ranks."""
        batch = batch.to(self.context.device)
        with torch.no_grad():
            images = self.augment(batch.images)
        box_pose = getattr(unwrap_model(self.model), "box_pose", None)
        if box_pose is None:
            losses = self.loss_fn(self.model(images), batch.targets)
        else:  # the box pose head learns from the instances' boxes, moved as a detector's would be
            boxes, classes, box_targets = instance_pose_targets(batch.ground_truth, self.context.device,
                                                                TRAINING_JITTER, box_pose.reference_boxes)
            losses = self.loss_fn(self.model(images, boxes, classes), batch.targets, box_targets)
        names = [name for name in losses if name != "num_pos"]
        values = average_across_ranks(torch.stack([losses[n].detach().float() for n in names]), self.context)
        terms = dict(zip(names, values.tolist()))
        if not all(math.isfinite(v) for v in terms.values()):
            self.discard_unproven_last()
            raise NonFiniteLossError(self.step + 1, terms, self.resumable())
        self.optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        if self.settings.grad_clip_norm is not None:
            nn.utils.clip_grad_norm_(self.model.parameters(), self.settings.grad_clip_norm)
        self.optimizer.step()
        if self.scheduler is not None:
            self.scheduler.step()
        return terms

    def run_validation(self) -> dict[str, float]:
        """Validate on rank 0, log, keep the best checkpoint. Returns the metrics ({} on other ranks)."""
        if not self.context.is_main or self.val_loader is None:
            return {}
        if self._val_batches is None:
            self._val_batches = list(self.val_loader)
        s = self.settings
        result = validate(unwrap_model(self.model), self._val_batches, self.priors, self.loss_fn,
                          self.meta["obj_ids"], self.context.device, s.score_threshold, num_pictures=s.num_pictures)
        if s.monitor not in result.metrics:
            raise ValueError(f"monitor={s.monitor!r} is not a validation metric; expected one of {sorted(result.metrics)}")
        self.logger.scalars(result.metrics, self.step)
        self.logger.pictures("val/detections", result.pictures, self.step)
        score = result.metrics[s.monitor]
        if self.best is None or (score > self.best if s.monitor_mode == "max" else score < self.best):
            self.best = score
            self.save(BEST)
        return result.metrics

    def fit(self) -> float:
        """Train to ``settings.steps`` (or ``max_minutes``). Returns the best ``monitor`` value on every rank."""
        s = self.settings
        self.model.train()
        batches = self.train_batches(self.step)
        bar = tqdm(total=s.steps, initial=self.step, unit="step", disable=not (s.progress and self.context.is_main))
        started = time.monotonic()
        try:
            while self.step < s.steps:
                seed_step_generators(self.seed, self.context.rank, self.step)
                terms = self.train_step(next(batches))
                self.step += 1
                bar.update()
                out_of_time = s.max_minutes is not None and any_rank(
                    time.monotonic() - started > 60 * s.max_minutes, self.context)
                end = self.step >= s.steps or out_of_time
                if self.step % s.log_every == 0 or end:
                    self.log_training(terms)
                    bar.set_postfix(loss=f"{terms['total']:.3f}")
                if self.step % s.val_every == 0 or end:
                    metrics = self.run_validation()
                    if metrics:
                        bar.write(f"step {self.step}: " + ", ".join(
                            f"{k[4:]}={v:.3f}" for k, v in metrics.items() if "accuracy" in k or k == "val/f1"))
                if self.step % s.checkpoint_every == 0 or end:
                    self.save(LAST)
                if out_of_time:
                    bar.write(f"max_minutes={s.max_minutes} reached at step {self.step}")
                    break
        finally:
            batches.close()
            bar.close()
            self.logger.close()
        best = broadcast_from_main(self.best if self.best is not None else float("nan"), self.context)
        return float(best)

    def log_training(self, terms: dict[str, float]) -> None:
        scalars = {f"loss/{name.removeprefix('loss_')}": value for name, value in terms.items()}
        scalars["train/lr"] = self.optimizer.param_groups[0]["lr"]
        self.logger.scalars(scalars, self.step)
