"""Resuming a run from a checkpoint: what it restores and what the configuration now decides.

A resumed run keeps the weights, the optimiser's state (Adam's moments and step counts) and the best score, and
applies what is configured now: the optimiser's hyperparameters (lr, weight decay, ...) and the schedule,
replayed from step 0 to k, so the lr at step k is the configured schedule's. Every change is returned as a line
(``optimizer lr 0.001 -> 0.0005``) for the trainer to print; a changed ``monitor`` starts the best score over.
What must not change is checked by ``ssd6d.training.checkpoints.check_resumable``.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import torch

from ssd6d.training.checkpoints import setting_changes

# (path, step) of a checkpoint to resume from
Resumable = tuple[Path, int]
# torch warns when a schedule steps before the optimiser; replaying one on resume does so on purpose
_SCHEDULE_BEFORE_OPTIMIZER = re.escape("Detected call of `lr_scheduler.step()` before `optimizer.step()`")
# scheduler state_dict entries that are not settings: the position, and the lrs the optimiser gives
_SCHEDULE_STATE_KEYS = {"last_epoch", "base_lrs", "verbose"}


def resume_advice(resumable: Resumable | None) -> str:
    if resumable is None:
        return ("no checkpoint holds weights from before the divergence: start over with a lower "
                "optim.optimizer.lr or check the data")
    path, step = resumable
    return (f"the newest checkpoint to resume from is {path} (step {step}): resume={path} with a lower "
            "optim.optimizer.lr, or check the data")


def restore_optimizer_state(optimizer: torch.optim.Optimizer, saved: dict | None) -> list[str]:
    """Load the optimiser's state ``saved``, keep the configured hyperparameters; returns the changed ones."""
    configured = [{k: v for k, v in group.items() if k != "params"} for group in optimizer.param_groups]
    if saved is None:
        return ["the checkpoint has no optimizer state: it starts afresh"]
    optimizer.load_state_dict(saved)  # its param_groups bring the checkpoint's hyperparameters
    for group, settings in zip(optimizer.param_groups, configured):
        params = group["params"]
        group.clear()
        group.update(settings, params=params)
    return optimizer_changes(saved["param_groups"], configured)


def replay_schedule(scheduler, saved: dict | None, step: int) -> list[str]:
    """Step the configured (fresh) schedule to ``step``: the lr a run configured so from the start would
    have there, whatever the checkpoint's schedule was. Returns what changed."""
    if scheduler is None:
        return [] if saved is None else ["the checkpoint's scheduler is dropped: the lr stays constant"]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_SCHEDULE_BEFORE_OPTIMIZER)
        for _ in range(step):
            scheduler.step()
    name = type(scheduler).__name__
    if saved is None:
        return [f"scheduler {name} added, at step {step} of its schedule"]
    changes = setting_changes(schedule_settings(saved), schedule_settings(scheduler.state_dict()))
    return [f"scheduler {key} {old!r} -> {new!r}" for key, old, new in changes]


def restore_best(extra: dict, monitor: str, monitor_mode: str) -> tuple[float | None, list[str]]:
    """The checkpoint's best score (its ``extra``), unless it was measured by another ``monitor``: then it
    starts over (None). Returns ``(best, changes)``."""
    configured = {"monitor": monitor, "monitor_mode": monitor_mode}
    changes = setting_changes({key: extra.get(key, value) for key, value in configured.items()}, configured)
    best = None if changes else extra.get("best")
    return best, [f"train.{key} {old!r} -> {new!r}: the best score starts over" for key, old, new in changes]


def schedule_settings(state: dict) -> dict:
    """A scheduler state_dict's settings (T_max, eta_min, gamma, ...), without its position and private state."""
    return {k: v for k, v in state.items() if not k.startswith("_") and k not in _SCHEDULE_STATE_KEYS}


def base_hyperparameters(group: dict) -> dict:
    """An optimiser param group's settings, with the lr the run was configured with (a scheduler keeps it
    as ``initial_lr`` and moves ``lr`` along its schedule)."""
    settings = {k: v for k, v in group.items() if k not in ("params", "initial_lr")}
    return dict(settings, lr=group.get("initial_lr", group["lr"]))


def optimizer_changes(saved_groups: list[dict], configured_groups: list[dict]) -> list[str]:
    """``optimizer lr 0.001 -> 0.0005`` for each hyperparameter both sides have that differs."""
    changes = []
    for index, (saved, configured) in enumerate(zip(saved_groups, configured_groups)):
        where = "optimizer" if len(configured_groups) == 1 else f"optimizer group {index}"
        saved, configured = base_hyperparameters(saved), base_hyperparameters(configured)
        common = saved.keys() & configured.keys()  # a key only one torch version knows is no change
        changes += [f"{where} {key} {old!r} -> {new!r}" for key, old, new in
                    setting_changes({k: saved[k] for k in common}, {k: configured[k] for k in common})]
    return changes
