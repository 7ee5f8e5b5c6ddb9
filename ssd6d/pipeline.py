"""Checkpoint -> detections -> refined, verified poses -> evaluation: the glue the CLIs share.

``build_detector`` makes a ``HypothesisDetector`` from a checkpoint (a file, or a shipped name such as ``lmo``; its own
object models unless a dataset is given; a ``DecoderConfig``, ``conf/infer/``); ``starting_decoder`` and
``starting_refine`` are the one rule for the settings a run starts from, whichever door it came in by (the
``detect`` CLI, the API, the demo, the ablation): the checkpoint's stored ones, overridden key by key by what
the caller gives; ``detect_image`` runs it on one
image and, with a ``RefineConfig`` of mode "rgb" | "rgbd" (``conf/refine/``), refines and verifies every
hypothesis pool against the objects' view templates (``refine_templates``), optionally rescoring each
detection by its pose's verification (``rescored``); ``detect_frames`` does that
for BOP frames (writing overlays), and ``test_checkpoint`` adds the BOP results CSV and the evaluation
report of a whole split. Conventions as in ``ssd6d``: metres, OpenCV camera, xyxy boxes.
"""

from __future__ import annotations

import time
import warnings
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tqdm import tqdm

from ssd6d.data.bop import load_frames, load_models, write_detections_json, write_results_csv
from ssd6d.data.camera import scale_intrinsics
from ssd6d.eval.report import dataset_targets, evaluation_models, write_report
from ssd6d.eval.stages import StageObject, frame_stages, write_stage_report
from ssd6d.geometry.views import ViewConfig
from ssd6d.infer import DecoderConfig, HypothesisDetector
from ssd6d.infer.detections import Detections, select
from ssd6d.infer.overlay import draw_detections
from ssd6d.io import write_png
from ssd6d.model.checkpoint import model_from_checkpoint, read_checkpoint, resolve_checkpoint
from ssd6d.model.objects import checkpoint_object_names, models_for_checkpoint
from ssd6d.refine import RefineConfig, Templates, refine_and_select
from ssd6d.training.distributed import resolve_device

# Scaling K by other factors in x and y than this apart changes the pixels' aspect: worth a warning.
ANISOTROPY_TOLERANCE = 0.01


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint file read once (``read_checkpoint``): every door (``detect``, ``diagnose``, the API, the
    ablation, the test stage) takes this one value, and its parts (network, object models, stored settings,
    meta) are derived from it here."""

    path: Path
    payload: dict

    @classmethod
    def read(cls, checkpoint, device: str = "cpu", base_dir=None) -> LoadedCheckpoint:
        """``checkpoint``: a path (relative to ``base_dir``) or a shipped name (``resolve_checkpoint``), read
        onto ``device``; an already loaded one is returned as it is."""
        if isinstance(checkpoint, LoadedCheckpoint):
            return checkpoint
        device = resolve_device(device)  # before reading: a missing GPU is named as such, not as a bad file
        path = resolve_checkpoint(checkpoint, base_dir=base_dir)
        return cls(path, read_checkpoint(path, map_location=device))

    @property
    def stored(self) -> dict:
        """The decoding and refinement its test stage used (``checkpoint_inference``; ``{}`` when none)."""
        return checkpoint_inference(self.payload)

    @property
    def meta(self) -> dict:
        """The training meta plus ``names`` ``{obj_id: name}`` and ``inference`` (``stored``)."""
        return dict(self.payload["meta"], names=checkpoint_object_names(self.payload), inference=self.stored)


def build_detector(checkpoint, infer: DecoderConfig | Mapping | None = None, dataset_root=None,
                   models_subdir: str = "models", device: str = "cpu"):
    """The ``HypothesisDetector`` of a checkpoint (a ``LoadedCheckpoint``, a path or a shipped name,
    ``ssd6d.model.checkpoint.resolve_checkpoint``).
    ``infer``: the decoding settings, as ``starting_decoder`` reads them (a ``DecoderConfig``, whole, or a
    partial mapping over the ones the checkpoint's test stage used; None: those, else the defaults). The
    object models come from ``dataset_root/models_subdir`` when given, else from the checkpoint itself, else
    (a checkpoint without objects) from its training dataset (``models_for_checkpoint``). Returns
    (detector, meta, models) with ``LoadedCheckpoint.meta``."""
    loaded = LoadedCheckpoint.read(checkpoint, device)
    model = model_from_checkpoint(loaded.payload, resolve_device(device), str(loaded.path))
    models = models_for_checkpoint(loaded.payload, dataset_root, models_subdir, str(loaded.path))
    meta = loaded.meta
    views = ViewConfig.from_meta(meta)
    decoder = starting_decoder(meta["inference"], infer)
    detector = HypothesisDetector(model, meta["obj_ids"], models, views.views(), views.inplanes(), decoder,
                        image_size=meta["image_size"], tiles=meta.get("tiles", 1))
    return detector, meta, models


def checkpoint_inference(payload: dict) -> dict:
    """The decoding and refinement settings a checkpoint's test stage used, ``{"decoder": {...}, "refine":
    {...}}`` (``ssd6d.train`` stores them in ``extra["inference"]``); ``{}`` for checkpoints without."""
    return dict((payload.get("extra") or {}).get("inference") or {})


def starting_decoder(stored: Mapping, infer: DecoderConfig | Mapping | None = None) -> DecoderConfig:
    """The decoding a run starts from: a ``DecoderConfig`` as it is; else the checkpoint's ``stored`` decoder
    (``checkpoint_inference``; the defaults where it has none) with each key of the mapping ``infer`` over it
    (``{"score_threshold": 0.3}`` keeps the stored top_k and max_per_class)."""
    if isinstance(infer, DecoderConfig):
        return infer
    return DecoderConfig.of(merged(stored.get("decoder") or {}, infer or {}))


def starting_refine(stored: Mapping, refine: RefineConfig | Mapping | str | None = None) -> RefineConfig:
    """The refinement a run starts from: a ``RefineConfig`` as it is; else the checkpoint's ``stored``
    refinement (the defaults in mode "none" where it has none) with the mapping ``refine`` over it, key by key
    (nested too: ``{"rgb": {"n_rounds": 4}}``). A mode name ("rgb") is ``{"mode": "rgb"}``: the stored
    settings in that mode, as ``detect refine=rgb`` runs them."""
    if isinstance(refine, RefineConfig):
        return refine
    if isinstance(refine, str):
        refine = {"mode": refine}
    return RefineConfig.from_dict(merged(stored.get("refine") or {"mode": "none"}, refine or {}))


def merged(base: Mapping, given: Mapping) -> dict:
    """``base`` with every key of ``given`` over it; mappings under the same key are merged the same way."""
    return OmegaConf.to_container(OmegaConf.merge(base, given))


def refine_templates(models: dict, refine: RefineConfig) -> Templates | None:
    """The view templates of ``models`` that ``refine`` needs (None for mode "none"), built once, cached."""
    if refine.mode == "none":
        return None
    return Templates.build({i: m.mesh for i, m in models.items()}, refine.templates, refine.cache_dir)


def detect_image(detector: HypothesisDetector, rgb: np.ndarray, K: np.ndarray,
                 refine: RefineConfig = RefineConfig("none"),
                 templates: Templates | None = None, depth: torch.Tensor | None = None) -> Detections:
    """Detections of one (H, W, 3) uint8 image with intrinsics K (3, 3); with ``refine.mode`` "rgb" or "rgbd"
    every hypothesis of every pool is refined and verified (``ssd6d.refine``, against ``templates``) and
    each detection keeps its best-verified one (``depth`` (H, W) metres for "rgbd")."""
    return detect_stages(detector, rgb, K, refine, templates, depth)[1]


def detect_stages(detector: HypothesisDetector, rgb: np.ndarray, K: np.ndarray,
                  refine: RefineConfig = RefineConfig("none"),
                  templates: Templates | None = None,
                  depth: torch.Tensor | None = None) -> tuple[Detections, Detections]:
    """``detect_image``'s detections before and after refinement, ``(network, refined)``: the same detections in
    the same order (rescored, when ``refine.rescore``, in both). ``network`` holds the pools as decoded (best:
    the highest p(view) * p(in-plane)), ``refined`` the refined pools (best: verification's choice); for mode
    "none" both are the network's."""
    image = torch.from_numpy(rgb).permute(2, 0, 1).float() / 255.0
    (network,) = detector.detect(image[None], torch.as_tensor(K, dtype=torch.float32))
    if refine.mode == "none" or len(network) == 0:
        return network, network
    selection = refine_and_select(image, torch.as_tensor(K), network.pool_R, network.pool_t,
                                  network.obj_ids.tolist(), templates, refine, depth=depth,
                                  detection_scores=network.scores)
    refined = replace(network, pool_R=selection.pool_R.to(network.pool_R.dtype),
                      pool_t=selection.pool_t.to(network.pool_t.dtype),
                      pool_scores=network.pool_scores.gather(1, selection.kept), best=selection.index)
    if refine.rescore:  # the same stable sort of the same scores: both keep one order
        return rescored(network, selection.score), rescored(refined, selection.score)
    return network, refined


def rescored(detections: Detections, pose_scores: torch.Tensor) -> Detections:
    """``detections`` scored by their score times ``pose_scores`` (N,) (the verification of each one's chosen
    pose), sorted by the new score."""
    scores = detections.scores * pose_scores.to(detections.scores)
    return select(replace(detections, scores=scores), scores.argsort(descending=True, stable=True))


class StageGatherer:
    """What the stage report needs while ``detect_frames`` runs: the split's ``targets`` (BOP'19 records) and
    the errors' ``models`` (BOP's models_eval/ where there is one). ``add`` turns one frame's detections
    before and after refinement into ``records`` (``ssd6d.eval.stages.TargetStages``) and keeps the pools
    (``{"scene_id", "im_id", "network", "refined"}``, each Detections' fields) for offline re-verification."""

    def __init__(self, targets, models: dict):
        self.objects = {i: StageObject.of(m) for i, m in models.items()}
        self.targets = defaultdict(list)
        for target in targets:
            self.targets[(int(target["scene_id"]), int(target["im_id"]))].append(target)
        self.records, self.pools = [], []

    def add(self, frame, width: int, network: Detections, refined: Detections, height: int | None = None) -> None:
        self.records += frame_stages(frame, self.targets.get((frame.scene_id, frame.im_id), []), network, refined,
                                     self.objects, width, height)
        self.pools.append({"scene_id": frame.scene_id, "im_id": frame.im_id,
                           "network": {f.name: getattr(network, f.name) for f in fields(Detections)},
                           "refined": {f.name: getattr(refined, f.name) for f in fields(Detections)}})


def detect_frames(detector: HypothesisDetector, models: dict, frames, refine: RefineConfig = RefineConfig("none"),
                  overlay_dir=None, renderer=None, boxes: list | None = None,
                  stages: StageGatherer | None = None) -> tuple[list, object, float]:
    """Pose estimates (BOP ``PoseEstimate``, best pose per detection) of BOP ``frames``; ``refine`` as in
    ``detect_image`` (depth from each frame for "rgbd"). Overlays go to ``overlay_dir/<im_id>.png`` when
    given. Returns the estimates, the renderer of the overlays (created on first need, reusable) and the
    seconds spent detecting and refining (image reading and overlays excluded). ``boxes``, when given, gets
    each detection's network box appended (``ssd6d.data.bop.Detection2D``, in the estimates' order);
    ``stages``, when given, each frame's stage records."""
    templates = refine_templates(models, refine)
    estimates, seconds = [], 0.0
    for frame in tqdm(frames, desc="detect", unit="img"):
        rgb = (frame.read_rgb().permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        depth = frame.read_depth() if refine.mode == "rgbd" else None
        start = time.perf_counter()
        network, detections = detect_stages(detector, rgb, frame.K, refine, templates, depth)
        elapsed = time.perf_counter() - start
        seconds += elapsed
        estimates += detections.to_pose_estimates(frame.scene_id, frame.im_id, elapsed)
        if boxes is not None:
            boxes += detections.to_detections_2d(frame.scene_id, frame.im_id, elapsed)
        if stages is not None:
            stages.add(frame, rgb.shape[1], network, detections, rgb.shape[0])
        if overlay_dir is not None:
            renderer = renderer_for(renderer, models, rgb.shape[1], rgb.shape[0])
            picture = draw_detections(rgb, detections, frame.K, models, renderer)
            write_png(Path(overlay_dir) / f"{frame.scene_id:06d}_{frame.im_id:06d}.png", picture)
    return estimates, renderer, seconds


def test_checkpoint(checkpoint, dataset_root, out_dir, infer: DecoderConfig | Mapping | None, split: str = "test",
                    refine: RefineConfig | dict | str | None = None, names: dict[int, str] | None = None,
                    overlays: bool = True) -> dict:
    """Detect every frame of ``dataset_root/split`` with ``checkpoint`` (decoding and refining as ``infer`` and
    ``refine`` say over the checkpoint's stored settings, ``starting_decoder``, ``starting_refine``); writes ``out_dir/results.csv``,
    ``out_dir/detections.json`` (the network's 2D boxes), ``out_dir/overlays/``, the evaluation report
    ``out_dir/eval/`` (``ssd6d.eval.report``) and the stage report ``out_dir/eval/stages.md`` (and its
    ``targets.csv``, ``stage_recall.png``; ``ssd6d.eval.stages``). Returns the evaluation's dict with
    ``stages`` (the records) and ``stages_markdown`` ("" without any valid target)."""
    out_dir, root = Path(out_dir), Path(dataset_root)
    # the split's own models/ when it has them; else (e.g. a root with models_eval/ only) the checkpoint's
    models_root = dataset_root if (root / "models").is_dir() else None
    detector, meta, models = build_detector(checkpoint, infer, models_root)
    frames = load_frames(dataset_root, split)
    targets = [t for t in dataset_targets(root, frames) if t["obj_id"] in models]
    stages = StageGatherer(targets, load_models(root, evaluation_models(root)))
    boxes = []
    refine = starting_refine(meta["inference"], refine)
    estimates, renderer, _ = detect_frames(detector, models, frames, refine,
                                           out_dir / "overlays" if overlays else None, boxes=boxes, stages=stages)
    write_results_csv(out_dir / "results.csv", estimates)
    write_detections_json(out_dir / "detections.json", boxes)
    try:
        report = write_report(dataset_root, out_dir / "results.csv", out_dir / "eval", split=split, names=names,
                                  detections=out_dir / "detections.json")
    finally:
        if renderer is not None:
            renderer.close()
    stage_markdown = ""
    if stages.records:
        stage_markdown = write_stage_report(stages.records, out_dir / "eval", names or meta.get("names"))
    return dict(report, stages=stages.records, stages_markdown=stage_markdown)


def intrinsics_for(
    image_size: tuple[int, int], K: np.ndarray, size: tuple[int, int], source: str, scale: bool
) -> np.ndarray:
    """K for an image of ``image_size`` (W, H): ``K`` of ``size`` scaled to it (``scale``) or checked to match."""
    (width, height), (k_width, k_height) = image_size, size
    if (width, height) == (k_width, k_height):
        return K
    if not scale:
        raise ValueError(
            f"intrinsics {source} are for {k_width} x {k_height} images, but the image is {width} x {height}"
        )
    sx, sy = width / k_width, height / k_height
    if abs(sx / sy - 1.0) > ANISOTROPY_TOLERANCE:
        warnings.warn(
            f"intrinsics {source} are for {k_width} x {k_height} images; scaled to {width} x {height} by "
            f"{sx:.3g} in x and {sy:.3g} in y, which only holds if the images were resized that way "
            "(else give intrinsics=<camera.json> of this camera)", stacklevel=2)
    return scale_intrinsics(K, sx, sy)


def renderer_for(renderer, models, width: int, height: int):
    """``renderer`` resized to width x height, or a new one for ``models`` when None."""
    from ssd6d.render.renderer import Renderer  # OpenGL only when outlines are drawn

    if renderer is None:
        return Renderer({i: m.mesh for i, m in models.items()}, width, height)
    if (renderer.width, renderer.height) != (width, height):
        renderer.resize(width, height)
    return renderer

