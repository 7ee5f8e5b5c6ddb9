"""One real LM-O frame through the shipped ``checkpoint=lmo`` (or others, ``--checkpoint``, each in turn) as ``python -m ssd6d.detect`` runs it, with its stored
settings and with others side by side, in one run (same process, same frame, same templates).

    PYOPENGL_PLATFORM=egl .venv/bin/python benchmarks/bench_frame.py [--lmo-dir $SSD6D_LMO_DIR] [--repeats 2]
        [--checkpoint lmo] [--checkpoint old.pt ...] [--setting 'name:refine.preselect=12,infer.top_views=25' ...]

Each setting is the checkpoint's stored decoding and refinement with the given keys on top (``infer.*``,
``refine.*``, dotted as on the command line). Time: ``ssd6d.pipeline.detect_image`` (network, decoding,
refinement, verification, depth search), the best of the repeats after a warm-up, with two torch threads (the
machine's two cores). Prints the detections and the hypotheses refined per setting.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import torch
from lmo_data import add_lmo_dir_argument, checked_lmo_dir
from omegaconf import OmegaConf

from ssd6d.data.bop import load_frames
from ssd6d.model.checkpoint import read_checkpoint, resolve_checkpoint
from ssd6d.pipeline import build_detector, checkpoint_inference, detect_image, refine_templates
from ssd6d.refine import RefineConfig

NEEDS = ("models", "test")
STORED = "stored:"


def settings(stored: dict, spec: str) -> tuple[str, dict, dict]:
    """(name, decoding, refinement) of ``name:key=value,...`` over the stored settings."""
    name, _, pairs = spec.partition(":")
    config = OmegaConf.create({"infer": stored.get("decoder", {}), "refine": stored.get("refine", {})})
    config = OmegaConf.to_container(OmegaConf.merge(config, OmegaConf.from_dotlist(list(filter(None, pairs.split(","))))))
    return name, config["infer"], config["refine"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_dir_argument(parser, NEEDS)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--frame", type=int, default=0, help="index of the frame in the slice")
    parser.add_argument("--setting", action="append", default=[], help="name:key=value,... (repeatable)")
    parser.add_argument("--checkpoint", action="append", default=[], help="a shipped name or a path (repeatable; "
                        "default: lmo); each runs every setting over its own stored ones")
    args = parser.parse_args()
    lmo_dir = checked_lmo_dir(parser, args.lmo_dir, NEEDS)
    torch.set_num_threads(2)
    frame = load_frames(lmo_dir)[args.frame]
    rgb = (frame.read_rgb().permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    print(f"frame {frame.scene_id}/{frame.im_id} ({rgb.shape[1]} x {rgb.shape[0]}), torch threads "
          f"{torch.get_num_threads()}, best of {args.repeats} after a warm-up\n")
    print("| checkpoint | setting | detections | hypotheses refined | s per frame |\n|---|---|---|---|---|")
    for checkpoint, spec in ((c, s) for c in args.checkpoint or ["lmo"] for s in [STORED, *args.setting]):
        stored = checkpoint_inference(read_checkpoint(resolve_checkpoint(checkpoint)))
        name, infer, refine = settings(stored, spec)
        detector, _, models = build_detector(checkpoint, infer)
        refine = RefineConfig.of(refine)
        templates = refine_templates(models, refine)
        detections = detect_image(detector, rgb, frame.K, refine, templates)  # warm-up
        best = np.inf
        for _ in range(args.repeats):
            start = time.perf_counter()
            detections = detect_image(detector, rgb, frame.K, refine, templates)
            best = min(best, time.perf_counter() - start)
        pool = detector.decoder.pool_size
        refined = min(pool, refine.preselect) if refine.preselect else pool
        print(f"| {checkpoint} | {name.removesuffix(':') or spec} ({spec.partition(':')[2] or 'as stored'}) | {len(detections)} | "
              f"{len(detections)} x {refined} | {best:.2f} |", flush=True)


if __name__ == "__main__":
    main()
