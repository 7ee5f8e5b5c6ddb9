"""End-to-end SSD-6D cost of one 640 x 480 LM-O image, stage by stage, for both backbones; backbone FLOPs and
achieved FLOP/s; and the network's prediction time against the number of objects it is built for.

    PYOPENGL_PLATFORM=egl .venv/bin/python benchmarks/bench_e2e.py [--lmo-dir $SSD6D_LMO_DIR] [--threads 1]
        [--repeats 5] [--inception-repeats 1] [--devices cpu cuda]

Stages (the path of ``ssd6d.detect``): backbone and heads forward (random weights) of the image resized to
S x S; decoding (threshold + per-class NMS + top-k) and the hypothesis pool (conf/infer's top views x top
in-plane bins; box -> translation with 3 box-fit iterations) of oracle outputs for the frame's ground truth
(``ssd6d.infer.oracle``: as many detections as annotated instances, as a trained network would give). The
refinement and verification of those pools: ``benchmarks/bench_refine.py``. Heads are sized for LM-O: 8 classes, 337 views (level 3 hemisphere), 19 in-plane bins.

Time: the best of the repeats after one warm-up run (the least disturbed run; the CPU may be shared).
Memory: CPU: peak resident set size of the process during the stage's runs (sampled every millisecond) and
its rise over the stage's start; CUDA: ``torch.cuda.max_memory_allocated`` during the stage.
FLOPs: ``torch.utils.flop_counter.FlopCounterMode`` (2 per multiply-add; convolutions and matmuls only).
Scalability: heads for C = 1, 8, 15, 30 classes on the backbone's feature maps; prediction = backbone + heads.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import torch
from lmo_data import add_lmo_dir_argument, checked_lmo_dir
from scipy.spatial.transform import Rotation
from torch.utils.flop_counter import FlopCounterMode

from ssd6d.data.bop import load_frames, load_models
from ssd6d.data.network_input import resize_to_network_input
from ssd6d.geometry.rotation import nearest_view_inplane
from ssd6d.geometry.views import inplane_angles, view_sphere
from ssd6d.infer import DecoderConfig, OutputDecoder, decode_detections, hypothesis_pool
from ssd6d.infer.oracle import oracle_outputs
from ssd6d.model import DEFAULT_ASPECT_RATIOS, SSD6D, PredictionHeads, boxes_per_location, build_backbone

if TYPE_CHECKING:
    from typing_extensions import Self

BACKBONES = (("mobilenetv3_small_100", 160), ("inception_v4", 299))
CLASS_COUNTS = (1, 8, 15, 30)
PAGE = os.sysconf("SC_PAGE_SIZE")
MB = 2**20
LMO_NEEDS = ("models_eval", "test")  # the eval meshes and the first test frame


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * PAGE


class PeakMemory:
    """Peak memory while the block runs: CPU resident set (sampled every ms by a thread) or CUDA allocated."""

    def __init__(self, device: torch.device):
        self.device = device

    def __enter__(self) -> Self:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            torch.cuda.reset_peak_memory_stats(self.device)
            self.start = torch.cuda.memory_allocated(self.device)
        else:
            self.start = self.peak = rss_bytes()
            self._stop = threading.Event()
            self._thread = threading.Thread(target=self._poll, daemon=True)
            self._thread.start()
        return self

    def _poll(self) -> None:
        while not self._stop.wait(0.001):
            self.peak = max(self.peak, rss_bytes())

    def __exit__(self, *exc) -> None:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
            self.peak = torch.cuda.max_memory_allocated(self.device)
        else:
            self._stop.set()
            self._thread.join()
            self.peak = max(self.peak, rss_bytes())


def measure(fn: Callable, repeats: int, device: torch.device) -> tuple[float, PeakMemory, object]:
    """(best seconds of ``repeats`` runs after a warm-up, peak memory over all runs, the last result)."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda *_: None)
    with PeakMemory(device) as memory:
        result = fn()
        sync(device)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            result = fn()
            sync(device)
            times.append(time.perf_counter() - start)
    return min(times), memory, result


def count_flops(fn: Callable) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def oracle_ground_truth(frame, obj_ids, views, inplanes, size: int, width: int, height: int) -> dict:
    """The frame's instances as oracle targets in S x S network pixels (bbox_obj scaled, nearest labels)."""
    instances = [g for g in frame.instances if g.obj_id in obj_ids and g.bbox_obj is not None]
    # BOP stores rotations to a few digits: project them onto SO(3) (scipy) before labelling
    R = torch.from_numpy(Rotation.from_matrix(np.stack([g.R for g in instances])).as_matrix())
    labels = nearest_view_inplane(R, views.double(), inplanes.double())
    scale = torch.tensor([size / width, size / height] * 2)
    boxes = torch.from_numpy(np.stack([g.bbox_obj for g in instances])).float() * scale
    return {
        "boxes": boxes.clamp(0, size),
        "labels": torch.tensor([obj_ids.index(g.obj_id) + 1 for g in instances]),
        "views": labels.view_idx,
        "inplanes": labels.inplane_idx,
    }


def row(stage: str, seconds: float, memory: PeakMemory, note: str = "") -> str:
    return (
        f"| {stage} | {seconds * 1e3:.1f} | {memory.peak / MB:.0f} | {(memory.peak - memory.start) / MB:+.0f} "
        f"| {note} |"
    )


def network_stages(name, size, device, frame, image, K, obj_ids, models, views, inplanes, cache, repeats):
    """Table rows for backbone, heads, decode + NMS and pool; returns (rows, backbone seconds, FLOPs, pools)."""
    model = SSD6D(build_backbone(name), len(obj_ids), len(views), len(inplanes)).eval().to(device)
    height, width = image.shape[-2:]
    x = resize_to_network_input(image[None].to(device), size)
    x = (x - model.mean) / model.std
    priors = model.priors(size)
    decoder = OutputDecoder.from_models(
        priors,
        size,
        obj_ids,
        models,
        views,
        inplanes,
        DecoderConfig(cache_dir=None if cache is None else str(cache), score_threshold=0.5),
    )
    gt = oracle_ground_truth(frame, obj_ids, views, inplanes, size, width, height)
    oracle = {
        k: v.to(device)
        for k, v in oracle_outputs(priors, [gt], len(obj_ids), len(views), len(inplanes)).items()
    }
    K_dev = K.float().to(device)[None]
    on = {"priors": priors.to(device), "threshold": decoder.score_threshold.to(device)}
    pool_args = {
        k: getattr(decoder, k).to(device)
        for k in ("rotations", "diag", "centre_offset", "view_masks", "points")
    }

    def decode():
        return decode_detections(
            oracle["cls_logits"],
            oracle["box_offsets"],
            on["priors"],
            on["threshold"],
            decoder.config.nms_iou,
            decoder.config.top_k,
            decoder.config.pre_nms_top_k,
            decoder.variances,
        )

    def pool(kept):
        boxes = kept.boxes * kept.boxes.new_tensor([width, height, width, height]) / size
        return hypothesis_pool(
            boxes,
            K_dev[kept.image_idx],
            kept.labels,
            oracle["view_logits"][kept.image_idx, kept.prior_idx],
            oracle["inplane_logits"][kept.image_idx, kept.prior_idx],
            pool_args["rotations"],
            pool_args["diag"],
            pool_args["centre_offset"],
            pool_args["view_masks"],
            pool_args["points"],
            decoder.config.box_fit_iterations,
            decoder.config.top_views,
            decoder.config.top_inplanes,
            decoder.z_ref,
            decoder.config.off_axis,
        )

    with torch.no_grad():
        t_backbone, m_backbone, maps = measure(lambda: model.backbone(x), repeats, device)
        t_heads, m_heads, _ = measure(lambda: model.heads(maps), repeats, device)
        flops_backbone = count_flops(lambda: model.backbone(x))
        flops_heads = count_flops(lambda: model.heads(maps))
        t_decode, m_decode, kept = measure(decode, max(repeats, 5), device)
        t_pool, m_pool, pools = measure(lambda: pool(kept), max(repeats, 5), device)
    assert len(kept.scores) == len(gt["boxes"]), (
        "the oracle outputs should decode to one detection per instance"
    )
    rows = [
        row(
            "backbone",
            t_backbone,
            m_backbone,
            f"{flops_backbone / 1e9:.2f} GFLOP, {flops_backbone / t_backbone / 1e9:.1f} GFLOP/s",
        ),
        row(
            "heads",
            t_heads,
            m_heads,
            f"{flops_heads / 1e9:.2f} GFLOP, {model.num_default_boxes(size)} default boxes",
        ),
        row("decode + NMS", t_decode, m_decode, f"{len(kept.scores)} detections"),
        row(f"pool {decoder.config.top_views} x {decoder.config.top_inplanes}", t_pool, m_pool,
            f"{pools.R.shape[0] * pools.R.shape[1]} hypotheses"),
    ]
    return rows, t_backbone, flops_backbone, maps, model, (pools, kept)


def scalability_rows(name, size, maps, model, t_backbone, device, views, inplanes, repeats) -> list[str]:
    out = []
    with torch.no_grad():
        for classes in CLASS_COUNTS:
            heads = (
                PredictionHeads(
                    model.backbone.out_channels,
                    boxes_per_location(DEFAULT_ASPECT_RATIOS),
                    classes,
                    len(views),
                    len(inplanes),
                )
                .eval()
                .to(device)
            )
            t_heads, _, _ = measure(lambda heads=heads: heads(maps), repeats, device)
            params = sum(q.numel() for q in heads.parameters())
            out.append(
                f"| {name} | {size} | {device.type} | {classes} | {params / 1e6:.2f} | {t_heads * 1e3:.1f} | "
                f"{(t_backbone + t_heads) * 1e3:.1f} |"
            )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_dir_argument(parser, LMO_NEEDS)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads on the CPU")
    parser.add_argument(
        "--repeats", type=int, default=5, help="timed runs per stage (small backbone, refinement)"
    )
    parser.add_argument(
        "--inception-repeats", type=int, default=1, help="timed runs of the InceptionV4 stages on CPU"
    )
    parser.add_argument(
        "--devices", nargs="+", default=["cpu", "cuda"], help="cuda is skipped when unavailable"
    )
    args = parser.parse_args()
    lmo_dir = checked_lmo_dir(parser, args.lmo_dir, LMO_NEEDS)
    torch.set_num_threads(args.threads)
    devices = [torch.device(d) for d in args.devices if d != "cuda" or torch.cuda.is_available()]

    models = load_models(lmo_dir, "models_eval")
    obj_ids = sorted(models)
    frame = load_frames(lmo_dir)[0]
    image, K = frame.read_rgb(), torch.from_numpy(frame.K)
    views, inplanes = view_sphere(3), inplane_angles()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{torch.get_num_threads()} CPU thread(s); CUDA: {torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'none'}"
    )
    print(
        f"image: LM-O scene {frame.scene_id} im {frame.im_id} ({image.shape[2]} x {image.shape[1]}), "
        f"{len(frame.instances)} instances; {len(obj_ids)} classes, {len(views)} views, {len(inplanes)} in-plane bins\n"
    )

    scalability = []
    with tempfile.TemporaryDirectory() as cache:
        for device in devices:
            for name, size in BACKBONES:
                repeats = (
                    args.inception_repeats
                    if (name == "inception_v4" and device.type == "cpu")
                    else args.repeats
                )
                rows, t_backbone, _, maps, model, _ = network_stages(
                    name, size, device, frame, image, K, obj_ids, models, views, inplanes, cache, repeats
                )
                print(f"### {name} at {size} on {device.type} (best of {repeats})\n")
                print("| stage | ms | peak MB | rise MB | notes |\n|---|---|---|---|---|")
                print("\n".join(rows) + "\n")
                scalability += scalability_rows(
                    name, size, maps, model, t_backbone, device, views, inplanes, repeats
                )
                del model, maps

    print("### Prediction time against the number of classes (heads grow with C)\n")
    print(
        "| backbone | S | device | classes | head params (M) | heads ms | prediction ms |\n|---|---|---|---|---|---|---|"
    )
    print("\n".join(scalability))


if __name__ == "__main__":
    main()
