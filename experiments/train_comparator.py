"""Train and measure the render-and-compare score (``render_compare.py`` here) on stored refined pools.

    # the pools of synthetic training scenes, then of held-out ones (``diagnose`` writes pools.pt)
    python experiments/train_comparator.py collect runs/cmp/train_stored runs/cmp/synth_train runs/cmp/train.pt
    python experiments/train_comparator.py collect runs/cmp/clutter_stored runs/exp/synth_lmo_clutter runs/cmp/val.pt
    python experiments/train_comparator.py fit runs/cmp/train.pt runs/cmp/comparator.pt
    python experiments/train_comparator.py evaluate runs/cmp/val.pt runs/cmp/comparator.pt

``collect`` keeps, per detection matched to a ground-truth instance (IoU > 0.5 with its ``bbox_obj``), the image
crop's features, each hypothesis's render features and mask (the refined pool, then the network's pool), its
MSSD / diameter and its outline verification score (``verify_rgb``, the stored settings). ``evaluate`` chooses
each detection's refined pose by the comparator (alone, and with the outline score) and reports approx. AR_MSSD
of the chosen pose over all targets (``ssd6d.eval.stages``), against the stored choice and the refined best.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from render_compare import (
    CROP_SIZE,
    PoseComparator,
    SurfacePoints,
    crop_intrinsics,
    crop_windows,
    image_crops,
    save_head,
    splat_renders,
)
from tqdm import tqdm

from ssd6d.data.bop.models import load_models
from ssd6d.data.bop.scenes import load_frames
from ssd6d.eval.bop_errors import mssd
from ssd6d.eval.report import evaluation_models
from ssd6d.eval.stages import StageObject
from ssd6d.infer.detections import Detections
from ssd6d.pipeline import LoadedCheckpoint, refine_templates, starting_refine
from ssd6d.refine.edges import image_edges
from ssd6d.refine.verify import verify_rgb

torch.set_num_threads(2)


def _frames_and_pools(pools_dir, dataset_root):
    pools = torch.load(Path(pools_dir) / "pools.pt", weights_only=False)
    frames = {(f.scene_id, f.im_id): f for f in load_frames(dataset_root, "test")}
    return [(frames[(p["scene_id"], p["im_id"])], Detections(**p["network"]), Detections(**p["refined"]))
            for p in pools]


def _matched_gt(frame, detections: Detections):
    """{detection index: GT instance} by the stage report's rule (each target's matched detection)."""
    from ssd6d.eval.stages import _matches
    out = {}
    for obj_id in detections.obj_ids.unique().tolist():
        gts = [g for g in frame.instances if g.obj_id == obj_id]
        if not gts:
            continue
        mine = (detections.obj_ids == obj_id).nonzero()[:, 0]
        matched = _matches(torch.as_tensor(np.stack([g.bbox_obj for g in gts])), detections.boxes[mine],
                           detections.scores[mine])
        out.update({int(mine[m]): g for g, m in zip(gts, matched) if m >= 0})
    return out


def collect(pools_dir, dataset_root, out):
    models = load_models(dataset_root)
    objects = {i: StageObject.of(m) for i, m in load_models(dataset_root, evaluation_models(Path(dataset_root))).items()}
    refine = starting_refine(LoadedCheckpoint.read("lmo").meta["inference"], "rgb")
    templates = refine_templates(models, refine)
    surface = SurfacePoints.sample({i: m.mesh for i, m in models.items()})
    comparator = PoseComparator()
    samples = []
    for frame, network, refined in tqdm(_frames_and_pools(pools_dir, dataset_root), desc="collect"):
        matched = _matched_gt(frame, refined)
        if not matched:
            continue
        image = frame.read_rgb()
        edges = image_edges(image, refine.edge_sigma)
        K = torch.as_tensor(frame.K, dtype=torch.float64)
        for d, gt in matched.items():
            obj_id = int(refined.obj_ids[d])
            R = torch.cat([refined.pool_R[d], network.pool_R[d]]).double()
            t = torch.cat([refined.pool_t[d], network.pool_t[d]]).double()
            obj = objects[obj_id]
            R_gt = torch.as_tensor(gt.R, dtype=torch.float64).expand(len(R), 3, 3)
            t_gt = torch.as_tensor(gt.t, dtype=torch.float64).expand(len(R), 3)
            errors = mssd(R, t, R_gt, t_gt, obj.points, obj.symmetries) / obj.diameter
            outline = verify_rgb(image, K, R, t, [obj_id] * len(R), templates, refine.scores, edges=edges)
            window = crop_windows(refined.boxes[d][None])
            K_crop = crop_intrinsics(K, window, CROP_SIZE).expand(len(R), 3, 3)
            renders = splat_renders(surface, [obj_id] * len(R), R, t, K_crop)
            samples.append({
                "key": (frame.scene_id, frame.im_id, d), "obj_id": obj_id, "refined": len(refined.pool_R[d]),
                "image": comparator.features(image_crops(image, window))[0].half(),
                "renders": comparator.features(renders[:, :3]).half(),
                "masks": torch.nn.functional.adaptive_avg_pool2d(renders[:, 3:], CROP_SIZE // 4).half(),
                "errors": errors.float(), "outline": outline.float()})
    torch.save(samples, out)
    print(f"{len(samples)} detections -> {out}")


def _logits(model, sample, rows=None):
    renders, masks = sample["renders"].float(), sample["masks"].float()
    if rows is not None:
        renders, masks = renders[rows], masks[rows]
    image = sample["image"].float()[None].expand(len(renders), -1, -1, -1)
    return model(image, renders, masks)


def fit(samples_path, out, epochs: int = 12, tau: float = 0.05, lr: float = 1e-3, seed: int = 0, per_list: int = 24):
    torch.manual_seed(seed)
    samples = [s for s in torch.load(samples_path, weights_only=False) if s["errors"].min() < 0.5]
    model = PoseComparator()
    optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr, weight_decay=1e-4)
    steps = epochs * len(samples)
    schedule = torch.optim.lr_scheduler.OneCycleLR(optimizer, lr, total_steps=steps, pct_start=0.1)
    model.train()
    for epoch in range(epochs):
        total, order = 0.0, torch.randperm(len(samples)).tolist()
        for i in tqdm(order, desc=f"epoch {epoch}", leave=False):
            s = samples[i]
            best = int(s["errors"].argmin())
            others = torch.randperm(len(s["errors"]) - 1)[:per_list - 1]
            rows = torch.cat([torch.tensor([best]), others + (others >= best).long()])
            logits = _logits(model, s, rows)
            target = torch.softmax(-s["errors"][rows] / tau, 0)
            loss = -(target * torch.log_softmax(logits, 0)).sum()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            total += float(loss)
        print(f"epoch {epoch}: loss {total / len(samples):.3f}")
    save_head(model, out)


def _ar(errors) -> float:
    thresholds = np.arange(0.05, 0.51, 0.05)
    errors = np.asarray(errors)
    return float((errors[:, None] < thresholds).mean())


def evaluate(samples_path, comparator_path, targets: int | None = None):
    samples = torch.load(samples_path, weights_only=False)
    model = PoseComparator()
    model.load_state_dict(torch.load(comparator_path, weights_only=True), strict=False)
    model.eval()
    rows = {"stored (outline)": [], "refined best": [], "comparator": []}
    weights = (0.5, 1, 2, 4, 8)
    rows.update({f"comparator + {w} log outline": [] for w in weights})
    with torch.no_grad():
        for s in samples:
            p = s["refined"]
            err = s["errors"][:p]
            logits = _logits(model, s, slice(0, p))
            log_outline = s["outline"][:p].clamp(min=1e-4).log()
            rows["stored (outline)"].append(float(err[s["outline"][:p].argmax()]))
            rows["refined best"].append(float(err.min()))
            rows["comparator"].append(float(err[logits.argmax()]))
            for w in weights:
                rows[f"comparator + {w} log outline"].append(float(err[(logits + w * log_outline).argmax()]))
            for k in (4, 8, 16):
                top = s["outline"][:p].topk(min(k, p)).indices
                rows.setdefault(f"comparator among the outline's top {k}", []).append(float(err[top[logits[top].argmax()]]))
                rows.setdefault(f"best of the outline's top {k}", []).append(float(err[top].min()))
    n = targets or len(samples)
    print(f"{len(samples)} matched detections; approx. AR_MSSD over {n} targets (unmatched count as wrong):")
    for name, errors in rows.items():
        print(f"| {name} | {_ar(errors) * len(samples) / n:.3f} |")


if __name__ == "__main__":
    command, *args = sys.argv[1:]
    if command == "evaluate":
        evaluate(args[0], args[1], int(args[2]) if len(args) > 2 else None)
    else:
        {"collect": collect, "fit": fit}[command](*args)
