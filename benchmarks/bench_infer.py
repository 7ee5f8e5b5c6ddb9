"""Decoding cost per image (threshold + batched NMS + V x R pose pool with box fit) for 1, 5 and 20
detections, next to the backbone forward it follows, on this CPU.

Network outputs are oracle outputs (``ssd6d.infer.oracle``) of N non-overlapping instances of the eight
LM-O objects, at level-3 views (337) and 19 in-plane bins, with each backbone's own default boxes.

    .venv/bin/python benchmarks/bench_infer.py [--lmo-dir $SSD6D_LMO_DIR] [--threads 1] [--repeats 20] [--box-fit 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import torch
from lmo_data import add_lmo_dir_argument, checked_lmo_dir

from ssd6d.data.bop import load_models
from ssd6d.geometry.views import inplane_angles, view_sphere
from ssd6d.infer import DecoderConfig, OutputDecoder
from ssd6d.infer.oracle import oracle_outputs
from ssd6d.model.backbone import build_backbone
from ssd6d.model.priors import DEFAULT_ASPECT_RATIOS, default_boxes, linear_scales

BACKBONES = (("mobilenetv3_small_100", 160), ("mobilenetv3_small_100", 299), ("inception_v4", 299))
WIDTH, HEIGHT = 640, 480


def median_seconds(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def grid_ground_truth(n: int, size: int, num_classes: int, num_views: int, num_inplanes: int) -> dict:
    """n boxes on a 5 x 4 grid of the S x S input (no two overlap), cycling through the classes."""
    cell = size / 5
    cols, rows = torch.arange(n) % 5, torch.arange(n) // 5
    lo = torch.stack([cols * cell, rows * cell], 1) + cell * 0.1
    boxes = torch.cat([lo, lo + cell * 0.8], 1).float()
    g = torch.Generator().manual_seed(n)
    return {
        "boxes": boxes,
        "labels": torch.arange(n) % num_classes + 1,
        "views": torch.randint(num_views, (n,), generator=g),
        "inplanes": torch.randint(num_inplanes, (n,), generator=g),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_dir_argument(parser, ("models_eval",))
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--box-fit", type=int, default=3, help="box_fit_iterations of the translations")
    args = parser.parse_args()
    lmo_dir = checked_lmo_dir(parser, args.lmo_dir, ("models_eval",))
    torch.set_num_threads(args.threads)
    models = load_models(lmo_dir, "models_eval")
    obj_ids = sorted(models)
    views, inplanes = view_sphere(3), inplane_angles()
    K = torch.tensor([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])

    print(
        f"torch threads: {args.threads}; {len(obj_ids)} classes, {len(views)} views x {len(inplanes)} in-plane, "
        f"pool 3 x 3 with {args.box_fit} box-fit iterations; median of {args.repeats} runs"
    )
    print(
        f"{'backbone':<24}{'S':>5}{'priors':>8}{'forward ms':>12}{'N':>4}{'decode ms':>11}{'decode/forward':>16}"
    )
    with tempfile.TemporaryDirectory() as cache:
        for name, size in BACKBONES:
            backbone = build_backbone(name).eval()
            image = torch.rand(1, 3, size, size)
            with torch.no_grad():
                forward = median_seconds(
                    lambda backbone=backbone, image=image: backbone(image), max(3, args.repeats // 4)
                )
            priors = default_boxes(
                backbone.feature_sizes(size), size, linear_scales(6), DEFAULT_ASPECT_RATIOS
            )
            decoder = OutputDecoder.from_models(
                priors,
                size,
                obj_ids,
                models,
                views,
                inplanes,
                DecoderConfig(cache_dir=None if cache is None else str(cache), score_threshold=0.5,
                              box_fit_iterations=args.box_fit),
            )
            for n in (1, 5, 20):
                gt = grid_ground_truth(n, size, len(obj_ids), len(views), len(inplanes))
                outputs = oracle_outputs(priors, [gt], len(obj_ids), len(views), len(inplanes))
                assert len(decoder.decode(outputs, K, (WIDTH, HEIGHT))[0]) == n
                decode = median_seconds(
                    lambda decoder=decoder, outputs=outputs: decoder.decode(outputs, K, (WIDTH, HEIGHT)),
                    args.repeats,
                )
                print(
                    f"{name:<24}{size:>5}{len(priors):>8}{forward * 1e3:>12.1f}{n:>4}{decode * 1e3:>11.2f}"
                    f"{decode / forward:>16.3f}"
                )


if __name__ == "__main__":
    main()
