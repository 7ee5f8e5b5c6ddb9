"""The shipped recipes' training step as ``Trainer.train_step`` runs it (photometric augmentation, forward
with the box pose head on jittered instance boxes, SSD-6D loss on assigned targets, backward, Adam step), side
by side:

- the SSD heads with or without their own view and in-plane outputs (``model.ssd_pose``; with a box pose
  head the pool's views come from that head, and the SSD heads' are only trained and measured);
- the augmentation as Kornia runs it (each op on the whole batch, kept by its probability) or on each op's
  chosen images only (``PhotometricAugment(chosen_only=True)``, the default).

    .venv/bin/python benchmarks/bench_train_step.py [--repeats 5] [--threads 1] [--networks demo lmo_cpu]

Networks as ``benchmarks/bench_frozen.py``'s (the demo's at 128 px with 3 objects, +exp=lmo_cpu's at 256 px
with 8); a batch of 8 random images with 2-4 instances each, their targets assigned beforehand (in training
the composer thread does it, on the other core). The settings are timed in turn within each repeat, so the
CPU's drift falls on all of them; the median step and its parts (augmentation, forward and loss, backward and
Adam) are reported. One thread, as both recipes train (``torch_threads: 1``).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from ssd6d.data.augment import PhotometricAugment
from ssd6d.data.targets import assign_targets_batch
from ssd6d.loss import SSD6DLoss
from ssd6d.model.box_pose import TRAINING_JITTER
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.training.batches import instance_pose_targets

NETWORKS = {
    "demo": {"num_classes": 3, "num_views": 25, "num_inplanes": 5, "image_size": 128},
    "lmo_cpu": {"num_classes": 8, "num_views": 25, "num_inplanes": 7, "image_size": 256,
                "box_pose_per_class": True, "box_refine": True, "box_refine_features": "fine"},
}
SETTINGS = {  # name: (ssd_pose, augmentation on the chosen images only)
    "as before": (True, False),
    "augment chosen only": (True, True),
    "+ SSD heads w/o views": (False, True),
}


def build(network: str, ssd_pose: bool):
    torch.manual_seed(0)
    return build_ssd6d("efficientnet_lite0", pretrained=True, freeze_backbone=True, trainable_stages=0,
                       head_channels=128, box_pose="crop", box_pose_crop=96, ssd_pose=ssd_pose,
                       **NETWORKS[network])


def batch(network: str, model) -> tuple[torch.Tensor, list[dict], object]:
    """8 random images with 2-4 instances of 15-45 % of the side each, and their assigned targets."""
    spec = NETWORKS[network]
    size = spec["image_size"]
    g = torch.Generator().manual_seed(1)
    ground_truth = []
    for _ in range(8):
        n = int(torch.randint(2, 5, (1,), generator=g))
        wh = (torch.rand(n, 2, generator=g) * 0.3 + 0.15) * size
        xy = torch.rand(n, 2, generator=g) * (size - wh)
        ground_truth.append({"boxes": torch.cat([xy, xy + wh], dim=1),
                             "labels": torch.randint(1, spec["num_classes"] + 1, (n,), generator=g),
                             "views": torch.randint(0, spec["num_views"], (n,), generator=g),
                             "inplanes": torch.randint(0, spec["num_inplanes"], (n,), generator=g)})
    images = torch.rand(8, 3, size, size, generator=g)
    return images, ground_truth, assign_targets_batch(model.priors(size), ground_truth)


def measure(network: str, repeats: int) -> dict[str, dict[str, float]]:
    """setting: median ms of the step and of its parts."""
    runs = {}
    for name, (ssd_pose, chosen_only) in SETTINGS.items():
        model = build(network, ssd_pose).train()
        runs[name] = (model, torch.optim.Adam([p for p in model.parameters() if p.requires_grad], 1e-4),
                      PhotometricAugment(chosen_only=chosen_only), batch(network, model))
    loss_fn, times = SSD6DLoss(), {name: [] for name in SETTINGS}
    for repeat in range(repeats + 1):  # the first round warms oneDNN's kernels and the folded copies up
        for name, (model, optimizer, augment, (images, ground_truth, targets)) in runs.items():
            torch.manual_seed(repeat)
            started = time.perf_counter()
            with torch.no_grad():
                augmented = augment(images)
            augmented_at = time.perf_counter()
            boxes, classes, box_targets = instance_pose_targets(ground_truth, "cpu", TRAINING_JITTER,
                                                                model.box_pose.reference_boxes)
            losses = loss_fn(model(augmented, boxes, classes), targets, box_targets)
            forward_at = time.perf_counter()
            optimizer.zero_grad(set_to_none=True)
            losses["total"].backward()
            optimizer.step()
            done = time.perf_counter()
            if repeat:
                times[name].append((done - started, augmented_at - started, forward_at - augmented_at,
                                    done - forward_at))
    parts = ("step", "augment", "forward + loss", "backward + Adam")
    return {name: {part: 1000 * statistics.median(t[i] for t in times[name]) for i, part in enumerate(parts)}
            for name in SETTINGS}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--networks", nargs="+", default=list(NETWORKS), choices=list(NETWORKS))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} thread(s), median of {args.repeats} steps (ms)")
    columns = {"step": 8, "augment": 9, "forward + loss": 16, "backward + Adam": 17}
    print(f"{'network':<9}{'setting':<24}" + "".join(f"{name:>{width}}" for name, width in columns.items()))
    for network in args.networks:
        for name, ms in measure(network, args.repeats).items():
            cells = "".join(f"{ms[part]:>{width}.0f}" for part, width in columns.items())
            print(f"{network:<9}{name:<24}{cells}", flush=True)


if __name__ == "__main__":
    main()
