"""Reading and writing datasets in the BOP format.

Format: https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md

Conventions (the whole package uses them; this module is the only place that sees BOP's units):
- Units: BOP files are in millimetres (meshes, ``cam_t_m2c``, ``models_info.json``, results ``t``,
  depth PNG * ``depth_scale``); everything returned here is in metres, and converted back when written.
- Pose: ``x_cam = R @ x_model + t`` (BOP ``cam_R_m2c``, ``cam_t_m2c``), OpenCV camera
  (x right, y down, z forward).
- Boxes: ``xyxy`` pixel edges in the code (``x2`` = last column + 1, as ``ssd6d.data.synth`` and
  ``ssd6d.data.compose`` measure masks), BOP ``xywh`` in the files, where ``w`` = last column - first (the
  BOP toolkit's ``calc_2d_bbox``): read as ``(x, y, x + w + 1, y + h + 1)``, written as
  ``(x1, y1, x2 - x1 - 1, y2 - y1 - 1)``. BOP's marker for "no visible pixel", ``[-1, -1, -1, -1]``, is
  kept as ``[-1, -1, -1, -1]`` in both forms. BOP's 2D detection results (``write_detections_json``) use
  COCO's ``xywh`` instead, ``w = x2 - x1``.
- Images: ``Frame.read_rgb`` gives a torch ``(3, H, W)`` float RGB tensor in [0, 1].

A malformed or missing file raises :class:`BopFormatError` naming the file, the key and what was
expected. Every file written goes to a temporary name first and is renamed when complete.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import trimesh

from ssd6d.io import IMAGE_EXTENSIONS, read_depth_png, read_rgb, write_atomic

MM_PER_M = 1000.0
_NO_BOX = (-1.0, -1.0, -1.0, -1.0)  # BOP's box for an instance without visible pixels
# A BOP object is between a millimetre and 100 m across; a diameter outside means wrong units.
_PLAUSIBLE_DIAMETER_MM = (1.0, 1e5)
_EXTENT_TOLERANCE = 0.1  # relative mismatch allowed between a mesh's extent and models_info's size
# How far a results CSV's R may be from a rotation: max |R^T R - I| and |det R - 1|. BOP files round R
# (LM-O's own ground truth reaches 0.002); a scaled matrix, a reflection or a typo is far above.
ROTATION_TOLERANCE = 0.01


class BopFormatError(ValueError):
    """A BOP file is missing or does not hold what the format prescribes."""


# ----------------------------------------------------------------------------------------------
# Small readers/writers shared by the whole module


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise BopFormatError(f"{path}: file not found")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise BopFormatError(f"{path}: not valid JSON ({err})") from err


def _write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=1).encode())


def _require(mapping: Any, key: str, where: str) -> Any:
    if not isinstance(mapping, dict):
        raise BopFormatError(f"{where}: expected a JSON object, got {type(mapping).__name__}")
    if key not in mapping:
        raise BopFormatError(f"{where}: missing key '{key}'")
    return mapping[key]


def _numbers(value: Any, count: int, key: str, where: str) -> np.ndarray:
    """``value`` as a float64 array of ``count`` numbers, or an error naming ``where`` and ``key``."""
    if not isinstance(value, list) or not all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in value
    ):
        raise BopFormatError(f"{where}: '{key}' must be a list of {count} numbers, got {value!r}")
    if len(value) != count:
        raise BopFormatError(f"{where}: '{key}' has {len(value)} values, expected {count}")
    return np.asarray(value, dtype=np.float64)


def _int_keys(table: Any, path: Path) -> dict[int, Any]:
    """A JSON object keyed by image/object ids (strings in the file) as a dict keyed by int."""
    if not isinstance(table, dict):
        raise BopFormatError(f"{path}: expected a JSON object keyed by id, got {type(table).__name__}")
    try:
        return {int(k): v for k, v in table.items()}
    except ValueError as err:
        raise BopFormatError(f"{path}: keys must be integer ids ({err})") from err


def _box_xyxy(value: Any, key: str, where: str) -> np.ndarray:
    """BOP ``xywh`` (w = last column - first) as an xyxy pixel-edge box (x2 = last column + 1)."""
    x, y, w, h = _numbers(value, 4, key, where)
    if (x, y, w, h) == _NO_BOX:
        return np.array(_NO_BOX)
    return np.array([x, y, x + w + 1, y + h + 1])


def _box_xywh(box: np.ndarray) -> list[float]:
    """An xyxy pixel-edge box as BOP ``xywh`` (w = last column - first), the inverse of ``_box_xyxy``."""
    x1, y1, x2, y2 = (float(v) for v in box)
    if (x1, y1, x2, y2) == _NO_BOX:
        return list(_NO_BOX)
    return [_compact(v) for v in (x1, y1, x2 - x1 - 1, y2 - y1 - 1)]


def _compact(value: float) -> int | float:
    """Integral floats written as JSON integers, as BOP's own files do."""
    return int(value) if float(value).is_integer() else float(value)


# ----------------------------------------------------------------------------------------------
# Object models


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
    diameter_mm = _require(info, "diameter", where)
    if not isinstance(diameter_mm, (int, float)) or diameter_mm <= 0:
        raise BopFormatError(f"{where}: 'diameter' must be a positive number (mm), got {diameter_mm!r}")
    low, high = _PLAUSIBLE_DIAMETER_MM
    if not low <= diameter_mm <= high:
        raise BopFormatError(
            f"{where}: 'diameter' {diameter_mm:g} is implausible in millimetres (expected {low:g}..{high:g});"
            " BOP files are in mm — is this file in metres?"
        )
    bbox_min = np.array([_require(info, f"min_{a}", where) for a in "xyz"], dtype=np.float64)
    bbox_size = np.array([_require(info, f"size_{a}", where) for a in "xyz"], dtype=np.float64)
    # The diameter lies between the longest box side and the box diagonal.
    if not bbox_size.max() * 0.99 <= diameter_mm <= np.linalg.norm(bbox_size) * 1.01:
        raise BopFormatError(
            f"{where}: 'diameter' {diameter_mm:g} mm is inconsistent with box size {bbox_size.tolist()} mm"
            " (expected between the longest side and the diagonal)"
        )
    discrete = []
    for i, flat in enumerate(info.get("symmetries_discrete", [])):
        T = _numbers(flat, 16, f"symmetries_discrete[{i}]", where).reshape(4, 4)
        if not np.allclose(T[3], [0, 0, 0, 1]) or not np.allclose(
            T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-2
        ):
            raise BopFormatError(f"{where}: 'symmetries_discrete[{i}]' is not a rigid 4x4 transform: {flat}")
        T[:3, 3] /= MM_PER_M
        discrete.append(T)
    continuous = []
    for i, sym in enumerate(info.get("symmetries_continuous", [])):
        sym_where = f"{where} symmetries_continuous[{i}]"
        axis = _numbers(_require(sym, "axis", sym_where), 3, "axis", sym_where)
        offset = _numbers(_require(sym, "offset", sym_where), 3, "offset", sym_where)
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
    table = _int_keys(_read_json(path), path)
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


def write_models(root: str | Path, models: dict[int, ObjectModel], subdir: str = "models") -> None:
    """Write ``root/subdir/obj_%06d.ply`` (binary PLY with vertex colours, mm) and ``models_info.json``."""
    models_dir = Path(root) / subdir
    infos = {}
    for obj_id, model in sorted(models.items()):
        mesh_mm = model.mesh.copy()
        mesh_mm.apply_scale(MM_PER_M)
        write_atomic(_model_path(models_dir, obj_id), mesh_mm.export(file_type="ply"))
        info: dict[str, Any] = {"diameter": model.diameter * MM_PER_M}
        info.update({f"min_{a}": float(v) * MM_PER_M for a, v in zip("xyz", model.bbox_min)})
        info.update({f"size_{a}": float(v) * MM_PER_M for a, v in zip("xyz", model.bbox_size)})
        if len(model.symmetries_discrete):
            mm = model.symmetries_discrete.copy()
            mm[:, :3, 3] *= MM_PER_M
            info["symmetries_discrete"] = [T.reshape(-1).tolist() for T in mm]
        if model.symmetries_continuous:
            info["symmetries_continuous"] = [
                {"axis": s["axis"].tolist(), "offset": (s["offset"] * MM_PER_M).tolist()}
                for s in model.symmetries_continuous
            ]
        infos[str(obj_id)] = info
    _write_json(models_dir / "models_info.json", infos)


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


# ----------------------------------------------------------------------------------------------
# Scenes: images with camera and ground truth


@dataclass(frozen=True, eq=False)
class GtInstance:
    """One annotated object in an image.

    R: (3, 3) float64 ``cam_R_m2c``; t: (3,) metres. ``bbox_obj`` / ``bbox_visib``: (4,) xyxy pixel-edge
    boxes (x2 = last column + 1) of the whole / visible projection; these and ``visib_fract`` are None
    without scene_gt_info.json.
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    bbox_obj: np.ndarray | None = None
    bbox_visib: np.ndarray | None = None
    visib_fract: float | None = None


@dataclass(frozen=True, eq=False)
class Frame:
    """One image of a BOP scene: K (3, 3), file paths and ground truth (``instances``)."""

    scene_id: int
    im_id: int
    K: np.ndarray
    rgb_path: Path
    depth_path: Path | None
    depth_scale: float  # depth PNG value * depth_scale = millimetres
    instances: tuple[GtInstance, ...]

    def read_rgb(self) -> torch.Tensor:
        """The image as a (3, H, W) float32 RGB tensor in [0, 1] (grey images are repeated)."""
        try:
            rgb = read_rgb(self.rgb_path)
        except ValueError as err:
            raise BopFormatError(str(err)) from err
        return torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0

    def read_depth(self) -> torch.Tensor | None:
        """The depth image as a (H, W) float32 tensor in metres (0 = no measurement), None if absent."""
        if self.depth_path is None:
            return None
        try:
            depth = read_depth_png(self.depth_path)
        except ValueError as err:
            raise BopFormatError(str(err)) from err
        return torch.from_numpy(depth.astype(np.float32) * (self.depth_scale / MM_PER_M))


def _scene_dir(root: str | Path, scene_id: int, split: str) -> Path:
    return Path(root) / split / f"{scene_id:06d}"


def _parse_instance(gt: Any, info: Any | None, where: str, info_where: str) -> GtInstance:
    R = _numbers(_require(gt, "cam_R_m2c", where), 9, "cam_R_m2c", where).reshape(3, 3)
    t = _numbers(_require(gt, "cam_t_m2c", where), 3, "cam_t_m2c", where) / MM_PER_M
    obj_id = _require(gt, "obj_id", where)
    if not isinstance(obj_id, int):
        raise BopFormatError(f"{where}: 'obj_id' must be an integer, got {obj_id!r}")
    if info is None:
        return GtInstance(obj_id=obj_id, R=R, t=t)
    visib_fract = _require(info, "visib_fract", info_where)
    if not isinstance(visib_fract, (int, float)):
        raise BopFormatError(f"{info_where}: 'visib_fract' must be a number, got {visib_fract!r}")
    return GtInstance(
        obj_id=obj_id,
        R=R,
        t=t,
        bbox_obj=_box_xyxy(_require(info, "bbox_obj", info_where), "bbox_obj", info_where),
        bbox_visib=_box_xyxy(_require(info, "bbox_visib", info_where), "bbox_visib", info_where),
        visib_fract=float(visib_fract),
    )


def _image_files(folder: Path) -> dict[int, Path]:
    """``{im_id: path}`` of the images named ``%06d.<ext>`` in ``folder``."""
    return {
        int(p.stem): p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.stem.isdigit()
    }


def load_scene(root: str | Path, scene_id: int, split: str = "test") -> list[Frame]:
    """All frames of ``root/split/%06d`` (scene_gt.json, scene_camera.json, optional scene_gt_info.json,
    rgb/ as .png or .jpg, optional depth/), sorted by im_id."""
    scene = _scene_dir(root, scene_id, split)
    if not scene.is_dir():
        raise BopFormatError(f"{scene}: scene folder not found")
    gt_path, camera_path, info_path = (
        scene / f"{n}.json" for n in ("scene_gt", "scene_camera", "scene_gt_info")
    )
    gts = _int_keys(_read_json(gt_path), gt_path)
    cameras = _int_keys(_read_json(camera_path), camera_path)
    infos = _int_keys(_read_json(info_path), info_path) if info_path.is_file() else None
    if not (scene / "rgb").is_dir():
        raise BopFormatError(f"{scene / 'rgb'}: image folder not found")
    rgbs = _image_files(scene / "rgb")
    depth_dir = scene / "depth"
    return [
        _parse_frame(scene, scene_id, im_id, gts[im_id], cameras, infos, rgbs, depth_dir)
        for im_id in sorted(gts)
    ]


def _parse_frame(
    scene: Path,
    scene_id: int,
    im_id: int,
    gts: Any,
    cameras: dict[int, Any],
    infos: dict[int, Any] | None,
    rgbs: dict[int, Path],
    depth_dir: Path,
) -> Frame:
    gt_where = f"{scene / 'scene_gt.json'}: image {im_id}"
    if not isinstance(gts, list):
        raise BopFormatError(f"{gt_where}: expected a list of instances, got {type(gts).__name__}")
    camera_where = f"{scene / 'scene_camera.json'}: image {im_id}"
    if im_id not in cameras:
        raise BopFormatError(f"{camera_where}: missing (image is in scene_gt.json)")
    camera = cameras[im_id]
    K = _numbers(_require(camera, "cam_K", camera_where), 9, "cam_K", camera_where).reshape(3, 3)
    info, info_where = None, f"{scene / 'scene_gt_info.json'}: image {im_id}"
    if infos is not None:
        info = infos.get(im_id)
        if not isinstance(info, list) or len(info) != len(gts):
            count = len(info) if isinstance(info, list) else "no"
            raise BopFormatError(f"{info_where}: {count} instances, expected {len(gts)} as in scene_gt.json")
    instances = tuple(
        _parse_instance(
            gt, None if info is None else info[i], f"{gt_where} instance {i}", f"{info_where} instance {i}"
        )
        for i, gt in enumerate(gts)
    )
    if im_id not in rgbs:
        raise BopFormatError(
            f"{scene / 'rgb'}: no image {im_id:06d}.png or .jpg (image {im_id} of scene_gt.json)"
        )
    depth_path = None
    if depth_dir.is_dir():
        depth_path = depth_dir / f"{im_id:06d}.png"
        if not depth_path.is_file():
            raise BopFormatError(f"{depth_path}: depth image not found (the scene has a depth folder)")
    if depth_path is not None and "depth_scale" not in camera:
        raise BopFormatError(f"{camera_where}: missing key 'depth_scale' (the scene has depth images)")
    depth_scale = camera.get("depth_scale", 1.0)
    if not isinstance(depth_scale, (int, float)) or depth_scale <= 0:
        raise BopFormatError(f"{camera_where}: 'depth_scale' must be a positive number, got {depth_scale!r}")
    return Frame(scene_id, im_id, K, rgbs[im_id], depth_path, float(depth_scale), instances)


def _scene_ids(root: str | Path, split: str) -> list[int]:
    split_dir = Path(root) / split
    if not split_dir.is_dir():
        raise BopFormatError(f"{split_dir}: split folder not found")
    return sorted(int(p.name) for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())


def load_frames(root: str | Path, split: str = "test", targets: Sequence[dict] | None = None) -> list[Frame]:
    """Frames of every scene of ``root/split``, sorted by (scene_id, im_id).

    With ``targets`` (see load_targets), only the images they name; a target image missing from
    its scene raises.
    """
    if targets is None:
        return [frame for scene_id in _scene_ids(root, split) for frame in load_scene(root, scene_id, split)]
    wanted = {(t["scene_id"], t["im_id"]) for t in targets}
    frames = []
    for scene_id in sorted({s for s, _ in wanted}):
        found = {f.im_id: f for f in load_scene(root, scene_id, split)}
        for im_id in sorted(i for s, i in wanted if s == scene_id):
            if im_id not in found:
                scene_gt = _scene_dir(root, scene_id, split) / "scene_gt.json"
                raise BopFormatError(f"{scene_gt}: target image {im_id} not found")
            frames.append(found[im_id])
    return frames


def load_targets(root: str | Path, filename: str = "test_targets_bop19.json") -> list[dict]:
    """The evaluation targets: a list of ``{"scene_id", "im_id", "obj_id", "inst_count"}`` (ints)."""
    path = Path(root) / filename
    targets = _read_json(path)
    if not isinstance(targets, list):
        raise BopFormatError(f"{path}: expected a list of targets, got {type(targets).__name__}")
    keys = ("scene_id", "im_id", "obj_id", "inst_count")
    parsed = []
    for i, target in enumerate(targets):
        values = {k: _require(target, k, f"{path}: target {i}") for k in keys}
        if not all(isinstance(v, int) for v in values.values()):
            raise BopFormatError(f"{path}: target {i}: {keys} must be integers, got {values}")
        parsed.append(values)
    return parsed


# ----------------------------------------------------------------------------------------------
# Writing scenes


class SceneWriter:
    """Writes one BOP scene ``root/split/%06d`` frame by frame, resumably.

    Images are written (atomically) as they are added; ``scene_camera.json``, ``scene_gt_info.json``
    and then ``scene_gt.json`` are rewritten atomically every ``flush_every`` frames and on close.
    ``scene_gt.json`` is written last and is the record of what is complete: reopening a scene keeps
    exactly the frames it lists, so a run that crashed resumes without corrupt or duplicate frames
    (images written after the last flush are simply overwritten when regenerated).

    Use as a context manager; ``im_id in writer`` tells whether a frame is already written.
    """

    def __init__(
        self,
        root: str | Path,
        scene_id: int,
        split: str = "train",
        depth_scale: float = 0.1,
        rgb_ext: str = ".png",
        flush_every: int = 1,
    ):
        if rgb_ext not in (".png", ".jpg"):
            raise ValueError(f"rgb_ext must be '.png' or '.jpg', got {rgb_ext!r}")
        if depth_scale <= 0:
            raise ValueError(f"depth_scale must be positive, got {depth_scale}")
        self.scene_dir = _scene_dir(root, scene_id, split)
        self.depth_scale = float(depth_scale)
        self.rgb_ext = rgb_ext
        self.flush_every = flush_every
        self._gt, self._camera, self._info = self._load_existing()
        self._unflushed = 0

    def _load_existing(self) -> tuple[dict, dict, dict]:
        gt_path = self.scene_dir / "scene_gt.json"
        if not gt_path.is_file():
            return {}, {}, {}
        gt = _int_keys(_read_json(gt_path), gt_path)
        tables = []
        for name in ("scene_camera.json", "scene_gt_info.json"):
            path = self.scene_dir / name
            table = _int_keys(_read_json(path), path)
            missing = sorted(set(gt) - set(table))
            if missing:
                raise BopFormatError(f"{path}: images {missing[:5]} of scene_gt.json are missing")
            # Entries beyond scene_gt.json come from a run interrupted mid-flush: drop them.
            tables.append({im_id: table[im_id] for im_id in gt})
        return gt, tables[0], tables[1]

    def __contains__(self, im_id: int) -> bool:
        return im_id in self._gt

    @property
    def im_ids(self) -> list[int]:
        """Ids of the frames written so far (including those of a previous run), sorted."""
        return sorted(self._gt)

    def add_frame(
        self,
        im_id: int,
        rgb: np.ndarray,
        K: np.ndarray,
        instances: Sequence[GtInstance],
        depth: np.ndarray | None = None,
    ) -> None:
        """Add one image.

        rgb: (H, W, 3) uint8, or float in [0, 1]; K: (3, 3); depth: (H, W) metres, 0 = no value.
        Every instance needs ``bbox_obj``, ``bbox_visib`` (xyxy pixel edges) and ``visib_fract``. Give depth
        for every frame of a scene or for none (BOP readers expect one depth image per rgb image).
        """
        if im_id in self._gt:
            raise ValueError(f"{self.scene_dir}: image {im_id} is already written")
        rgb8 = _rgb_uint8(rgb)
        name = f"{im_id:06d}"
        ok, encoded = cv2.imencode(self.rgb_ext, cv2.cvtColor(rgb8, cv2.COLOR_RGB2BGR))
        if not ok:
            raise ValueError(f"could not encode image {im_id} as {self.rgb_ext}")
        write_atomic(self.scene_dir / "rgb" / f"{name}{self.rgb_ext}", encoded.tobytes())
        if depth is not None:
            depth16 = _depth_uint16(depth, rgb8.shape[:2], self.depth_scale)
            write_atomic(
                self.scene_dir / "depth" / f"{name}.png", cv2.imencode(".png", depth16)[1].tobytes()
            )
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        self._camera[im_id] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": self.depth_scale}
        self._gt[im_id] = [_gt_entry(inst) for inst in instances]
        self._info[im_id] = [_info_entry(inst, im_id) for inst in instances]
        self._unflushed += 1
        if self._unflushed >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Rewrite the scene's JSON files; scene_gt.json last (it marks what is complete)."""
        for name, table in (
            ("scene_camera", self._camera),
            ("scene_gt_info", self._info),
            ("scene_gt", self._gt),
        ):
            _write_json(self.scene_dir / f"{name}.json", {str(k): table[k] for k in sorted(table)})
        self._unflushed = 0

    def close(self) -> None:
        self.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _rgb_uint8(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    if rgb.dtype == np.uint8:
        return rgb
    if not np.issubdtype(rgb.dtype, np.floating) or rgb.min() < 0 or rgb.max() > 1:
        raise ValueError(
            f"rgb must be uint8 or float in [0, 1], got {rgb.dtype} in [{rgb.min()}, {rgb.max()}]"
        )
    return np.round(rgb * 255).astype(np.uint8)


def _depth_uint16(depth: np.ndarray, size: tuple[int, int], depth_scale: float) -> np.ndarray:
    depth = np.asarray(depth, dtype=np.float64)
    if depth.shape != size:
        raise ValueError(f"depth must be (H, W) = {size} like rgb, got {depth.shape}")
    if not np.isfinite(depth).all() or depth.min() < 0:
        raise ValueError("depth must be finite and >= 0 metres (0 = no measurement)")
    quantised = np.round(depth * MM_PER_M / depth_scale)
    if quantised.max() > np.iinfo(np.uint16).max:
        raise ValueError(
            f"depth {depth.max():.3f} m exceeds the 16-bit range at depth_scale {depth_scale} mm"
            f" (max {np.iinfo(np.uint16).max * depth_scale / MM_PER_M:.3f} m)"
        )
    return quantised.astype(np.uint16)


def _gt_entry(inst: GtInstance) -> dict:
    R, t = np.asarray(inst.R, dtype=np.float64), np.asarray(inst.t, dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(
            f"instance of object {inst.obj_id}: R must be (3, 3) and t (3,), got {R.shape}, {t.shape}"
        )
    return {
        "cam_R_m2c": R.reshape(-1).tolist(),
        "cam_t_m2c": (t * MM_PER_M).tolist(),
        "obj_id": int(inst.obj_id),
    }


def _info_entry(inst: GtInstance, im_id: int) -> dict:
    if inst.bbox_obj is None or inst.bbox_visib is None or inst.visib_fract is None:
        raise ValueError(
            f"image {im_id}, object {inst.obj_id}: bbox_obj, bbox_visib and visib_fract are required"
        )
    return {
        "bbox_obj": _box_xywh(inst.bbox_obj),
        "bbox_visib": _box_xywh(inst.bbox_visib),
        "visib_fract": float(inst.visib_fract),
    }


def write_scene(
    root: str | Path,
    scene_id: int,
    frames: Iterable[tuple[int, np.ndarray, np.ndarray | None, np.ndarray, Sequence[GtInstance]]],
    split: str = "train",
    depth_scale: float = 0.1,
    rgb_ext: str = ".png",
) -> None:
    """Write a whole scene at once: ``frames`` of ``(im_id, rgb, depth or None, K, instances)``
    (see SceneWriter.add_frame). Frames already in the scene raise."""
    with SceneWriter(root, scene_id, split, depth_scale, rgb_ext, flush_every=math.inf) as writer:
        for im_id, rgb, depth, K, instances in frames:
            writer.add_frame(im_id, rgb, K, instances, depth)


# ----------------------------------------------------------------------------------------------
# Pose estimates (BOP results CSV)

_CSV_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """One pose estimate. R: (3, 3); t: (3,) metres; time: seconds for the image, -1 if unknown."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray
    t: np.ndarray
    time: float = -1.0


def write_results_csv(path: str | Path, estimates: Iterable[PoseEstimate]) -> None:
    """Write BOP's results CSV (``scene_id,im_id,obj_id,score,R,t,time``; R row-major and t in mm,
    space-separated), atomically."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(_CSV_HEADER)
    for e in estimates:
        R, t = np.asarray(e.R, dtype=np.float64), np.asarray(e.t, dtype=np.float64)
        if R.shape != (3, 3) or t.shape != (3,):
            raise ValueError(f"estimate {e.scene_id}/{e.im_id}/{e.obj_id}: R must be (3, 3) and t (3,)")
        row = [e.scene_id, e.im_id, e.obj_id, repr(float(e.score))]
        row += [" ".join(map(repr, R.reshape(-1).tolist())), " ".join(map(repr, (t * MM_PER_M).tolist()))]
        writer.writerow([*row, repr(float(e.time))])
    write_atomic(Path(path), out.getvalue().encode())


def read_results_csv(path: str | Path) -> list[PoseEstimate]:
    """Read a BOP results CSV written by write_results_csv (or any BOP method)."""
    path = Path(path)
    if not path.is_file():
        raise BopFormatError(f"{path}: file not found")
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or [c.strip() for c in rows[0]] != _CSV_HEADER:
        raise BopFormatError(
            f"{path}: header must be {','.join(_CSV_HEADER)}, got {rows[0] if rows else 'nothing'}"
        )
    return [_parse_result_row(row, f"{path}: line {n}") for n, row in enumerate(rows[1:], start=2) if row]


def check_rotation(R: np.ndarray, where: str, tolerance: float = ROTATION_TOLERANCE) -> None:
    """BopFormatError unless ``R`` (3, 3) is orthonormal with det +1 within ``tolerance``."""
    orthonormality = float(np.abs(R.T @ R - np.eye(3)).max())
    det = float(np.linalg.det(R))
    if orthonormality > tolerance or abs(det - 1.0) > tolerance:
        kind = "a reflection (det < 0)" if det < 0 else f"max |R^T R - I| = {orthonormality:.3g}, det = {det:.3g}"
        raise BopFormatError(f"{where} is not a rotation matrix: {kind} (tolerance {tolerance})")


def _parse_result_row(row: list[str], where: str) -> PoseEstimate:
    if len(row) != len(_CSV_HEADER):
        raise BopFormatError(f"{where}: {len(row)} columns, expected {len(_CSV_HEADER)}")
    try:
        scene_id, im_id, obj_id = (int(v) for v in row[:3])
        score, time = float(row[3]), float(row[6])
        R = np.array(row[4].split(), dtype=np.float64)
        t = np.array(row[5].split(), dtype=np.float64)
    except ValueError as err:
        raise BopFormatError(f"{where}: {err}") from err
    if R.size != 9 or t.size != 3:
        raise BopFormatError(f"{where}: 'R' has {R.size} values and 't' {t.size}, expected 9 and 3")
    for name, values in (("score", score), ("R", R), ("t", t), ("time", time)):
        if not np.isfinite(values).all():
            raise BopFormatError(f"{where}: '{name}' must be finite, got {row[_CSV_HEADER.index(name)]!r}")
    R = R.reshape(3, 3)
    check_rotation(R, f"{where}: 'R'")
    return PoseEstimate(scene_id, im_id, obj_id, score, R, t / MM_PER_M, time)


# ----------------------------------------------------------------------------------------------
# 2D detections (BOP's detection results JSON, the COCO format extended with scene ids)

_DETECTION_KEYS = ("scene_id", "image_id", "category_id", "score", "bbox")


@dataclass(frozen=True, eq=False)
class Detection2D:
    """One 2D detection. box: (4,) float64 xyxy pixel edges (x2 = last column + 1); time: seconds for the
    image, -1 if unknown."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    box: np.ndarray
    time: float = -1.0


def write_detections_json(path: str | Path, detections: Iterable[Detection2D]) -> None:
    """Write BOP's 2D detection results (a JSON list of ``{"scene_id", "image_id", "category_id", "score",
    "bbox": [x, y, w, h], "time"}``), atomically. ``bbox`` is COCO's, as BOP's 2D detection task takes it:
    top-left corner and size, ``w = x2 - x1`` (not ``scene_gt_info.json``'s ``w = last column - first``)."""
    entries = []
    for d in detections:
        box = np.asarray(d.box, dtype=np.float64)
        if box.shape != (4,) or not np.isfinite(box).all() or (box[2:] < box[:2]).any():
            raise ValueError(f"detection {d.scene_id}/{d.im_id}/{d.obj_id}: box must be 4 finite xyxy numbers "
                             f"with x2 >= x1, y2 >= y1, got {box.tolist()}")
        x1, y1, x2, y2 = box.tolist()
        entries.append({"scene_id": int(d.scene_id), "image_id": int(d.im_id), "category_id": int(d.obj_id),
                        "score": float(d.score), "bbox": [_compact(v) for v in (x1, y1, x2 - x1, y2 - y1)],
                        "time": float(d.time)})
    _write_json(Path(path), entries)


def read_detections_json(path: str | Path) -> list[Detection2D]:
    """Read BOP's 2D detection results (``write_detections_json``'s format, or any method's: extra keys such
    as ``segmentation`` are ignored, a missing ``time`` is -1). BopFormatError naming the file and the entry."""
    path = Path(path)
    entries = _read_json(path)
    if not isinstance(entries, list):
        raise BopFormatError(f"{path}: expected a JSON list of detections, got {type(entries).__name__}")
    return [_parse_detection(entry, f"{path}: detection {i}") for i, entry in enumerate(entries)]


def _parse_detection(entry: Any, where: str) -> Detection2D:
    scene_id, im_id, obj_id, score, bbox = (_require(entry, k, where) for k in _DETECTION_KEYS)
    for key, value in (("scene_id", scene_id), ("image_id", im_id), ("category_id", obj_id)):
        if not isinstance(value, int) or isinstance(value, bool):
            raise BopFormatError(f"{where}: '{key}' must be an integer, got {value!r}")
    time = entry.get("time", -1.0)
    for key, value in (("score", score), ("time", time)):
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            raise BopFormatError(f"{where}: '{key}' must be a finite number, got {value!r}")
    x, y, w, h = _numbers(bbox, 4, "bbox", where)
    if not np.isfinite([x, y, w, h]).all() or w < 0 or h < 0:
        raise BopFormatError(f"{where}: 'bbox' must be [x, y, width, height] with finite values and "
                             f"width, height >= 0, got {bbox!r}")
    return Detection2D(scene_id, im_id, obj_id, float(score), np.array([x, y, x + w, y + h]), float(time))
