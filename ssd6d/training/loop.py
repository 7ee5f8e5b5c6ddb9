"""The training loop: augment on the device, SSD-6D loss, optimiser step; logging, validation, checkpoints.

``step`` counts optimiser steps done; a checkpoint saved at step k resumes with step k + 1, with the
optimiser and schedule states restored (composed batches continue at step k + 1; a DataLoader restarts at the
epoch containing step k).
Every ``log_every`` steps the loss terms (averaged over ranks) and the learning rate go to TensorBoard;
every ``val_every`` steps and at the end rank 0 validates (``ssd6d.training.validation``) and keeps the
best checkpoint by ``monitor``; ``last.pt`` is written every ``checkpoint_every`` steps and at the end.
A non-finite loss on any rank stops every rank at that step with ``NonFiniteLossError``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from ssd6d.model.checkpoint import complete_model_config, read_checkpoint, save_checkpoint
from ssd6d.training.batches import TrainingBatch
from ssd6d.training.checkpoints import BEST, CHECKPOINT_DIR, LAST
from ssd6d.training.distributed import (
    DistributedContext,
    any_rank,
    average_across_ranks,
    broadcast_from_main,
    unwrap_model,
)
from ssd6d.training.run_logger import RunLogger
from ssd6d.training.validation import validate


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN or infinite; the message names the step and every loss term."""

    def __init__(self, step: int, losses: dict[str, float]):
        terms = ", ".join(f"{name}={value:.4g}" for name, value in losses.items())
        super().__init__(f"non-finite loss at step {step}: {terms}; training stopped (lower optim.lr, "
                         "check the data, or resume from the last checkpoint)")
        self.step, self.losses = step, losses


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
    pass) and writes ``run_dir/tensorboard`` and ``run_dir/checkpoints``."""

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
    ):
        self.model, self.loss_fn, self.optimizer, self.scheduler = model, loss_fn, optimizer, scheduler
        self.augment = augment.to(context.device)
        self.train_batches, self.val_loader, self.priors = train_batches, val_loader, priors
        self.context, self.settings = context, settings
        self.model_config, self.meta = model_config, meta
        self.objects = objects  # the meshes and models_info every checkpoint carries (checkpoint.object_entries)
        self.checkpoint_dir = Path(run_dir) / CHECKPOINT_DIR
        self.logger = RunLogger(Path(run_dir) / "tensorboard", enabled=context.is_main)
        self.step = 0
        self.best: float | None = None
        self._val_batches: list[TrainingBatch] | None = None

    # ---- state

    def restore(self, path: str | Path) -> None:
        """Continue from checkpoint ``path``: weights, optimiser, schedule, step and best score."""
        payload = read_checkpoint(path, map_location=self.context.device)
        if complete_model_config(payload["model_config"]) != complete_model_config(self.model_config):
            raise ValueError(f"resume={path}: its model {payload['model_config']} differs from the configured "
                             f"{self.model_config}")
        if payload["meta"]["obj_ids"] != self.meta["obj_ids"]:
            raise ValueError(f"resume={path}: trained on objects {payload['meta']['obj_ids']}, configured "
                             f"{self.meta['obj_ids']}")
        unwrap_model(self.model).load_state_dict(payload["state_dict"])
        if payload["optimizer"] is not None:
            self.optimizer.load_state_dict(payload["optimizer"])
        if self.scheduler is not None and payload["scheduler"] is not None:
            self.scheduler.load_state_dict(payload["scheduler"])
        self.step = payload["step"]
        self.best = (payload["extra"] or {}).get("best")

    def save(self, name: str) -> None:
        if self.context.is_main:
            save_checkpoint(self.checkpoint_dir / name, self.model, self.model_config, self.meta, self.optimizer,
                            self.step, self.scheduler, extra=dict(best=self.best, monitor=self.settings.monitor),
                            objects=self.objects)

    # ---- steps

    def train_step(self, batch: TrainingBatch) -> dict[str, float]:
        """One optimiser step; returns the loss terms averaged over ranks."""
        batch = batch.to(self.context.device)
        with torch.no_grad():
            images = self.augment(batch.images)
        losses = self.loss_fn(self.model(images), batch.targets)
        names = [name for name in losses if name != "num_pos"]
        values = average_across_ranks(torch.stack([losses[n].detach().float() for n in names]), self.context)
        terms = dict(zip(names, values.tolist()))
        if not all(math.isfinite(v) for v in terms.values()):
            raise NonFiniteLossError(self.step + 1, terms)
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
