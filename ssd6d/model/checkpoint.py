"""SSD-6D checkpoint files: the network's weights with everything needed to rebuild and use it, objects included;
written, read, and found by name. The network is built by ``ssd6d.model.ssd6d.build_ssd6d``, the objects' entries
made by ``ssd6d.model.objects``, shipping copies by ``ssd6d.model.export``.

A checkpoint is one ``torch.save`` file (read back with ``weights_only=True``: plain containers and tensors)::

    format        "ssd6d-checkpoint", version 2 (version 1 files are still read: they have no ``objects``)
    model_config  the arguments of ``build_ssd6d`` (backbone, num_classes, num_views, num_inplanes,
                  image_size, freeze_backbone, trainable_stages, aspect_ratios, scales): the architecture,
                  no weights source (files written before trainable_stages existed read as 0)
    state_dict    the network's weights; float32 as trained, float16 in a file made by ``ssd6d.model.export``
                  with ``fp16`` (loading casts every floating tensor back to float32)
    meta          what the labels mean and which images the network saw: obj_ids (class c is
                  obj_ids[c - 1]), view_level, hemisphere, inplane_min_deg, inplane_max_deg,
                  inplane_step_deg, image_size (network input S), K (3x3 list) of the rendered training
                  images at width x height pixels (resized to S x S before the network; scale K by
                  S / width, S / height for network pixels), dataset_root, and step (set from ``step``)
    objects       (version 2) the objects of meta's obj_ids, so detection and refinement need no dataset: a
                  list in obj_ids order of one dict per object (``ssd6d.model.objects.object_entries``), or None when the writer
                  had none (then, as for version 1 files, the meshes come from ``dataset_root``)::

                      obj_id                 int
                      name                   str (``object_name``: LM / LM-O names of ids 1..15, "obj_<id>")
                      vertices               (V, 3) float32 metres
                      faces                  (F, 3) int32
                      vertex_colors          (V, 4) uint8 RGBA, or None for a mesh without colours
                      source_faces           int, the mesh's face count before decimation (== F when kept)
                      diameter               float metres            (the models_info.json entry, in metres,
                      bbox_min, bbox_size    (3,) float64 metres      of the full mesh: see
                      symmetries_discrete    (S, 4, 4) float64        ``ssd6d.data.bop.ObjectModel``)
                      symmetries_continuous  list of {"axis": (3,) float64, "offset": (3,) float64 metres}

                  Meshes over ``max_faces`` faces are decimated (``decimate_mesh``: quadric decimation).
    step          training steps done
    optimizer, scheduler, extra   training state for resuming (None when not saved; None in exported files)

Files are written to a temporary name in the same folder and renamed, so a reader never sees half a file.

Named checkpoints: ``resolve_checkpoint("lmo")`` is ``ssd6d/assets/checkpoints/lmo.pt``, a checkpoint shipped
in the package (every ``<name>.pt`` there is a name); a path to an existing file is used as it is.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ssd6d.data.bop import ObjectModel
from ssd6d.geometry.views import ViewConfig
from ssd6d.io import atomic_path
from ssd6d.model.objects import check_entries, object_entries
from ssd6d.model.ssd6d import SSD6D, build_ssd6d

FORMAT, VERSION = "ssd6d-checkpoint", 2
READABLE_VERSIONS = (1, 2)
META_KEYS = ("obj_ids", *ViewConfig.META_KEYS, "image_size", "K", "width", "height", "dataset_root")
ARCHITECTURE_KEYS = ("backbone", "num_classes", "num_views", "num_inplanes", "image_size", "freeze_backbone",
                     "trainable_stages", "aspect_ratios", "scales", "head_channels", "box_pose", "box_pose_crop",
                     "box_pose_per_class", "box_refine", "box_inplane_per_view", "box_refine_frame",
                     "box_refine_features", "ssd_pose")
# architecture keys added after version 1 files were first written, with the value older files mean
ARCHITECTURE_DEFAULTS = {"trainable_stages": 0, "head_channels": 0, "box_pose": None, "box_pose_crop": 96,
                         "box_pose_per_class": False, "box_refine": False, "box_inplane_per_view": False,
                         "box_refine_frame": "box", "box_refine_features": "shared", "ssd_pose": True}
# the checkpoints shipped in the package: <name>.pt
SHIPPED_CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "assets" / "checkpoints"


def complete_model_config(model_config: dict) -> dict:
    """``model_config`` with ``ARCHITECTURE_DEFAULTS`` for the keys it lacks (a file written before they
    existed): compare two configs through this, ``build_ssd6d`` already applies the same defaults."""
    return {**ARCHITECTURE_DEFAULTS, **model_config}


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


# ----------------------------------------------------------------------------------------------
# Writing and reading


def save_checkpoint(
    path: str | Path,
    model: nn.Module,
    model_config: dict,
    meta: dict,
    optimizer: torch.optim.Optimizer | None = None,
    step: int = 0,
    scheduler: Any = None,
    extra: dict | None = None,
    objects: Mapping[int, ObjectModel] | Sequence[dict] | None = None,
) -> Path:
    """Write ``model`` (an SSD6D, or a DistributedDataParallel around one) atomically to ``path``.

    ``model_config``: the ``build_ssd6d`` arguments it was built with (without ``pretrained``);
    ``meta``: see the module docstring (``META_KEYS`` are required); ``objects``: the object models
    (``{obj_id: ObjectModel}``, converted with ``object_entries``' defaults) or entries made once by
    ``object_entries``, covering meta's obj_ids (None: a checkpoint that needs its dataset). Returns
    ``path``."""
    missing = [key for key in META_KEYS if key not in meta]
    if missing:
        raise ValueError(f"checkpoint meta lacks {missing} (expected keys {list(META_KEYS)})")
    unknown = sorted(set(model_config) - set(ARCHITECTURE_KEYS))
    if unknown:
        raise ValueError(f"model_config keys {unknown} are not architecture arguments {list(ARCHITECTURE_KEYS)}")
    if isinstance(objects, Mapping):
        objects = object_entries(objects, meta["obj_ids"])
    elif objects is not None:
        objects = check_entries(objects, meta["obj_ids"], f"objects for {path}")
    return write_payload(path, {
        "format": FORMAT,
        "version": VERSION,
        "model_config": dict(model_config),
        "state_dict": _unwrap(model).state_dict(),
        "meta": dict(meta, step=int(step)),
        "objects": objects,
        "step": int(step),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "extra": extra,
    })


def write_payload(path: str | Path, payload: dict) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(payload, tmp)
    return path


def check_checkpoint_file(path: Path) -> None:
    """FileNotFoundError unless ``path`` is a file; a folder is named as one, with the run's checkpoints in it."""
    if path.is_dir():
        inside = sorted(str(p) for p in path.glob("checkpoints/*.pt")) or sorted(str(p) for p in path.glob("*.pt"))
        hint = f"; it holds {', '.join(inside)}" if inside else ""
        raise IsADirectoryError(f"checkpoint {path} is a folder, not a checkpoint file{hint}")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """The raw checkpoint dict (see the module docstring), validated; a version 1 file reads with
    ``objects`` None. Raises FileNotFoundError or ValueError."""
    path = Path(path)
    check_checkpoint_file(path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # truncated file, not a torch file, foreign pickle
        raise ValueError(f"{path} is not a readable ssd6d checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not an ssd6d checkpoint (no format={FORMAT!r} entry)")
    if payload.get("version") not in READABLE_VERSIONS:
        raise ValueError(f"{path}: checkpoint version {payload.get('version')} is not supported "
                         f"(expected one of {list(READABLE_VERSIONS)})")
    payload.setdefault("objects", None)
    if payload["objects"] is not None:
        payload["objects"] = check_entries(payload["objects"], payload["meta"]["obj_ids"], str(path))
    return payload


def model_from_checkpoint(
    payload: dict, map_location: str | torch.device = "cpu", where: str = "checkpoint"
) -> SSD6D:
    """The network of a ``read_checkpoint`` dict, float32 weights loaded, in eval mode on ``map_location``."""
    model = build_ssd6d(**payload["model_config"], pretrained=False)
    state = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
    try:
        model.load_state_dict(state)
    except RuntimeError as err:
        raise ValueError(f"{where}: weights do not fit the saved model_config ({err})") from err
    return model.to(map_location).eval()


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> tuple[SSD6D, dict]:
    """Rebuild the network saved in ``path`` (weights loaded as float32, no download) in eval mode.

    Returns ``(model, meta)``; ``meta`` as in the module docstring, with ``step``. The objects: read the
    file with ``read_checkpoint`` and use ``models_for_checkpoint``."""
    payload = read_checkpoint(path, map_location)
    return model_from_checkpoint(payload, map_location, str(path)), payload["meta"]


# ----------------------------------------------------------------------------------------------
# Named (shipped) checkpoints


def shipped_checkpoints(folder: str | Path | None = None) -> dict[str, Path]:
    """``{name: path}`` of the checkpoints shipped in the package (``folder``, default
    ``SHIPPED_CHECKPOINT_DIR``: every ``<name>.pt`` in it)."""
    folder = Path(SHIPPED_CHECKPOINT_DIR if folder is None else folder)
    if not folder.is_dir():
        return {}
    return {p.stem: p for p in sorted(folder.glob("*.pt")) if p.is_file()}


def resolve_checkpoint(name_or_path: str | Path, base_dir: str | Path | None = None,
                       folder: str | Path | None = None) -> Path:
    """The checkpoint file meant by ``name_or_path``: an existing file (relative paths from ``base_dir``,
    default the working directory) as it is, else the shipped checkpoint of that name (``shipped_checkpoints``
    of ``folder``). Raises FileNotFoundError for a missing path (a value with a folder separator or a
    suffix) and ValueError for an unknown name, both listing the names that are shipped, and
    IsADirectoryError for a folder."""
    text = str(name_or_path)
    path = Path(text).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    if path.is_file():
        return path
    shipped = shipped_checkpoints(folder)
    if text in shipped:
        return shipped[text]
    if path.is_dir():
        check_checkpoint_file(path)
    folder = Path(SHIPPED_CHECKPOINT_DIR if folder is None else folder)
    names = ", ".join(sorted(shipped)) or f"none ({folder} holds no .pt file)"
    if "/" in text or os.sep in text or Path(text).suffix:
        raise FileNotFoundError(f"checkpoint {path} does not exist (shipped checkpoint names: {names})")
    raise ValueError(f"checkpoint {text!r} is neither a file nor the name of a shipped checkpoint; "
                     f"available names: {names}")


def checkpoint_sizes(payload: dict) -> dict[str, int]:
    """Bytes of a checkpoint's tensors: ``weights`` (state_dict) and ``objects`` (meshes and entries)."""
    def nbytes(value: Any) -> int:
        if isinstance(value, torch.Tensor):
            return value.numel() * value.element_size()
        if isinstance(value, dict):
            return sum(map(nbytes, value.values()))
        if isinstance(value, (list, tuple)):
            return sum(map(nbytes, value))
        return 0

    return {"weights": nbytes(payload["state_dict"]), "objects": nbytes(payload.get("objects"))}
