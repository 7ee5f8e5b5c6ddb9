"""The demo path at its smallest (make demo's run_demo: 4 training steps, 2 synthetic test images with depth),
run once per session and shared by the demo, ablation, notebook and stage tests. Without the real frames: the
shipped checkpoint on them is test_demo.py's slow test."""

import functools
from pathlib import Path

import torch

TINY = ["train.steps=4", "train.batch_size=2", "train.num_workers=0", "train.val_every=4", "train.log_every=2",
        "train.checkpoint_every=2", "train.progress=false", "data.val_images=2", "data.compose.crop_size=48",
        "data.compose.bank_view_level=0", "data.compose.workers=0",
        "data.compose.num_lights=1", "data.compose.cache_dir=null", "demo.test_images=2",
        "infer.score_threshold=0.0", "infer.top_k=2", "demo.real_frames.refine=none"]


@functools.cache
def tiny_demo(base: Path) -> tuple[Path, dict]:
    """(run directory, run_demo's report) of the tiny demo under ``base``, made on the first call."""
    from ssd6d.demo import run_demo

    run_dir = base / "tiny_demo_run"
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        report = run_demo([f"demo.run_dir={run_dir}", *TINY, "demo.real_frames.checkpoint=null"])
    finally:
        torch.set_num_threads(threads)
    return run_dir, report


def tiny_demo_run(base: Path) -> Path:
    return tiny_demo(base)[0]
