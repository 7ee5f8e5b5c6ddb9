"""``python -m ssd6d.detect``: detect objects and their 6D poses in images with a trained checkpoint
(see conf/detect.yaml). Writes a BOP results CSV and, per image, an overlay PNG.

``checkpoint=`` is a .pt file or the name of a checkpoint shipped in the package (``checkpoint=lmo``, see
``ssd6d.model.checkpoint.resolve_checkpoint``); a checkpoint that carries its object models needs no dataset,
and with ``intrinsics=null`` the camera is the checkpoint's training K scaled to each image.

Decoding and refinement start from the settings a checkpoint was tested with, when it stores them
(``checkpoint_settings=true``): the shipped ``lmo`` detects as its published numbers were measured. What the
command line types (``refine=none``, ``infer.top_k=5``) still wins, key by key.
"""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import write_detections_json, write_results_csv
from ssd6d.infer.overlay import draw_detections
from ssd6d.io import IMAGE_EXTENSIONS, read_camera_json, read_depth_png, read_rgb, write_png
from ssd6d.model.checkpoint import read_checkpoint, resolve_checkpoint
from ssd6d.pipeline import (
    build_detector,
    checkpoint_inference,
    detect_image,
    intrinsics_for,
    refine_templates,
    renderer_for,
)
from ssd6d.refine import RefineConfig

ON_ERROR = ("skip", "stop")


def image_paths(path: Path) -> list[Path]:
    """The image itself, or a folder's images (sorted); FileNotFoundError / ValueError when there are none."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"input {path} is neither an image file nor a folder")
    images = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not images:
        raise ValueError(f"folder {path} holds no {'/'.join(IMAGE_EXTENSIONS)} images")
    return images


def image_id(path: Path, index: int) -> int:
    return int(path.stem) if path.stem.isdigit() else index


def read_depth(path: Path, depth_scale: float, size: tuple[int, int]) -> torch.Tensor:
    """(H, W) metres from a BOP depth PNG (value * depth_scale = mm); ValueError when unreadable or mis-sized."""
    depth = read_depth_png(path)
    if depth.shape[::-1] != tuple(size):
        raise ValueError(f"{path}: depth is {depth.shape[1]} x {depth.shape[0]}, the image {size[0]} x {size[1]}")
    return torch.from_numpy(depth.astype(np.float64) * depth_scale / 1000.0)


def detection_summary(detections, meta: dict, shown: int = 5) -> str:
    """": ape 0.91, can 0.55 (+3 more)" for the best ``shown`` detections, "" when there are none."""
    if not len(detections):
        return ""
    names = meta.get("names", {})
    pairs = list(zip(detections.obj_ids.tolist(), detections.scores.tolist()))[:shown]
    more = f" (+{len(detections) - shown} more)" if len(detections) > shown else ""
    return ": " + ", ".join(f"{names.get(i, i)} {score:.2f}" for i, score in pairs) + more


def typed_keys(overrides) -> set[str]:
    """The config keys that command-line overrides set: ``refine=rgb`` -> "refine", ``infer.top_k=5`` ->
    "infer.top_k" (Hydra's own override grammar)."""
    return {override.key_or_group for override in OverridesParser.create().parse_overrides(list(overrides))}


def starting_from(stored: dict, configured: DictConfig, group: str, typed: set[str]) -> dict:
    """The ``group`` settings ("infer" or "refine") to run: the checkpoint's ``stored`` ones over the
    ``configured`` group (which fills keys newer than the checkpoint), except every key under ``group`` that
    was ``typed``, which keeps its configured value. Selecting the refine group (``refine=none``) types its
    mode."""
    settings = OmegaConf.merge(configured, stored)
    for key in sorted(typed):
        if key == group and group == "refine":
            key = "refine.mode"
        if key.startswith(f"{group}."):
            name = key.removeprefix(f"{group}.")
            OmegaConf.update(settings, name, OmegaConf.select(configured, name), merge=False)
    return OmegaConf.to_container(settings, resolve=True)


def run_settings(cfg: DictConfig, checkpoint: Path, typed: set[str]) -> tuple[dict, dict, str]:
    """(decoding, refinement, where they came from) for ``cfg``: the infer and refine groups, or, with
    ``checkpoint_settings`` and a checkpoint that stores its test settings, those with ``typed`` on top."""
    infer, refine = (OmegaConf.to_container(cfg[group], resolve=True) for group in ("infer", "refine"))
    stored = checkpoint_inference(read_checkpoint(checkpoint)) if cfg.checkpoint_settings else {}
    if not stored:
        return infer, refine, "the infer and refine groups"
    if "decoder" in stored:
        infer = starting_from(stored["decoder"], cfg.infer, "infer", typed)
    if "refine" in stored:
        refine = starting_from(stored["refine"], cfg.refine, "refine", typed)
    mine = sorted(key for key in typed if key.split(".")[0] in ("infer", "refine"))
    return infer, refine, "the checkpoint's stored settings" + (f", with {', '.join(mine)} as typed" if mine else "")


def detect(cfg: DictConfig, typed: set[str] = frozenset()) -> Path:
    """Run the detector of ``cfg`` (conf/detect.yaml) over its input; returns the results CSV path.
    ``typed``: the config keys the command line set (``typed_keys``), which win over a checkpoint's stored
    settings.

    A failing image is reported and skipped (``on_error=skip``) or ends the run (``stop``); either way
    ``results.csv`` holds the estimates of every image done."""
    if cfg.on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {cfg.on_error!r}")
    checkpoint = resolve_checkpoint(cfg.checkpoint, base_dir=to_absolute_path("."))
    infer, refine, source = run_settings(cfg, checkpoint, typed)
    refine = RefineConfig.of(refine)
    if refine.mode == "rgbd" and not cfg.depth:
        raise ValueError("refine=rgbd needs depth=<folder of depth PNGs named like the images>")
    detector, meta, models = build_detector(
        checkpoint, infer,
        to_absolute_path(cfg.dataset_root) if cfg.dataset_root else None, cfg.models_subdir, cfg.device,
    )
    print(f"decoding (score >= {infer['score_threshold']}, top {infer['top_k']}) and refinement "
          f"({refine.mode}) from {source}")
    if cfg.intrinsics:
        source = to_absolute_path(cfg.intrinsics)
        K, *size = read_camera_json(source)
    else:
        source, K, size = "of the checkpoint", np.asarray(meta["K"], float), (meta["width"], meta["height"])
    intrinsics = partial(intrinsics_for, K=K, size=tuple(size), source=source, scale=not cfg.intrinsics)
    templates = refine_templates(models, refine)

    out_dir = Path(to_absolute_path(cfg.out_dir))
    paths = image_paths(Path(to_absolute_path(cfg.input)))
    renderer, estimates, boxes, failed = None, [], [], []
    try:
        for index, path in enumerate(paths):
            try:
                image_estimates, image_boxes, renderer = detect_one(cfg, detector, meta, models, path, index,
                                                                    intrinsics, (refine, templates), renderer, out_dir)
                estimates += image_estimates
                boxes += image_boxes
            except Exception as err:  # one bad image must not cost the others their results
                if cfg.on_error == "stop":
                    raise
                failed.append((path.name, err))
                print(f"{path.name}: skipped ({type(err).__name__}: {err})")
    finally:  # also when a run stops: the images done keep their results
        csv_path = out_dir / "results.csv"
        write_results_csv(csv_path, estimates)
        write_detections_json(out_dir / "detections.json", boxes)  # the network's 2D boxes, one per estimate
        print(f"{len(estimates)} pose estimates of {len(paths) - len(failed)} image(s): {csv_path}")
    if failed:
        print(f"{len(failed)} of {len(paths)} image(s) skipped (on_error=skip): {', '.join(n for n, _ in failed)}")
        if len(failed) == len(paths):
            name, err = failed[0]
            raise RuntimeError(f"every image of {cfg.input} failed; the first, {name}: {err}") from err
    return csv_path


def detect_one(cfg, detector, meta, models, path: Path, index: int, intrinsics, refinement, renderer, out_dir: Path):
    """Detect in one image (``refinement``: the RefineConfig and its templates) and write its overlay. Returns
    its pose estimates, their 2D detections (network boxes) and the (maybe new) renderer of the overlays."""
    rgb = read_rgb(path)
    height, width = rgb.shape[:2]
    K = intrinsics((width, height))
    depth = None
    if cfg.depth:
        depth = read_depth(Path(to_absolute_path(cfg.depth)) / f"{path.stem}.png", cfg.depth_scale, (width, height))
    start = time.perf_counter()
    detections = detect_image(detector, rgb, K, *refinement, depth)
    seconds = time.perf_counter() - start
    print(f"{path.name}: {len(detections)} detections in {seconds * 1e3:.0f} ms{detection_summary(detections, meta)}")
    if cfg.overlays:
        if cfg.render_outlines:
            renderer = renderer_for(renderer, models, width, height)
        write_png(out_dir / "overlays" / f"{path.stem}.png", draw_detections(rgb, detections, K, models, renderer))
    im_id = image_id(path, index)
    return (detections.to_pose_estimates(cfg.scene_id, im_id, seconds),
            detections.to_detections_2d(cfg.scene_id, im_id, seconds), renderer)


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="detect")
def main(cfg: DictConfig) -> str:
    return str(detect(cfg, typed_keys(HydraConfig.get().overrides.task)))


if __name__ == "__main__":
    main()
