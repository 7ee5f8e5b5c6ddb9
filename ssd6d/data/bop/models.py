"""BOP object models: ``models/obj_%06d.ply`` meshes and ``models_info.json``, read and written in metres.

Beside them, ``models/names.json`` (``{"1": "mug"}``) may name the objects: not part of BOP (whose tools ignore
it); ``python -m ssd6d.objects add`` writes it from the mesh files' names, and training names a checkpoint's
objects by it when the dataset config gives no names.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ssd6d.data.bop.format import MM_PER_M, BopFormatError, int_keys, numbers, read_json, require, write_json
from ssd6d.io import write_atomic

# A BOP object is between a millimetre and 100 m across; a diameter outside means wrong units.
_PLAUSIBLE_DIAMETER_MM = (1.0, 1e5)
_EXTENT_TOLERANCE = 0.1  # relative mismatch allowed between a mesh's extent and models_info's size
NAMES_FILE = "names.json"


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """One object's mesh and ``models_info.json`` entry, in metres.

    ``symmetries_discrete``: (S, 4, 4) float64 transforms ``T`` with ``mesh`` looking the same under
    ``x -> T[:3, :3] @ x + T[:3, 3]`` (translation in metres); (0, 4, 4) when there are none.
    ``symmetries_continuous``: each ``{"axis": (3,), "offset": (3,) metres}``, a rotation axis
    through ``offset`` around which every angle is a symmetry.
    """

    obj_id: int
    mesh: trimesh.Trimesh
    diameter: float
    bbox_min: np.ndarray
    bbox_size: np.ndarray
    symmetries_discrete: np.ndarray
    symmetries_continuous: tuple[dict, ...]

    @property
    def is_symmetric(self) -> bool:
        return len(self.symmetries_discrete) > 0 or len(self.symmetries_continuous) > 0


def _parse_model_info(info: Any, where: str) -> dict:
    diameter_mm = require(info, "diameter", where)
    if not isinstance(diameter_mm, (int, float)) or diameter_mm <= 0:
        raise BopFormatError(f"{where}: 'diameter' must be a positive number (mm), got {diameter_mm!r}")
    low, high = _PLAUSIBLE_DIAMETER_MM
    if not low <= diameter_mm <= high:
        raise BopFormatError(
            f"{where}: 'diameter' {diameter_mm:g} is implausible in millimetres (expected {low:g}..{high:g});"
            " BOP files are in mm — is this file in metres?"
        )
    bbox_min = np.array([require(info, f"min_{a}", where) for a in "xyz"], dtype=np.float64)
    bbox_size = np.array([require(info, f"size_{a}", where) for a in "xyz"], dtype=np.float64)
    # The diameter lies between the longest box side and the box diagonal.
    if not bbox_size.max() * 0.99 <= diameter_mm <= np.linalg.norm(bbox_size) * 1.01:
        raise BopFormatError(
            f"{where}: 'diameter' {diameter_mm:g} mm is inconsistent with box size {bbox_size.tolist()} mm"
            " (expected between the longest side and the diagonal)"
        )
    discrete = []
    for i, flat in enumerate(info.get("symmetries_discrete", [])):
        T = numbers(flat, 16, f"symmetries_discrete[{i}]", where).reshape(4, 4)
        if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(
            T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-2
        ):
            raise BopFormatError(f"{where}: 'symmetries_discrete[{i}]' is not a rigid 4x4 transform: {flat}")
        T[:3, 3] /= MM_PER_M
        discrete.append(T)
    continuous = []
    for i, sym in enumerate(info.get("symmetries_continuous", [])):
        sym_where = f"{where} symmetries_continuous[{i}]"
        axis = numbers(require(sym, "axis", sym_where), 3, "axis", sym_where)
        offset = numbers(require(sym, "offset", sym_where), 3, "offset", sym_where)
        if np.linalg.norm(axis) == 0:
            raise BopFormatError(f"{where}: 'symmetries_continuous[{i}]' axis is zero")
        continuous.append({"axis": axis / np.linalg.norm(axis), "offset": offset / MM_PER_M})
    return {
        "diameter": float(diameter_mm) / MM_PER_M,
        "bbox_min": bbox_min / MM_PER_M,
        "bbox_size": bbox_size / MM_PER_M,
        "symmetries_discrete": np.array(discrete).reshape(-1, 4, 4),
        "symmetries_continuous": tuple(continuous),
    }


def load_models_info(path: str | Path) -> dict[int, dict]:
    """Parse ``models_info.json``, validated and converted to metres.

    Returns ``{obj_id: {"diameter": float, "bbox_min": (3,), "bbox_size": (3,),
    "symmetries_discrete": (S, 4, 4), "symmetries_continuous": tuple[dict, ...]}}`` (see ObjectModel).
    """
    path = Path(path)
    table = int_keys(read_json(path), path)
    return {obj_id: _parse_model_info(info, f"{path}: object {obj_id}") for obj_id, info in table.items()}


def _model_path(models_dir: Path, obj_id: int) -> Path:
    return models_dir / f"obj_{obj_id:06d}.ply"


def load_models(
    root: str | Path, subdir: str = "models", obj_ids: Iterable[int] | None = None
) -> dict[int, ObjectModel]:
    """Load ``root/subdir/obj_%06d.ply`` with their ``models_info.json``, in metres.

    Vertex colours are kept (the mesh is loaded with ``process=False``). A mesh whose extent does
    not match ``models_info.json``'s box (e.g. a mesh in metres, 1000x too small) raises.
    """
    models_dir = Path(root) / subdir
    infos = load_models_info(models_dir / "models_info.json")
    ids = sorted(infos) if obj_ids is None else list(obj_ids)
    models = {}
    for obj_id in ids:
        if obj_id not in infos:
            raise BopFormatError(f"{models_dir / 'models_info.json'}: no entry for object {obj_id}")
        models[obj_id] = _load_model(_model_path(models_dir, obj_id), obj_id, infos[obj_id])
    return models


def _load_model(ply: Path, obj_id: int, info: dict) -> ObjectModel:
    if not ply.is_file():
        raise BopFormatError(f"{ply}: model file not found (object {obj_id})")
    mesh = trimesh.load(ply, force="mesh", process=False)
    if len(mesh.vertices) == 0:
        raise BopFormatError(f"{ply}: mesh has no vertices")
    extent_mm = float(mesh.extents.max())
    size_mm = float(info["bbox_size"].max()) * MM_PER_M
    ratio = extent_mm / size_mm
    if abs(ratio - 1) > _EXTENT_TOLERANCE:
        raise BopFormatError(
            f"{ply}: mesh extent {extent_mm:.4g} does not match models_info.json size {size_mm:.4g} mm"
            f" (ratio {ratio:.3g}); BOP meshes are in millimetres — a ratio near 0.001 means metres"
        )
    mesh.apply_scale(1.0 / MM_PER_M)
    return ObjectModel(obj_id=obj_id, mesh=mesh, **info)


def write_models(root: str | Path, models: dict[int, ObjectModel], subdir: str = "models",
                 names: dict[int, str] | None = None, append: bool = False) -> None:
    """Write ``root/subdir/obj_%06d.ply`` (binary PLY with vertex colours, mm) and ``models_info.json``, and
    ``names.json`` when there are ``names``. ``append``: keep the objects already there (their entries and
    names); an id already there is a BopFormatError. Without it the folder's objects are these alone."""
    models_dir = Path(root) / subdir
    infos, all_names = {}, {}
    if append and (models_dir / "models_info.json").is_file():
        infos = {str(i): info for i, info in int_keys(read_json(models_dir / "models_info.json"),
                                                      models_dir / "models_info.json").items()}
        all_names = {str(i): name for i, name in read_object_names(root, subdir).items()}
        taken = sorted(set(models) & {int(i) for i in infos})
        if taken:
            raise BopFormatError(f"{models_dir / 'models_info.json'}: objects {taken} are there already")
    for obj_id, model in sorted(models.items()):
        mesh_mm = model.mesh.copy()
        mesh_mm.apply_scale(MM_PER_M)
        write_atomic(_model_path(models_dir, obj_id), mesh_mm.export(file_type="ply"))
        infos[str(obj_id)] = _model_info_mm(model)
    write_json(models_dir / "models_info.json", infos)
    all_names.update({str(i): str(name) for i, name in (names or {}).items()})
    if all_names:
        write_json(models_dir / NAMES_FILE, dict(sorted(all_names.items(), key=lambda item: int(item[0]))))
    else:  # a folder written anew keeps no names of objects it no longer holds
        (models_dir / NAMES_FILE).unlink(missing_ok=True)


def _model_info_mm(model: ObjectModel) -> dict[str, Any]:
    """The ``models_info.json`` entry of ``model``: diameter, box and symmetries in millimetres."""
    info: dict[str, Any] = {"diameter": model.diameter * MM_PER_M}
    info.update({f"min_{a}": float(v) * MM_PER_M for a, v in zip("xyz", model.bbox_min)})
    info.update({f"size_{a}": float(v) * MM_PER_M for a, v in zip("xyz", model.bbox_size)})
    if len(model.symmetries_discrete):
        mm = model.symmetries_discrete.copy()
        mm[:, :3, 3] *= MM_PER_M
        info["symmetries_discrete"] = [T.reshape(-1).tolist() for T in mm]
    if model.symmetries_continuous:
        info["symmetries_continuous"] = [
            {"axis": np.asarray(s["axis"], float).tolist(), "offset": (np.asarray(s["offset"]) * MM_PER_M).tolist()}
            for s in model.symmetries_continuous
        ]
    return info


def read_object_names(root: str | Path, subdir: str = "models") -> dict[int, str]:
    """``{obj_id: name}`` of ``root/subdir/names.json`` (module docstring); ``{}`` when there is none."""
    path = Path(root) / subdir / NAMES_FILE
    if not path.is_file():
        return {}
    names = int_keys(read_json(path), path)
    bad = {i: name for i, name in names.items() if not isinstance(name, str) or not name}
    if bad:
        raise BopFormatError(f"{path}: names must be non-empty strings, got {bad}")
    return names


def object_model_from_mesh(obj_id: int, mesh: trimesh.Trimesh, **symmetries: Any) -> ObjectModel:
    """An ObjectModel for a mesh in metres, with diameter and box measured on its vertices.

    The diameter is the largest distance between two vertices of the convex hull.
    ``symmetries`` may give ``symmetries_discrete`` / ``symmetries_continuous`` (see ObjectModel).
    """
    hull = mesh.convex_hull.vertices
    diameter = float(np.sqrt(((hull[:, None] - hull[None]) ** 2).sum(-1).max()))
    return ObjectModel(
        obj_id=obj_id,
        mesh=mesh,
        diameter=diameter,
        bbox_min=np.asarray(mesh.bounds[0], dtype=np.float64),
        bbox_size=np.asarray(mesh.extents, dtype=np.float64),
        symmetries_discrete=np.asarray(symmetries.get("symmetries_discrete", np.zeros((0, 4, 4)))),
        symmetries_continuous=tuple(symmetries.get("symmetries_continuous", ())),
    )
