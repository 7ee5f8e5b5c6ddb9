"""SSD-6D checkpoints: the network's weights with everything needed to rebuild and use it, objects included.

A checkpoint is one ``torch.save`` file (read back with ``weights_only=True``: plain containers and tensors)::

    format        "ssd6d-checkpoint", version 2 (version 1 files are still read: they have no ``objects``)
    model_config  the arguments of ``build_ssd6d`` (backbone, num_classes, num_views, num_inplanes,
                  image_size, freeze_backbone, trainable_stages, aspect_ratios, scales): the architecture,
                  no weights source (files written before trainable_stages existed read as 0)
    state_dict    the network's weights; float32 as trained, float16 in a file made by ``export_checkpoint``
                  with ``fp16`` (loading casts every floating tensor back to float32)
    meta          what the labels mean and which images the network saw: obj_ids (class c is
                  obj_ids[c - 1]), view_level, hemisphere, inplane_min_deg, inplane_max_deg,
                  inplane_step_deg, image_size (network input S), K (3x3 list) of the rendered training
                  images at width x height pixels (resized to S x S before the network; scale K by
                  S / width, S / height for network pixels), dataset_root, and step (set from ``step``)
    objects       (version 2) the objects of meta's obj_ids, so detection and refinement need no dataset: a
                  list in obj_ids order of one dict per object (``object_entries``), or None when the writer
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

import numpy as np
import torch
import trimesh
from torch import nn

from ssd6d.data.bop import ObjectModel, load_models
from ssd6d.geometry.views import ViewConfig
from ssd6d.io import atomic_path
from ssd6d.model.backbone import BACKBONES, build_backbone
from ssd6d.model.ssd6d import SSD6D

FORMAT, VERSION = "ssd6d-checkpoint", 2
READABLE_VERSIONS = (1, 2)
META_KEYS = ("obj_ids", *ViewConfig.META_KEYS, "image_size", "K", "width", "height", "dataset_root")
ARCHITECTURE_KEYS = ("backbone", "num_classes", "num_views", "num_inplanes", "image_size", "freeze_backbone",
                     "trainable_stages", "aspect_ratios", "scales", "head_channels", "box_pose", "box_pose_crop",
                     "box_pose_per_class")
# architecture keys added after version 1 files were first written, with the value older files mean
ARCHITECTURE_DEFAULTS = {"trainable_stages": 0, "head_channels": 0, "box_pose": None, "box_pose_crop": 96,
                         "box_pose_per_class": False}
OBJECT_KEYS = ("obj_id", "name", "vertices", "faces", "vertex_colors", "source_faces", "diameter", "bbox_min",
               "bbox_size", "symmetries_discrete", "symmetries_continuous")
# Meshes above this many faces are decimated when stored. The 8 LM-O meshes (11.7k..45.7k faces, 4.3 MB in
# all as float32 / int32 / uint8) stay whole; a dense scan (e.g. 500k faces) shrinks to about 1 MB.
DEFAULT_MAX_FACES = 50_000
# BOP LM / LM-O object ids and their names
LINEMOD_NAMES = {1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
                 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone"}
# the checkpoints shipped in the package: <name>.pt
SHIPPED_CHECKPOINT_DIR = Path(__file__).resolve().parent.parent / "assets" / "checkpoints"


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
    box_pose: str | None = None,
    box_pose_crop: int = 96,
    box_pose_per_class: bool = False,
) -> SSD6D:
    """An SSD6D network on backbone ``backbone`` (a name of ``ssd6d.model.BACKBONES``) for square
    ``image_size`` inputs. ``pretrained`` / ``freeze_backbone`` / ``trainable_stages`` (the last stages of a
    frozen backbone that still train) go to ``build_backbone``; the small timm
    backbones take ``image_size`` as their default size, InceptionV4 keeps 299 as its default (give
    ``image_size`` to ``priors`` explicitly); ``head_channels``, ``box_pose``, ``box_pose_crop`` and
    ``box_pose_per_class`` as in ``SSD6D``. Raises ValueError for an input too small for the backbone."""
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; expected one of {sorted(BACKBONES)}")
    kwargs = {} if backbone == "inception_v4" else {"default_image_size": image_size}
    net = build_backbone(
        backbone, pretrained=pretrained, freeze=freeze_backbone, trainable_stages=trainable_stages, **kwargs
    )
    net.feature_sizes(image_size)  # raises when the maps would vanish
    return SSD6D(net, num_classes, num_views, num_inplanes, aspect_ratios, scales, head_channels, box_pose,
                 box_pose_crop, box_pose_per_class)


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def object_name(obj_id: int) -> str:
    """The name of BOP object ``obj_id``: LM / LM-O's (1 ape .. 15 phone), "obj_<id>" for other ids."""
    return LINEMOD_NAMES.get(int(obj_id), f"obj_{int(obj_id)}")


# ----------------------------------------------------------------------------------------------
# Objects: meshes and models_info entries as plain tensors


def decimate_mesh(
    vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None, max_faces: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """At most ``max_faces`` faces of a mesh: trimesh's quadric decimation (the fast-simplification package);
    each new vertex takes the colour of the nearest original vertex. A mesh within the budget comes back
    unchanged.

    vertices: (V, 3) metres; faces: (F, 3); colors: (V, C) uint8 or None. Returns the same three (float64,
    int64, uint8). Raises ValueError for a budget below 4 faces."""
    from scipy.spatial import cKDTree

    vertices, faces = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    if max_faces < 4:
        raise ValueError(f"max_faces must be at least 4, got {max_faces}")
    if len(faces) <= max_faces:
        return vertices, faces, colors
    simple = trimesh.Trimesh(vertices, faces, process=False).simplify_quadric_decimation(face_count=max_faces)
    new_vertices, new_faces = np.asarray(simple.vertices, np.float64), np.asarray(simple.faces, np.int64)
    new_colors = None if colors is None else np.asarray(colors)[cKDTree(vertices).query(new_vertices)[1]]
    return new_vertices, new_faces, new_colors


def _vertex_colors(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """(V, 4) uint8 RGBA vertex colours of a mesh (a texture sampled at the vertices); None without any."""
    kind = mesh.visual.kind
    if kind is None:
        return None
    visual = mesh.visual.to_color() if kind == "texture" else mesh.visual
    colors = np.asarray(visual.vertex_colors, dtype=np.uint8)
    if colors.shape != (len(mesh.vertices), 4):
        raise ValueError(f"vertex colours of shape {colors.shape}, expected ({len(mesh.vertices)}, 4)")
    return colors


def object_entry(
    model: ObjectModel, name: str | None = None, max_faces: int | None = DEFAULT_MAX_FACES
) -> dict:
    """The checkpoint entry (module docstring) of one object; ``name`` defaults to ``object_name``,
    ``max_faces`` (None = keep every face) bounds the stored mesh."""
    mesh = model.mesh
    colors = _vertex_colors(mesh)
    vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    if max_faces is not None:
        vertices, faces, colors = decimate_mesh(vertices, faces, colors, max_faces)
    return {
        "obj_id": int(model.obj_id),
        "name": str(name if name is not None else object_name(model.obj_id)),
        "vertices": torch.from_numpy(vertices.astype(np.float32)),
        "faces": torch.from_numpy(faces.astype(np.int32)),
        "vertex_colors": None if colors is None else torch.from_numpy(np.ascontiguousarray(colors, np.uint8)),
        "source_faces": len(mesh.faces),
        "diameter": float(model.diameter),
        "bbox_min": torch.as_tensor(np.asarray(model.bbox_min, np.float64)),
        "bbox_size": torch.as_tensor(np.asarray(model.bbox_size, np.float64)),
        "symmetries_discrete": torch.as_tensor(
            np.asarray(model.symmetries_discrete, np.float64).reshape(-1, 4, 4)
        ),
        "symmetries_continuous": [
            {"axis": torch.as_tensor(np.asarray(s["axis"], np.float64)),
             "offset": torch.as_tensor(np.asarray(s["offset"], np.float64))}
            for s in model.symmetries_continuous
        ],
    }


def object_entries(
    models: Mapping[int, ObjectModel],
    obj_ids: Sequence[int] | None = None,
    names: Mapping[int, str] | None = None,
    max_faces: int | None = DEFAULT_MAX_FACES,
) -> list[dict]:
    """Checkpoint entries of ``models`` (``obj_ids``' order, default sorted ids); ``names`` override
    ``object_name``. Compute them once and pass them to every ``save_checkpoint``. KeyError for a missing
    id."""
    ids = sorted(models) if obj_ids is None else [int(i) for i in obj_ids]
    missing = [i for i in ids if i not in models]
    if missing:
        raise KeyError(f"no object model for ids {missing} (have {sorted(models)})")
    return [object_entry(models[i], (names or {}).get(i), max_faces) for i in ids]


def _check_entries(entries: Any, obj_ids: Sequence[int], where: str) -> list[dict]:
    """``entries`` validated against the format (module docstring) and ordered like ``obj_ids``."""
    if not isinstance(entries, (list, tuple)) or not all(isinstance(e, dict) for e in entries):
        raise ValueError(f"{where}: objects must be a list of dicts, got {type(entries).__name__}")
    by_id = {}
    for entry in entries:
        lacking = [key for key in OBJECT_KEYS if key not in entry]
        if lacking:
            raise ValueError(f"{where}: object entry {entry.get('obj_id')} lacks {lacking}")
        v, f, c = entry["vertices"], entry["faces"], entry["vertex_colors"]
        shapes_ok = (
            isinstance(v, torch.Tensor) and v.ndim == 2 and v.shape[1] == 3 and v.is_floating_point()
            and isinstance(f, torch.Tensor) and f.ndim == 2 and f.shape[1] == 3 and len(f) > 0
            and not f.is_floating_point() and int(f.min()) >= 0 and int(f.max()) < len(v)
            and (c is None or (isinstance(c, torch.Tensor) and c.dtype == torch.uint8
                               and c.shape == (len(v), 4)))
        )
        if not shapes_ok:
            raise ValueError(f"{where}: object {entry['obj_id']}: expected vertices (V, 3) float, faces "
                             f"(F, 3) int indexing them, vertex_colors (V, 4) uint8 or None")
        by_id[int(entry["obj_id"])] = entry
    missing = [i for i in obj_ids if i not in by_id]
    if missing:
        raise ValueError(f"{where}: no object entry for obj_ids {missing} (entries for {sorted(by_id)})")
    return [by_id[int(i)] for i in obj_ids]


def model_from_entry(entry: dict) -> ObjectModel:
    """The ObjectModel (mesh in metres, float64 vertices, vertex colours) of a checkpoint object entry."""
    colors = entry["vertex_colors"]
    mesh = trimesh.Trimesh(
        vertices=entry["vertices"].double().numpy(),
        faces=entry["faces"].long().numpy(),
        vertex_colors=None if colors is None else colors.numpy(),
        process=False,
    )
    return ObjectModel(
        obj_id=int(entry["obj_id"]),
        mesh=mesh,
        diameter=float(entry["diameter"]),
        bbox_min=entry["bbox_min"].double().numpy(),
        bbox_size=entry["bbox_size"].double().numpy(),
        symmetries_discrete=entry["symmetries_discrete"].double().numpy().reshape(-1, 4, 4),
        symmetries_continuous=tuple(
            {"axis": s["axis"].double().numpy(), "offset": s["offset"].double().numpy()}
            for s in entry["symmetries_continuous"]
        ),
    )


def checkpoint_models(payload: dict) -> dict[int, ObjectModel] | None:
    """``{obj_id: ObjectModel}`` of a checkpoint's objects (meta's obj_ids), None when it carries none."""
    if payload.get("objects") is None:
        return None
    return {model.obj_id: model for model in map(model_from_entry, payload["objects"])}


def checkpoint_object_names(payload: dict) -> dict[int, str]:
    """``{obj_id: name}`` of a checkpoint's objects; ``object_name`` for a file without objects."""
    if payload.get("objects") is None:
        return {int(i): object_name(i) for i in payload["meta"]["obj_ids"]}
    return {int(e["obj_id"]): str(e["name"]) for e in payload["objects"]}


def models_for_checkpoint(payload: dict, dataset_root=None, models_subdir: str = "models",
                          where: str = "checkpoint") -> dict[int, ObjectModel]:
    """The object models to detect with: from ``dataset_root/models_subdir`` when ``dataset_root`` is given,
    else the checkpoint's own objects, else (a file without objects) its meta ``dataset_root``.
    Raises FileNotFoundError naming the checkpoint when that dataset is not there."""
    obj_ids = payload["meta"]["obj_ids"]
    if dataset_root is None:
        models = checkpoint_models(payload)
        if models is not None:
            return models
        dataset_root = payload["meta"]["dataset_root"]
        if not (Path(dataset_root) / models_subdir / "models_info.json").is_file():
            raise FileNotFoundError(
                f"{where} carries no object models (written before checkpoint format 2 or without objects) "
                f"and its training dataset {Path(dataset_root) / models_subdir} is not here: give "
                f"dataset_root=<BOP dataset with the models>, or add them with python -m ssd6d.model.export "
                f"--dataset-root"
            )
    return load_models(Path(dataset_root), models_subdir, obj_ids)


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
        objects = _check_entries(objects, meta["obj_ids"], f"objects for {path}")
    return _write(path, {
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


def _write(path: str | Path, payload: dict) -> Path:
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
        payload["objects"] = _check_entries(payload["objects"], payload["meta"]["obj_ids"], str(path))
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
# Named (shipped) checkpoints and export for shipping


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


def export_checkpoint(
    source: str | Path,
    target: str | Path,
    fp16: bool = False,
    dataset_root: str | Path | None = None,
    models_subdir: str = "models",
    max_faces: int | None = DEFAULT_MAX_FACES,
) -> Path:
    """Write a shipping copy of checkpoint ``source`` to ``target``: weights (floating ones cast to float16
    with ``fp16``), model_config, meta, step, extra and the objects; no optimizer or scheduler state. A source
    without objects gets them from ``dataset_root`` (default: its meta ``dataset_root``); stored meshes over
    ``max_faces`` faces are decimated. Raises ValueError when a weight does not fit float16."""
    source = Path(source)
    payload = read_checkpoint(source)
    objects = payload["objects"]
    if objects is None:
        models = models_for_checkpoint(payload, dataset_root, models_subdir, str(source))
        objects = object_entries(models, payload["meta"]["obj_ids"], max_faces=max_faces)
    elif max_faces is not None:
        objects = [_decimated(entry, max_faces) for entry in objects]
    state = payload["state_dict"]
    if fp16:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
        overflow = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
        if overflow:
            raise ValueError(f"{source}: weights {overflow[:5]} do not fit float16 (overflow); "
                             "export without fp16")
    return _write(target, {**payload, "version": VERSION, "state_dict": state, "objects": objects,
                           "optimizer": None, "scheduler": None})


def _decimated(entry: dict, max_faces: int) -> dict:
    if len(entry["faces"]) <= max_faces:
        return entry
    colors = entry["vertex_colors"]
    vertices, faces, colors = decimate_mesh(entry["vertices"].double().numpy(), entry["faces"].long().numpy(),
                                            None if colors is None else colors.numpy(), max_faces)
    return {**entry, "vertices": torch.from_numpy(vertices.astype(np.float32)),
            "faces": torch.from_numpy(faces.astype(np.int32)),
            "vertex_colors": None if colors is None else torch.from_numpy(colors)}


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
