"""``python -m ssd6d.detect``: detect objects and their 6D poses in images with a trained checkpoint
(see conf/detect.yaml). Writes a BOP results CSV and, per image, an overlay PNG.

``checkpoint=`` is a .pt file or the name of a checkpoint shipped in the package (``checkpoint=lmo``, see
``ssd6d.model.checkpoint.resolve_checkpoint``); a checkpoint that carries its object models needs no dataset,
and with ``intrinsics=null`` the camera is the checkpoint's training K scaled to each image.

Decoding and refinement start from the settings a checkpoint was tested with, when it stores them
(``checkpoint_settings=true``): the shipped ``lmo`` detects as its published numbers were measured. What the
command line types (``refine=none``, ``infer.top_k=5``) still wins, key by key: the rule of the Python API too
(``ssd6d.pipeline.starting_decoder``, ``starting_refine``), and images, depth and K are checked by the same
functions (``ssd6d.inputs``).

Images are numbered as BOP's ``im_id``: a numeric name is its number (``000003.png`` -> 3); the others, in
sorted order, their place in the folder, moved past any number a name already holds. ``image_ids.csv``
beside ``results.csv`` maps each number to its file.

A video (``input=clip.mp4``, ``ssd6d.video.VIDEO_EXTENSIONS``) or a camera (``input=0``, an integer: OpenCV's
camera index) is detected frame by frame through the same per-image step: frame i is im_id i, and the
overlays become one video, ``<stem>_poses.mp4`` (``camera0_poses.mp4``), at the source's frame rate. Its K is
found as for images: ``intrinsics=`` a camera.json of the frames' size, else the checkpoint's K scaled to
it (the right K only when the video was filmed with the training camera, or that camera's image resized). A
camera runs until Ctrl-C, which keeps the results and the video of the frames done; a frame skipped
(``on_error=skip``) is missing from the video, its number from results.csv.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.utils import to_absolute_path
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import write_detections_json, write_results_csv
from ssd6d.environment import use_threads
from ssd6d.infer.overlay import draw_detections
from ssd6d.inputs import check_writable_folder, checked_depth, checked_image
from ssd6d.io import IMAGE_EXTENSIONS, read_camera_json, read_depth_metres, write_atomic, write_png
from ssd6d.pipeline import (
    LoadedCheckpoint,
    build_detector,
    detect_image,
    intrinsics_for,
    refine_templates,
    renderer_for,
    starting_decoder,
    starting_refine,
)
from ssd6d.refine import RefineConfig
from ssd6d.video import (
    VIDEO_EXTENSIONS,
    CameraNotFoundError,
    VideoSource,
    VideoWriter,
    is_video_file,
    open_video,
)

ON_ERROR = ("skip", "stop")


def image_paths(path: Path) -> list[Path]:
    """The image itself, or a folder's images (sorted); FileNotFoundError / ValueError when there are none."""
    if path.is_file():
        return [path]
    if not path.is_dir():
        raise FileNotFoundError(f"input {path} is neither an image file nor a folder (nor a "
                                f"{'/'.join(VIDEO_EXTENSIONS)} video, nor a camera index such as input=0)")
    images = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS)
    if not images:
        raise ValueError(f"folder {path} holds no {'/'.join(IMAGE_EXTENSIONS)} images")
    return images


def scene_id_of(scene_id: int | None, input_path: Path) -> int:
    """The results' ``scene_id``: the one given, else that of a BOP scene's image folder
    (``<split>/000002/rgb`` -> 2, so ``evaluate`` finds its images), else 0."""
    if scene_id is not None:
        return int(scene_id)
    folder = input_path if input_path.is_dir() else input_path.parent
    return int(folder.parent.name) if folder.name in ("rgb", "gray") and folder.parent.name.isdigit() else 0


def image_ids(paths: list[Path]) -> list[int]:
    """One distinct ``im_id`` per image of ``paths`` (sorted): a numeric name's number; any other name its
    index in ``paths``, moved up past the numbers already held, so that two images never share one. Two
    numeric names of one number (``1.png``, ``0001.png``) are a ValueError naming both."""
    numbered = {}
    for path in (p for p in paths if p.stem.isdigit()):
        if int(path.stem) in numbered:
            raise ValueError(f"{numbered[int(path.stem)].name} and {path.name} are both image {int(path.stem)}; "
                             "rename one (results.csv tells images apart by their number)")
        numbered[int(path.stem)] = path
    held = set(numbered)
    ids, last = [], -1
    for index, path in enumerate(paths):
        if path.stem.isdigit():
            ids.append(int(path.stem))
            continue
        number = max(index, last + 1)
        while number in held:
            number += 1
        held.add(number)
        ids.append(last := number)
    return ids


def write_image_ids(path: Path, paths: list[Path], ids: list[int]) -> None:
    """``im_id,file`` rows: which image each number of ``results.csv`` stands for."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(("im_id", "file"))
    writer.writerows(zip(ids, (p.name for p in paths)))
    write_atomic(path, buffer.getvalue().encode())


def read_depth(path: Path, depth_scale: float, size: tuple[int, int]) -> torch.Tensor:
    """(H, W) metres from a BOP depth PNG (value * depth_scale = mm), checked as every door checks depth
    (``ssd6d.inputs.checked_depth``); ValueError naming the file when unreadable, mis-sized or implausible."""
    return checked_depth(read_depth_metres(path, depth_scale), size, str(path))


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


def typed_settings(configured: DictConfig, group: str, typed: set[str]) -> dict:
    """The ``group`` settings ("infer" or "refine") the command line typed, as a partial mapping of their
    configured values (``infer.top_k=5`` -> ``{"top_k": 5}``); selecting the refine group (``refine=rgb``) types
    its mode, and the cache folder (``paths.cache_dir``, which both groups' cache_dir name) types theirs."""
    given = OmegaConf.create()
    for key in sorted(typed):
        if key == group == "refine":
            key = "refine.mode"
        if key == "paths.cache_dir":
            key = f"{group}.cache_dir"
        if key.startswith(f"{group}."):
            key = key.removeprefix(f"{group}.")
            value = OmegaConf.select(configured, key)  # resolved here: given has none of the config's roots
            OmegaConf.update(given, key, OmegaConf.to_container(value, resolve=True) if OmegaConf.is_config(value)
                             else value, merge=False)
    return OmegaConf.to_container(given)


def run_settings(cfg: DictConfig, checkpoint: LoadedCheckpoint, typed: set[str]) -> tuple[dict, dict, str]:
    """(decoding, refinement, where they came from) for ``cfg``: with ``checkpoint_settings`` and a checkpoint
    that stores its test settings, those with the ``typed`` keys over them (the API's rule,
    ``starting_decoder``, ``starting_refine``); else the infer and refine groups."""
    stored = checkpoint.stored if cfg.checkpoint_settings else {}
    if stored:
        infer, refine = (typed_settings(cfg[group], group, typed) for group in ("infer", "refine"))
        mine = sorted(key for key in typed if key.split(".")[0] in ("infer", "refine"))
        source = "the checkpoint's stored settings" + (f", with {', '.join(mine)} as typed" if mine else "")
    else:
        infer, refine = (OmegaConf.to_container(cfg[group], resolve=True) for group in ("infer", "refine"))
        source = "the infer and refine groups"
    return asdict(starting_decoder(stored, infer)), asdict(starting_refine(stored, refine)), source


@dataclass(frozen=True)
class InputFrame:
    """One picture to detect in: ``name`` shown in messages, ``stem`` naming its overlay PNG and depth file,
    ``im_id`` its number in results.csv, ``read()`` its (H, W, 3) uint8 RGB, checked (it raises for a bad one)."""

    name: str
    stem: str
    im_id: int
    read: Callable[[], np.ndarray]


def image_frames(paths: list[Path]) -> list[InputFrame]:
    """The frames of image files, numbered by ``image_ids``; each file is read when its turn comes."""
    return [InputFrame(p.name, p.stem, im_id, partial(checked_image, p)) for p, im_id in zip(paths, image_ids(paths))]


def video_frames(video: VideoSource) -> Iterable[InputFrame]:
    """The frames of a video or camera as they are decoded: frame i is im_id i."""
    for index, rgb in enumerate(video.frames()):
        yield InputFrame(f"frame {index}", f"{index:06d}", index,
                         partial(checked_image, rgb, f"{video.name} frame {index}"))


def is_camera_index(given) -> bool:
    """``input=0`` (Hydra reads an integer): a camera, not a file."""
    return isinstance(given, int) and not isinstance(given, bool)


def detect(cfg: DictConfig, typed: set[str] = frozenset()) -> Path:
    """Run the detector of ``cfg`` (conf/detect.yaml) over its input; returns the results CSV path.
    ``typed``: the config keys the command line set (``typed_keys``), which win over a checkpoint's stored
    settings.

    A failing image is reported and skipped (``on_error=skip``) or ends the run (``stop``); either way
    ``results.csv`` (and a video's overlaid video) holds the estimates of every image done."""
    if cfg.on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {cfg.on_error!r}")
    out_dir = check_writable_folder(to_absolute_path(cfg.out_dir))  # before any work: none of it is lost
    threads = use_threads(cfg.threads)
    camera = is_camera_index(cfg.input)
    input_path = None if camera else Path(to_absolute_path(cfg.input))
    # Opened before the checkpoint is read: a missing camera or an unreadable video costs no wait.
    video = open_video(cfg.input if camera else input_path) if camera or is_video_file(input_path) else None
    paths = [] if video else image_paths(input_path)
    scene_id = (cfg.scene_id or 0) if camera else scene_id_of(cfg.scene_id, input_path)
    checkpoint = LoadedCheckpoint.read(cfg.checkpoint, cfg.device, base_dir=to_absolute_path("."))
    infer, refine, source = run_settings(cfg, checkpoint, typed)
    refine = RefineConfig.of(refine)
    if refine.mode == "rgbd" and not cfg.depth:
        raise ValueError("refine=rgbd needs depth=<folder of depth PNGs named like the images>")
    detector, meta, models = build_detector(
        checkpoint, infer,
        to_absolute_path(cfg.dataset_root) if cfg.dataset_root else None, cfg.models_subdir, cfg.device,
    )
    print(f"decoding (score >= {infer['score_threshold']}, top {infer['top_k']}) and refinement "
          f"({refine.mode}) from {source}; {threads} CPU thread(s)")
    if cfg.intrinsics:
        source = to_absolute_path(cfg.intrinsics)
        K, *size = read_camera_json(source)
    else:
        source, K, size = "of the checkpoint", np.asarray(meta["K"], float), (meta["width"], meta["height"])
    intrinsics = partial(intrinsics_for, K=K, size=tuple(size), source=source, scale=not cfg.intrinsics)
    templates = refine_templates(models, refine)

    if video:
        frames = video_frames(video)
    else:
        frames = image_frames(paths)
        write_image_ids(out_dir / "image_ids.csv", paths, [f.im_id for f in frames])
    video_out = VideoWriter(out_dir / f"{video.stem}_poses.mp4", video.fps) if video and cfg.overlays else None

    def keep_overlay(frame: InputFrame, picture: np.ndarray) -> None:
        if video_out is not None:
            video_out.write(picture)
        else:
            write_png(out_dir / "overlays" / f"{frame.stem}.png", picture)

    progress = tqdm(frames, total=video.frame_count, desc=video.name, unit="frame") if video else None
    renderer, estimates, boxes, failed, done = None, [], [], [], 0
    started = time.perf_counter()
    try:
        for frame in progress if video else frames:
            try:
                image_estimates, image_boxes, renderer, line = detect_one(
                    cfg, detector, meta, models, frame, scene_id, intrinsics, (refine, templates), renderer,
                    keep_overlay)
            except Exception as err:  # one bad image must not cost the others their results
                if cfg.on_error == "stop":
                    raise
                failed.append((frame.name, err))
                tqdm.write(f"{frame.name}: skipped ({type(err).__name__}: {err})")
                continue
            estimates += image_estimates
            boxes += image_boxes
            done += 1
            if video:
                progress.set_postfix_str(f"{len(image_estimates)} detections", refresh=False)
            else:
                print(line)
    except KeyboardInterrupt:  # how a camera stream ends
        if not (video and video.live):
            raise
        tqdm.write(f"{video.name}: stopped (Ctrl-C)")
    finally:  # also when a run stops: the images done keep their results
        seconds = time.perf_counter() - started
        if progress is not None:
            progress.close()
        csv_path = out_dir / "results.csv"
        write_results_csv(csv_path, estimates)
        write_detections_json(out_dir / "detections.json", boxes)  # the network's 2D boxes, one per estimate
        print(f"{len(estimates)} pose estimates of {done} image(s): {csv_path}")
        if video_out is not None and (written := video_out.close()):
            print(f"overlaid video of {video_out.count} frame(s): {written}")
        if video:
            print(f"{done} frame(s) in {seconds:.1f} s: {done / max(seconds, 1e-9):.2f} frames/s")
    if video and not (done or failed):
        raise ValueError(f"input {video.name}: OpenCV decoded no frame of it")
    if failed:
        print(f"{len(failed)} of {done + len(failed)} image(s) skipped (on_error=skip): "
              f"{', '.join(n for n, _ in failed)}")
        if not done:
            name, err = failed[0]
            raise RuntimeError(f"every image of {cfg.input} failed; the first, {name}: {err}") from err
    return csv_path


def detect_one(cfg, detector, meta, models, frame: InputFrame, scene_id: int, intrinsics, refinement, renderer,
               keep_overlay):
    """Detect in one frame (``refinement``: the RefineConfig and its templates) and hand its overlay to
    ``keep_overlay(frame, picture)``. Returns its pose estimates, their 2D detections (network boxes), the
    (maybe new) renderer of the overlays and a line that sums it up."""
    rgb = frame.read()
    height, width = rgb.shape[:2]
    K = intrinsics((width, height))
    depth = None
    if cfg.depth:
        depth = read_depth(Path(to_absolute_path(cfg.depth)) / f"{frame.stem}.png", cfg.depth_scale, (width, height))
    start = time.perf_counter()
    detections = detect_image(detector, rgb, K, *refinement, depth)
    seconds = time.perf_counter() - start
    line = f"{frame.name}: {len(detections)} detections in {seconds * 1e3:.0f} ms{detection_summary(detections, meta)}"
    if cfg.overlays:
        if cfg.render_outlines:
            renderer = renderer_for(renderer, models, width, height)
        keep_overlay(frame, draw_detections(rgb, detections, K, models, renderer))
    ids = (scene_id, frame.im_id)
    return detections.to_pose_estimates(*ids, seconds), detections.to_detections_2d(*ids, seconds), renderer, line


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="detect")
def main(cfg: DictConfig) -> str:
    try:
        return str(detect(cfg, typed_keys(HydraConfig.get().overrides.task)))
    except CameraNotFoundError as err:  # a usage error: the message alone, no traceback
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    main()
