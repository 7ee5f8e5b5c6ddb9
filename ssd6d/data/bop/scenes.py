"""BOP scenes read: frames (image paths, K, depth scale) with their ground truth, and the evaluation targets."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ssd6d.data.bop.format import MM_PER_M, BopFormatError, box_xyxy, int_keys, numbers, read_json, require
from ssd6d.io import IMAGE_EXTENSIONS, read_depth_metres, read_rgb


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
            depth = read_depth_metres(self.depth_path, self.depth_scale, np.float32)
        except ValueError as err:
            raise BopFormatError(str(err)) from err
        return torch.from_numpy(depth)


def scene_dir(root: str | Path, scene_id: int, split: str) -> Path:
    return Path(root) / split / f"{scene_id:06d}"


def _parse_instance(gt: Any, info: Any | None, where: str, info_where: str) -> GtInstance:
    R = numbers(require(gt, "cam_R_m2c", where), 9, "cam_R_m2c", where).reshape(3, 3)
    t = numbers(require(gt, "cam_t_m2c", where), 3, "cam_t_m2c", where) / MM_PER_M
    obj_id = require(gt, "obj_id", where)
    if not isinstance(obj_id, int):
        raise BopFormatError(f"{where}: 'obj_id' must be an integer, got {obj_id!r}")
    if info is None:
        return GtInstance(obj_id=obj_id, R=R, t=t)
    visib_fract = require(info, "visib_fract", info_where)
    if not isinstance(visib_fract, (int, float)):
        raise BopFormatError(f"{info_where}: 'visib_fract' must be a number, got {visib_fract!r}")
    return GtInstance(
        obj_id=obj_id,
        R=R,
        t=t,
        bbox_obj=box_xyxy(require(info, "bbox_obj", info_where), "bbox_obj", info_where),
        bbox_visib=box_xyxy(require(info, "bbox_visib", info_where), "bbox_visib", info_where),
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
    scene = scene_dir(root, scene_id, split)
    if not scene.is_dir():
        raise BopFormatError(f"{scene}: scene folder not found")
    gt_path, camera_path, info_path = (
        scene / f"{n}.json" for n in ("scene_gt", "scene_camera", "scene_gt_info")
    )
    gts = int_keys(read_json(gt_path), gt_path)
    cameras = int_keys(read_json(camera_path), camera_path)
    infos = int_keys(read_json(info_path), info_path) if info_path.is_file() else None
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
    K = numbers(require(camera, "cam_K", camera_where), 9, "cam_K", camera_where).reshape(3, 3)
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
                scene_gt = scene_dir(root, scene_id, split) / "scene_gt.json"
                raise BopFormatError(f"{scene_gt}: target image {im_id} not found")
            frames.append(found[im_id])
    return frames


def load_targets(root: str | Path, filename: str = "test_targets_bop19.json") -> list[dict]:
    """The evaluation targets: a list of ``{"scene_id", "im_id", "obj_id", "inst_count"}`` (ints)."""
    path = Path(root) / filename
    targets = read_json(path)
    if not isinstance(targets, list):
        raise BopFormatError(f"{path}: expected a list of targets, got {type(targets).__name__}")
    keys = ("scene_id", "im_id", "obj_id", "inst_count")
    parsed = []
    for i, target in enumerate(targets):
        values = {k: require(target, k, f"{path}: target {i}") for k in keys}
        if not all(isinstance(v, int) for v in values.values()):
            raise BopFormatError(f"{path}: target {i}: {keys} must be integers, got {values}")
        parsed.append(values)
    return parsed
