"""Composed training batches: images/s of ``ComposedBatches`` (composition + target assignment) against the
images/s a training step consumes (the demo's network: frozen EfficientNet-Lite0, two-layer heads), at
the demo size (128 px, its three models, level-1 views) and at 300 x 300, on one intra-op thread (the
demo's setting on two cores); the whole loop also with two.

The view bank is rendered once first (its time is printed, then it is cached in a temporary folder and
excluded from the rates). "with prefetch" is the whole loop as training runs it: the next batch composed in
a background thread during the step, so the ratio that matters is composition rate / consumption rate.
Run: python benchmarks/bench_compose.py [steps]   (no data needed: the demo models shipped in the package)
"""

import argparse
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.configs import CONF_DIR
from ssd6d.data.augment import PhotometricAugment
from ssd6d.loss import SSD6DLoss
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.training.batches import CollateWithTargets, ComposedBatches
from ssd6d.training.data_source import SyntheticTrainingData
from ssd6d.training.distributed import DistributedContext
from ssd6d.training.loop import Trainer, TrainSettings

SETTINGS = {  # name: (image size, batch size, backbone)
    "demo, 128 px": (128, 8, "efficientnet_lite0"),
    "300 x 300": (300, 8, "efficientnet_lite0"),
}


def data_for(image_size: int, cache_dir: str) -> SyntheticTrainingData:
    demo = OmegaConf.load(Path(CONF_DIR) / "exp" / "demo.yaml").data
    return SyntheticTrainingData(
        LMO_DEMO_ROOT, image_size, obj_ids=[1, 9, 11], val_images=1, width=160, height=120, view_level=1,
        inplane_min_deg=-30.0, inplane_max_deg=30.0, inplane_step_deg=15.0,
        scene=OmegaConf.to_container(demo.scene),
        compose={"cache_dir": cache_dir, "crop_size": 128, "num_lights": 2, "workers": 2, "prefetch": False},
    )


def seconds_per_step(trainer: Trainer, batches: ComposedBatches, steps: int) -> float:
    """Seconds per training step on the prefetched stream of ``batches`` (after one warm-up step)."""
    stream = batches(first_step=0)
    trainer.train_step(next(stream))
    started = time.perf_counter()
    for _ in range(steps):
        trainer.train_step(next(stream))
    stream.close()
    return (time.perf_counter() - started) / steps


def measure(name: str, image_size: int, batch_size: int, backbone: str, steps: int, cache_dir: str) -> dict:
    data = data_for(image_size, cache_dir)
    started = time.perf_counter()
    data.prepare()
    bank_s = time.perf_counter() - started
    labeler = data.labeler
    model = build_ssd6d(backbone, labeler.num_classes, labeler.num_views, labeler.num_inplanes, image_size,
                        pretrained=True, freeze_backbone=True, head_channels=128)  # the demo's network
    priors = model.priors(image_size)
    collate = CollateWithTargets(priors)
    batches = data.train_batches(collate, batch_size)
    assert isinstance(batches, ComposedBatches)
    batches.batch(0)  # warm-up
    started = time.perf_counter()
    for step in range(steps):
        batches.batch(step)
    compose_s = (time.perf_counter() - started) / steps

    context = DistributedContext(0, 1, 0, torch.device("cpu"))
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-4)
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = Trainer(model, SSD6DLoss(), optimizer, None, PhotometricAugment(), None, None, priors, context,
                          run_dir, {}, {}, TrainSettings(progress=False))
        fixed = batches.batch(0)
        trainer.train_step(fixed)
        started = time.perf_counter()
        for _ in range(steps):
            trainer.train_step(fixed)
        step_s = (time.perf_counter() - started) / steps
        batches.prefetch = True
        loop_s = seconds_per_step(trainer, batches, steps)
        torch.set_num_threads(2)
        loop2_s = seconds_per_step(trainer, batches, steps)
        torch.set_num_threads(1)
    return {"name": name, "bank_s": bank_s, "compose": batch_size / compose_s, "consume": batch_size / step_s,
                "loop": batch_size / loop_s, "loop2": batch_size / loop2_s, "step_ms": 1000 * step_s,
                "compose_ms": 1000 * compose_s}


def main(steps: int = 20) -> None:
    torch.set_num_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as cache_dir:
        for name, (size, batch, backbone) in SETTINGS.items():
            rows.append(measure(name, size, batch, backbone, steps, cache_dir))
    print(f"\n### Composed batches vs training steps (batch 8, one intra-op thread, {steps} steps)\n")
    print("| setting | compose ms/batch | composed img/s | step ms | consumed img/s | ratio | "
          "training loop img/s (prefetch, 1 thread) | (prefetch, 2 threads) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['compose_ms']:.0f} | {r['compose']:.1f} | {r['step_ms']:.0f} | {r['consume']:.1f} | "
              f"{r['compose'] / r['consume']:.1f}x | {r['loop']:.1f} | {r['loop2']:.1f} |")
    print(f"\nview bank (3 objects x 25 views x 2 lights, 128 px crops, 2 processes): rendered in "
          f"{rows[0]['bank_s']:.0f} s")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("steps", nargs="?", type=int, default=20, help="timed steps per setting (default 20)")
    main(parser.parse_args().steps)
