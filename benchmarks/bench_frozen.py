"""The frozen backbone's CPU speed-ups side by side: a training step and a detection forward of the shipped
recipes' networks with the backbone run as it was (NCHW maps, BatchNorm layers as they are), on channels-last
maps (``SSD6D.channels_last_on_cpu``), and channels-last with the fixed layers' BatchNorm folded into their
convolutions (``FreezableBackbone.fold_fixed_norms``, ``ssd6d.model.folding``; both on by default).

    .venv/bin/python benchmarks/bench_frozen.py [--repeats 5] [--threads 1] [--crops 20]

Networks: the demo's (EfficientNet-Lite0 frozen at 128 px, 3 classes, 25 views, 5 in-plane bins, box pose crops
of 96 px) and +exp=lmo_cpu's (the same backbone at 256 px, 8 classes, 7 in-plane bins, per-class box pose head
with its box correction branch). The training step is forward + backward of batch 8 with ``--crops`` instance
boxes (the box pose head runs the backbone again on each, cut out at 96 px), the loss a sum of squares of every
output (the backward's shape, not the SSD-6D loss); the detection forward is one image with 16 boxes, no grad.
The settings are timed in turn within each repeat (the CPU's drift falls on all three); the median is reported,
and the largest difference of any output from the plain setting's, relative to its scale.
One thread, as both recipes train (``torch_threads: 1``: the other core composes the next batch).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from ssd6d.model.ssd6d import build_ssd6d

NETWORKS = {
    "demo": {"num_classes": 3, "num_views": 25, "num_inplanes": 5, "image_size": 128},
    "lmo_cpu": {"num_classes": 8, "num_views": 25, "num_inplanes": 7, "image_size": 256,
                "box_pose_per_class": True, "box_refine": True, "box_refine_features": "fine"},
}
SETTINGS = {  # name: (channels_last_on_cpu, fold_fixed_norms)
    "plain": (False, False),
    "channels-last": (True, False),
    "channels-last + folded": (True, True),
}


def build(network: str):
    torch.manual_seed(0)
    return build_ssd6d("efficientnet_lite0", pretrained=True, freeze_backbone=True, trainable_stages=0,
                       head_channels=128, box_pose="crop", box_pose_crop=96, **NETWORKS[network])


def use(model, channels_last: bool, fold: bool) -> None:
    model.channels_last_on_cpu, model.backbone.fold_fixed_norms = channels_last, fold


def instance_boxes(count: int, images: int, size: int, seed: int = 0) -> tuple[list, list]:
    """``count`` boxes of 15-45 % of the side spread over ``images`` images, and their classes (0..2)."""
    g = torch.Generator().manual_seed(seed)
    per_image = [count // images + (i < count % images) for i in range(images)]
    boxes, labels = [], []
    for n in per_image:
        wh = (torch.rand(n, 2, generator=g) * 0.3 + 0.15) * size
        xy = torch.rand(n, 2, generator=g) * (size - wh)
        boxes.append(torch.cat([xy, xy + wh], dim=1))
        labels.append(torch.randint(0, 3, (n,), generator=g))
    return boxes, labels


def outputs_of(model, images, boxes, labels) -> list[torch.Tensor]:
    out = model(images, boxes, labels)
    return [v for k, v in sorted(out.items()) if k != "pose_maps"]


def measure(network: str, repeats: int, crops: int) -> dict[str, tuple[float, float, float]]:
    """setting: (median training step ms, median detection ms, largest output difference from plain)."""
    model = build(network)
    size = NETWORKS[network]["image_size"]
    g = torch.Generator().manual_seed(1)
    train_images = torch.rand(8, 3, size, size, generator=g)
    detect_image = torch.rand(1, 3, size, size, generator=g)
    train_boxes, detect_boxes = instance_boxes(crops, 8, size), instance_boxes(16, 1, size, seed=1)

    def train_step():
        model.train()
        sum(o.float().square().mean() for o in outputs_of(model, train_images, *train_boxes)).backward()

    def detect():
        model.eval()
        with torch.no_grad():
            return outputs_of(model, detect_image, *detect_boxes)

    outputs = {}  # before any training step: those move the trainable layers' BatchNorm statistics
    for name, setting in SETTINGS.items():
        use(model, *setting)
        outputs[name] = detect()
    times = {name: ([], []) for name in SETTINGS}
    for repeat in range(repeats + 1):  # the first round warms oneDNN's kernels and the folded copy up
        for name, setting in SETTINGS.items():
            use(model, *setting)
            for fn, kept in ((train_step, times[name][0]), (detect, times[name][1])):
                started = time.perf_counter()
                fn()
                if repeat:
                    kept.append(1000 * (time.perf_counter() - started))
            model.zero_grad(set_to_none=True)
    return {name: (statistics.median(times[name][0]), statistics.median(times[name][1]),
                   max(float((a - b).abs().max() / b.abs().max().clamp_min(1e-6))
                       for a, b in zip(outputs[name], outputs["plain"]))) for name in SETTINGS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--crops", type=int, default=20, help="instance boxes per training batch of 8")
    parser.add_argument("--networks", nargs="+", default=list(NETWORKS), choices=list(NETWORKS))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), median of {args.repeats}; "
          f"training step: batch 8, {args.crops} crops; detection: 1 image, 16 boxes")
    print(f"{'network':<9}{'setting':<24}{'train step ms':>15}{'detect ms':>11}{'max rel. diff':>15}")
    for network in args.networks:
        for name, (train_ms, detect_ms, difference) in measure(network, args.repeats, args.crops).items():
            print(f"{network:<9}{name:<24}{train_ms:>15.0f}{detect_ms:>11.0f}{difference:>15.1e}", flush=True)


if __name__ == "__main__":
    main()
