"""SSD-6D checkpoints: the network's weights with everything needed to rebuild and use it.

A checkpoint is one ``torch.save`` file (read back with ``weights_only=True``: plain containers and tensors)::

    format        "ssd6d-checkpoint", version 1
    model_config  the arguments of ``build_ssd6d`` (backbone, num_classes, num_views, num_inplanes,
                  image_size, freeze_backbone, trainable_stages, aspect_ratios, scales): the architecture,
                  no weights source (files written before trainable_stages existed read as 0)
    state_dict    the network's weights
    meta          what the labels mean and which images the network saw: obj_ids (class c is
                  obj_ids[c - 1]), view_level, hemisphere, inplane_min_deg, inplane_max_deg,
                  inplane_step_deg, image_size (network input S), K (3x3 list) of the rendered training
                  images at width x height pixels (resized to S x S before the network; scale K by
                  S / width, S / height for network pixels), dataset_root, and step (set from ``step``)
    step          training steps done
    optimizer, scheduler, extra   training state for resuming (None when not saved)

Files are written to a temporary name in the same folder and renamed, so a reader never sees half a file.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ssd6d.model.backbone import BACKBONES, build_backbone
from ssd6d.model.ssd6d import SSD6D

FORMAT, VERSION = "ssd6d-checkpoint", 1
META_KEYS = ("obj_ids", "view_level", "hemisphere", "inplane_min_deg", "inplane_max_deg", "inplane_step_deg",
             "image_size", "K", "width", "height", "dataset_root")
ARCHITECTURE_KEYS = ("backbone", "num_classes", "num_views", "num_inplanes", "image_size", "freeze_backbone",
                     "trainable_stages", "aspect_ratios", "scales", "head_channels")
# architecture keys added after version 1 files were first written, with the value older files mean
ARCHITECTURE_DEFAULTS = {"trainable_stages": 0, "head_channels": 0}


def complete_model_config(model_config: dict) -> dict:
    """``model_config`` with ``ARCHITECTURE_DEFAULTS`` for the keys it lacks (a file written before they
    existed): compare two configs through this, ``build_ssd6d`` already applies the same defaults."""
    return {**ARCHITECTURE_DEFAULTS, **model_config}


def build_ssd6d(
    backbone: str,
    num_classes: int,
    num_views: int,
    num_inplanes: int,
    image_size: int,
    pretrained: bool | str | Path = False,
    freeze_backbone: bool = False,
    aspect_ratios: list[list[float]] | None = None,
    scales: list[float] | None = None,
    trainable_stages: int = 0,
    head_channels: int = 0,
) -> SSD6D:
    """An SSD6D network on backbone ``backbone`` (a name of ``ssd6d.model.BACKBONES``) for square
    ``image_size`` inputs. ``pretrained`` / ``freeze_backbone`` / ``trainable_stages`` (the last stages of a
    frozen backbone that still train) go to ``build_backbone``; the small timm
    backbones take ``image_size`` as their default size, InceptionV4 keeps 299 as its default (give
    ``image_size`` to ``priors`` explicitly); ``head_channels`` as in ``SSD6D``. Raises ValueError for an
    input too small for the backbone."""
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; expected one of {sorted(BACKBONES)}")
    kwargs = {} if backbone == "inception_v4" else {"default_image_size": image_size}
    net = build_backbone(
        backbone, pretrained=pretrained, freeze=freeze_backbone, trainable_stages=trainable_stages, **kwargs
    )
    net.feature_sizes(image_size)  # raises when the maps would vanish
    return SSD6D(net, num_classes, num_views, num_inplanes, aspect_ratios, scales, head_channels)


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    model_config: dict,
    meta: dict,
    optimizer: torch.optim.Optimizer | None = None,
    step: int = 0,
    scheduler: Any = None,
    extra: dict | None = None,
) -> Path:
    """Write ``model`` (an SSD6D, or a DistributedDataParallel around one) atomically to ``path``.

    ``model_config``: the ``build_ssd6d`` arguments it was built with (without ``pretrained``);
    ``meta``: see the module docstring (``META_KEYS`` are required). Returns ``path``."""
    missing = [key for key in META_KEYS if key not in meta]
    if missing:
        raise ValueError(f"checkpoint meta lacks {missing} (expected keys {list(META_KEYS)})")
    unknown = sorted(set(model_config) - set(ARCHITECTURE_KEYS))
    if unknown:
        raise ValueError(f"model_config keys {unknown} are not architecture arguments {list(ARCHITECTURE_KEYS)}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": VERSION,
        "model_config": dict(model_config),
        "state_dict": _unwrap(model).state_dict(),
        "meta": dict(meta, step=int(step)),
        "step": int(step),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "extra": extra,
    }
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """The raw checkpoint dict (see the module docstring), validated. Raises FileNotFoundError or ValueError."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated file, not a torch file, foreign pickle
        raise ValueError(f"{path} is not a readable ssd6d checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not an ssd6d checkpoint (no format={FORMAT!r} entry)")
    if payload.get("version") != VERSION:
        raise ValueError(f"{path}: checkpoint version {payload.get('version')} is not supported (expected {VERSION})")
    return payload


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> tuple[SSD6D, dict]:
    """Rebuild the network saved in ``path`` (weights loaded, no download) in eval mode.

    Returns ``(model, meta)``; ``meta`` as in the module docstring, with ``step``."""
    payload = read_checkpoint(path, map_location)
    model = build_ssd6d(**payload["model_config"], pretrained=False)
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as err:
        raise ValueError(f"{path}: weights do not fit the saved model_config ({err})") from err
    return model.to(map_location).eval(), payload["meta"]
