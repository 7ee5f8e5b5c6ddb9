"""The objects a checkpoint carries: meshes and ``models_info.json`` entries as plain tensors.

Each entry is one dict per object (the format in ``ssd6d.model.checkpoint``'s docstring), in meta's obj_ids
order, so detection and refinement need no dataset. Meshes over ``max_faces`` faces are decimated
(``decimate_mesh``: quadric decimation).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from ssd6d.data.bop import ObjectModel, load_models

OBJECT_KEYS = ("obj_id", "name", "vertices", "faces", "vertex_colors", "source_faces", "diameter", "bbox_min",
               "bbox_size", "symmetries_discrete", "symmetries_continuous")
# Meshes above this many faces are decimated when stored. The 8 LM-O meshes (11.7k..45.7k faces, 4.3 MB in
# all as float32 / int32 / uint8) stay whole; a dense scan (e.g. 500k faces) shrinks to about 1 MB.
DEFAULT_MAX_FACES = 50_000
# BOP LM / LM-O object ids and their names
LINEMOD_NAMES = {1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup", 8: "driller",
                 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron", 14: "lamp", 15: "phone"}


def object_name(obj_id: int) -> str:
    """The name of BOP object ``obj_id``: LM / LM-O's (1 ape .. 15 phone), "obj_<id>" for other ids."""
    return LINEMOD_NAMES.get(int(obj_id), f"obj_{int(obj_id)}")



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


def check_entries(entries: Any, obj_ids: Sequence[int], where: str) -> list[dict]:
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


def decimated_entry(entry: dict, max_faces: int) -> dict:
    if len(entry["faces"]) <= max_faces:
        return entry
    colors = entry["vertex_colors"]
    vertices, faces, colors = decimate_mesh(entry["vertices"].double().numpy(), entry["faces"].long().numpy(),
                                            None if colors is None else colors.numpy(), max_faces)
    return {**entry, "vertices": torch.from_numpy(vertices.astype(np.float32)),
            "faces": torch.from_numpy(faces.astype(np.int32)),
            "vertex_colors": None if colors is None else torch.from_numpy(colors)}
