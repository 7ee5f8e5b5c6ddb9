"""Training speed and memory: steps/s of ``Trainer.train_step`` (Kornia augmentation, forward, SSD-6D loss,
backward, Adam step) and the process's peak resident memory, for each backbone at its default input size.

    .venv/bin/python benchmarks/bench_train.py [--backbones mobilenetv3_small_100 inception_v4] [--batch 8]
                                               [--steps 3] [--threads N] [--device cpu]

Each backbone runs in a fresh process, so its peak RSS (``resource.getrusage`` maxrss) is its own; "rss
built" is the RSS once the model, optimiser and batch exist, "peak" the maximum over the timed steps. Heads
are sized for LM-O (8 classes, 337 views, 19 in-plane bins); random images with two instances each, targets
assigned beforehand (in training the DataLoader workers do it, in parallel with the step). Rendering is not
included (see bench_render.py). Steps/s is from the median step after one warm-up step.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time

import torch

NUM_CLASSES, NUM_VIEWS, NUM_INPLANES = 8, 337, 19


def random_samples(batch: int, size: int) -> list[dict]:
    g = torch.Generator().manual_seed(0)
    boxes = torch.tensor([[0.1, 0.1, 0.45, 0.5], [0.5, 0.4, 0.9, 0.95]]) * size
    return [{"image": torch.rand(3, size, size, generator=g), "boxes": boxes, "labels": torch.tensor([1, 5]),
             "views": torch.tensor([10, 200]), "inplanes": torch.tensor([3, 9])} for _ in range(batch)]


def max_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def measure(backbone: str, batch: int, steps: int, device: str, threads: int | None, run_dir: str) -> dict:

    from ssd6d.data.augment import PhotometricAugment
    from ssd6d.loss import SSD6DLoss
    from ssd6d.model.ssd6d import build_ssd6d
    from ssd6d.training.batches import CollateWithTargets
    from ssd6d.training.distributed import DistributedContext
    from ssd6d.training.loop import Trainer, TrainSettings

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    size = 299 if backbone == "inception_v4" else 160
    context = DistributedContext(0, 1, 0, torch.device(device))
    model = build_ssd6d(backbone, NUM_CLASSES, NUM_VIEWS, NUM_INPLANES, size).to(context.device)
    collate = CollateWithTargets(model.priors(size))
    started = time.perf_counter()
    batch_data = collate(random_samples(batch, size))
    collate_s = time.perf_counter() - started
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)
    trainer = Trainer(model, SSD6DLoss(), optimizer, None, PhotometricAugment(), None, None,
                      model.priors(size), context, run_dir, {}, {}, TrainSettings(progress=False))
    rss_built = max_rss_mib()
    times = []
    for _ in range(steps + 1):
        started = time.perf_counter()
        trainer.train_step(batch_data)
        if context.device.type == "cuda":
            torch.cuda.synchronize()
        times.append(time.perf_counter() - started)
    step_s = statistics.median(times[1:])
    return {"backbone": backbone, "size": size, "batch": batch, "boxes": model.num_default_boxes(size),
            "threads": torch.get_num_threads(), "step_s": step_s, "steps_per_s": 1 / step_s,
            "images_per_s": batch / step_s, "collate_s": collate_s, "rss_built_mib": rss_built,
            "rss_peak_mib": max_rss_mib()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backbones", nargs="+", default=["mobilenetv3_small_100", "inception_v4"])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=3, help="timed steps (after one warm-up step)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: measure this backbone, print JSON
    args = parser.parse_args()
    if args.one:
        import tempfile

        with tempfile.TemporaryDirectory() as run_dir:
            print(json.dumps(measure(args.one, args.batch, args.steps, args.device, args.threads, run_dir)))
        return

    print(f"torch {torch.__version__}, device {args.device}, batch {args.batch}, median of {args.steps} steps "
          "after 1 warm-up; C=8 V=337 R=19")
    print(f"{'backbone':<24}{'size':>5}{'boxes':>7}{'threads':>8}{'s/step':>8}{'steps/s':>9}{'img/s':>8}"
          f"{'targets s':>10}{'rss built MiB':>14}{'peak MiB':>10}")
    for backbone in args.backbones:
        command = [sys.executable, __file__, "--one", backbone, "--batch", str(args.batch), "--steps",
                   str(args.steps), "--device", args.device]
        if args.threads:
            command += ["--threads", str(args.threads)]
        r = json.loads(subprocess.run(command, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
        print(f"{r['backbone']:<24}{r['size']:>5}{r['boxes']:>7}{r['threads']:>8}{r['step_s']:>8.2f}"
              f"{r['steps_per_s']:>9.3f}{r['images_per_s']:>8.2f}{r['collate_s']:>10.3f}"
              f"{r['rss_built_mib']:>14.0f}{r['rss_peak_mib']:>10.0f}", flush=True)


if __name__ == "__main__":
    main()
