"""``python -m ssd6d.demo`` (``make demo``): the embedded end-to-end demo; needs no download.

1. trains the small backbone on synthetic renders of the three LM-O models shipped in ``ssd6d/assets`` over
   scikit-image's photographs (``conf/exp/demo.yaml``, bounded by ``train.max_minutes``);
2. renders held-out synthetic test scenes (another seed) as a BOP ``test`` split, at LM-O's camera size
   (``demo.test_width`` x ``demo.test_height``, 640 x 480; training scenes are 160 x 120 for speed);
3. detects, refines (RGB contours) and verifies every hypothesis pool, writing ``results.csv`` and overlays;
4. evaluates (``ssd6d.eval.report``) and prints the metrics table and the stage table (``ssd6d.eval.stages``:
   the network's top pose, the pool's best, the chosen pose, the refined pool's best);
5. runs the shipped LM-O checkpoint (``checkpoint=lmo``, ``conf/exp/lmo_cpu.yaml``) on three real LM-O frames
   shipped in ``ssd6d/assets/lmo_frames`` (CC BY-SA 4.0, see its ATTRIBUTION.md), decoded and refined with
   the settings the checkpoint stores (as ``python -m ssd6d.detect checkpoint=lmo`` does), in the mode
   ``demo.real_frames.refine`` names, and prints their metrics: ``real_frames/`` (results.csv, overlays, eval/).

Everything lands in one run directory: ``config.yaml``, ``tensorboard/``, ``checkpoints/``, ``test_data/``,
``results.csv``, ``overlays/<scene>_<image>.png``, ``eval/`` (tables, metrics.json, plots, stages.md). Arguments are Hydra overrides of
the training config with ``+exp=demo``, e.g. ``python -m ssd6d.demo train.steps=50 demo.test_images=8``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

from ssd6d.assets import LMO_FRAMES_ROOT
from ssd6d.configs import CONF_DIR
from ssd6d.data.synthetic_dataset import write_synthetic_dataset
from ssd6d.eval.stages import stage_summary
from ssd6d.infer import DecoderConfig
from ssd6d.pipeline import test_checkpoint
from ssd6d.refine import RefineConfig
from ssd6d.train import object_names, train

TEST_SEED_OFFSET = 2_000_003  # test scenes come from their own stream (training: seed; validation: +1_000_003)


def demo_config(overrides: list[str]):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=["+exp=demo", *overrides])


def test_on_held_out_scenes(cfg, checkpoint, run_dir: Path) -> dict:
    """Steps 2-4: render ``cfg.demo.test_images`` held-out scenes of ``cfg.data``'s objects (a stream of their
    own) to ``run_dir/test_data``, detect them with ``checkpoint``, refine and verify, evaluate into ``run_dir``.
    Any checkpoint trained on those objects is scored on the same scenes: the demo's own, or one of the same
    meshes through ``python -m ssd6d.objects add`` (``experiments/custom_objects_vs_demo.py``). Returns the
    evaluation report (``ssd6d.pipeline.test_checkpoint``)."""
    print(f"[2/5] rendering {cfg.demo.test_images} held-out test scenes "
          f"({cfg.demo.test_width} x {cfg.demo.test_height})")
    # the training data's scenes at the test camera's size: same intrinsics scaled, so the network sees the same
    # objects, while the refinement aligns contours at every pixel of the camera
    data = instantiate(cfg.data, width=cfg.demo.test_width, height=cfg.demo.test_height, _convert_="all")
    test_root = write_synthetic_dataset(run_dir / "test_data", data.generator, cfg.demo.test_images,
                                        seed=cfg.seed + TEST_SEED_OFFSET, split="test")

    refine = RefineConfig.of(OmegaConf.to_container(cfg.refine, resolve=True))
    infer = DecoderConfig.of(OmegaConf.to_container(cfg.infer, resolve=True))
    print(f"[3/5] detection, refinement ({refine.mode}) and verification; [4/5] evaluation")
    report = test_checkpoint(checkpoint, test_root, run_dir, infer, "test", refine, object_names(cfg))
    print(report["markdown"])
    if report["stages"]:
        print(stage_summary(report["stages"]))
    return report


def run_demo(overrides: list[str]) -> dict:
    """Train, synthesise a test split, detect + refine + verify, evaluate. Returns the evaluation report."""
    run_dir = Path(demo_config(overrides).demo.run_dir or f"runs/demo/{time.strftime('%Y-%m-%d_%H-%M-%S')}")
    run_dir = run_dir.resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = demo_config(overrides)
    started = time.perf_counter()

    print(f"[1/5] rendering the view bank (cached), then training {cfg.model.backbone} on composed scenes "
          f"({cfg.train.steps} steps, at most {cfg.train.max_minutes} min)")
    train(cfg, run_dir)

    report = test_on_held_out_scenes(cfg, run_dir / "checkpoints" / "best.pt", run_dir)

    real = cfg.demo.real_frames
    if real.checkpoint is not None:
        print(f"[5/5] the shipped checkpoint {real.checkpoint!r} on {LMO_FRAMES_ROOT.name}: three real LM-O "
              f"frames (refine={real.refine})")
        # as the checkpoint was measured: its stored decoding (infer=None) and refinement, in the mode asked for
        real_report = test_checkpoint(real.checkpoint, LMO_FRAMES_ROOT, run_dir / "real_frames", None, "test",
                                      real.refine)
        print(real_report["markdown"])
        if real_report["stages"]:
            print(stage_summary(real_report["stages"]))
        print(f"overlays of the real frames: {run_dir / 'real_frames' / 'overlays'}")
        report["real_frames"] = real_report
    print(f"demo finished in {(time.perf_counter() - started) / 60:.1f} min; everything is in {run_dir}")
    return report


if __name__ == "__main__":
    run_demo(sys.argv[1:])
