"""The Python API: poses from your own program, without the command lines.

    import ssd6d
    detector = ssd6d.load_detector("lmo")               # a shipped name or a checkpoint path
    poses = detector(image, K, refine="rgb")            # image: (H, W, 3) uint8 RGB, a path, or a (3, H, W) tensor
    for pose in poses:
        print(pose.name, pose.score, pose.box, pose.R, pose.t)   # t in metres, x_cam = R @ x_model + t
    metrics = ssd6d.evaluate_results("results.csv", "/data/bop/lmo")  # any BOP results CSV

Conventions as everywhere in ssd6d: metres, OpenCV camera, ``xyxy`` pixel boxes. With ``K=None`` the camera
is the checkpoint's training K scaled to the image (as ``python -m ssd6d.detect intrinsics=null``).

The API and ``python -m ssd6d.detect`` share every decision: the settings a run starts from (the checkpoint's
stored ones, key by key under what is given: ``ssd6d.pipeline.starting_decoder``, ``starting_refine``), how
an image, a depth map and K are checked (``ssd6d.inputs``), and the CPU threads (``ssd6d.environment``).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ssd6d.environment import use_threads
from ssd6d.eval.report import write_report
from ssd6d.infer import DecoderConfig
from ssd6d.inputs import checked_depth, checked_image, checked_intrinsics
from ssd6d.pipeline import build_detector, detect_image, intrinsics_for, refine_templates, starting_refine
from ssd6d.refine import RefineConfig, Templates


@dataclass(frozen=True)
class Pose:
    """One detected object: ``obj_id`` and its ``name``, the detection ``score``, the network's ``box``
    (x1, y1, x2, y2) pixels, and the best-verified pose ``R`` (3, 3), ``t`` (3,) metres."""

    obj_id: int
    name: str
    score: float
    box: np.ndarray
    R: np.ndarray
    t: np.ndarray


class PoseDetector:
    """A loaded checkpoint: call it on an image for its final poses, one per detected object (``load_detector``
    makes one). It runs the whole pipeline: ``ssd6d.infer.HypothesisDetector`` (network, decoding, each
    detection's pool of pose hypotheses), then refinement and verification, which pick each pool's pose."""

    def __init__(self, checkpoint: str | Path = "lmo", infer: DecoderConfig | Mapping | None = None,
                 refine: RefineConfig | Mapping | str | None = None, device: str = "cpu", dataset_root=None,
                 threads: int | None = None):
        self.threads = use_threads(threads)
        self.detector, self.meta, self.models = build_detector(checkpoint, infer, dataset_root, device=device)
        self.refine = starting_refine(self.meta["inference"], refine)
        self.names: dict[int, str] = self.meta["names"]
        self._templates: dict[RefineConfig, Templates | None] = {}

    @property
    def obj_ids(self) -> list[int]:
        return list(self.meta["obj_ids"])

    def templates(self, refine: RefineConfig) -> Templates | None:
        """The view templates ``refine`` needs, built (or read from their cache) once per setting."""
        if refine not in self._templates:
            self._templates[refine] = refine_templates(self.models, refine)
        return self._templates[refine]

    def __call__(self, image, K=None, refine: RefineConfig | Mapping | str | None = None,
                 depth=None) -> list[Pose]:
        """The poses in ``image`` (an (H, W, 3) uint8 RGB array, an image path, or a (3, H, W) tensor: uint8
        0-255 as ``torchvision.io.read_image`` gives, or floating point in [0, 1]) with intrinsics ``K`` (3, 3)
        (None: the checkpoint's, scaled to the image), best score first. ``refine``: a mode "none" | "rgb" |
        "rgbd" (the checkpoint's stored settings in that mode, as ``detect refine=rgb``), a partial mapping over
        the stored settings, or a ``RefineConfig`` (None: the detector's); "rgbd" needs ``depth`` (H, W) metres,
        pixel for pixel with the image. Each input is checked as it enters (``ssd6d.inputs``)."""
        rgb = checked_image(image)
        height, width = rgb.shape[:2]
        if K is None:
            K = intrinsics_for((width, height), np.asarray(self.meta["K"], float),
                               (self.meta["width"], self.meta["height"]), "of the checkpoint", scale=True)
        K = checked_intrinsics(K)
        refine = self.refine if refine is None else starting_refine(self.meta["inference"], refine)
        if refine.mode == "rgbd" and depth is None:
            raise ValueError("refine='rgbd' needs depth=(H, W) metres")
        depth = None if depth is None else checked_depth(depth, (width, height))
        detections = detect_image(self.detector, rgb, K, refine, self.templates(refine), depth)
        return [Pose(int(i), self.names.get(int(i), str(int(i))), float(s), b.numpy(), r.numpy(), p.numpy())
                for i, s, b, r, p in zip(detections.obj_ids, detections.scores, detections.boxes,
                                         detections.best_R, detections.best_t)]


def load_detector(checkpoint: str | Path = "lmo", infer: DecoderConfig | Mapping | None = None,
                  refine: RefineConfig | Mapping | str | None = None, device: str = "cpu",
                  dataset_root=None, threads: int | None = None) -> PoseDetector:
    """A ``PoseDetector`` of ``checkpoint``: a shipped name (``"lmo"``) or a ``.pt`` path. ``infer``: decoding
    settings (a ``DecoderConfig``, whole, or a partial mapping such as ``{"score_threshold": 0.3}`` over those
    the checkpoint was tested with, else over the defaults). ``refine``: the default refinement of each call
    (a mode name, a partial mapping over the stored settings, or a ``RefineConfig``). ``dataset_root``: a BOP
    dataset whose models/ replace the meshes stored in the checkpoint. ``threads``: torch's CPU threads for
    this process (None: ``ssd6d.environment.default_threads``, the cores it may use that are not busy)."""
    return PoseDetector(checkpoint, infer, refine, device, dataset_root, threads)


def evaluate_results(results_csv, dataset_root, out_dir=None, **options) -> dict:
    """The metrics dict of a BOP results CSV on a BOP dataset (``ssd6d.eval.report.write_report``: keys
    ``bop`` (AR and its recalls), ``paper`` (per-object F1, AP, pose IoU, VSS, ADD, ADD-S), ``coco`` (COCO's AP,
    AP50, AP75 of the detections, None without), ``markdown``, ...). The report's files go to ``out_dir``
    (None: a temporary folder, removed). ``options``: split, models_subdir, names, detections (a BOP
    2D-detections JSON: F1/AP and COCO AP from its boxes), targets, coco_boxes ("amodal" or "modal")."""
    if out_dir is not None:
        return write_report(dataset_root, results_csv, out_dir, **options)
    with tempfile.TemporaryDirectory(prefix="ssd6d_eval_") as tmp:
        return write_report(dataset_root, results_csv, tmp, **options)
