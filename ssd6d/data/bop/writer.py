"""Writing BOP scenes: images, depth, ``scene_camera.json``, ``scene_gt.json`` and ``scene_gt_info.json``."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import cv2
import numpy as np

from ssd6d.data.bop.format import MM_PER_M, BopFormatError, box_xywh, int_keys, read_json, write_json
from ssd6d.data.bop.scenes import GtInstance, scene_dir
from ssd6d.io import write_atomic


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
        self.scene_dir = scene_dir(root, scene_id, split)
        self.depth_scale = float(depth_scale)
        self.rgb_ext = rgb_ext
        self.flush_every = flush_every
        self._gt, self._camera, self._info = self._load_existing()
        self._unflushed = 0

    def _load_existing(self) -> tuple[dict, dict, dict]:
        gt_path = self.scene_dir / "scene_gt.json"
        if not gt_path.is_file():
            return {}, {}, {}
        gt = int_keys(read_json(gt_path), gt_path)
        tables = []
        for name in ("scene_camera.json", "scene_gt_info.json"):
            path = self.scene_dir / name
            table = int_keys(read_json(path), path)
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
            write_json(self.scene_dir / f"{name}.json", {str(k): table[k] for k in sorted(table)})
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
        "bbox_obj": box_xywh(inst.bbox_obj),
        "bbox_visib": box_xywh(inst.bbox_visib),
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
