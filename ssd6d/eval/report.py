"""The evaluation report of a BOP results CSV on a BOP dataset: the paper's metrics, BOP'19's, tables, plots.

``evaluate_results(dataset_root, results_csv, out_dir)`` writes to ``out_dir``:

- ``metrics.md`` (per-object tables like the paper's: F1; pose IoU, VSS, ADD, ADD-S; and BOP's AR_VSD,
  AR_MSSD, AR_MSPD, AR), ``paper_metrics.csv``, ``bop_metrics.csv``, ``metrics.json``;
- ``plots/``: F1 against the detection threshold, precision-recall, ADD(-S) recall against the threshold
  (fraction of the diameter), histograms of rotation and translation errors.

Paper metrics: an estimate's 2D box is the box of its rendered mask, matched greedily by score to the rendered
ground-truth boxes of the same object in its image (IoU > 0.5, ``ssd6d.eval.detection``); poses that project
entirely outside the image (no box) take no part. F1 is the best F1 over the score thresholds. Pose IoU (> 0.5), VSS, ADD and ADD-S (< 10 % of the diameter) are fractions/means
over the detected ground-truth instances (those with a matched estimate). BOP metrics: ``evaluate_bop``
(VSD needs depth; without it VSD is "not computed", never 0).
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, xyxy boxes.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ssd6d.data.bop import MM_PER_M, load_frames, load_models, load_targets, read_results_csv
from ssd6d.eval.bop import evaluate_bop
from ssd6d.eval.detection import f1_sweep, match_detections_to_gt, precision_recall_curve
from ssd6d.eval.plots import (
    plot_add_recall,
    plot_error_histogram,
    plot_f1_vs_threshold,
    plot_precision_recall,
)
from ssd6d.eval.pose import (
    add,
    add_recall_curve,
    adds,
    mask_boxes,
    pose_iou,
    rotation_error_deg,
    translation_error,
    vss,
)
from ssd6d.eval.tables import (
    BOP_COLUMNS,
    LMO_NAMES,
    PAPER_COLUMNS,
    bop_rows,
    format_csv,
    format_markdown,
    write_text_atomic,
)

ADD_FRACTIONS = np.linspace(0.0, 0.5, 51)
ACCEPT_ADD = 0.1  # fraction of the diameter
ACCEPT_IOU = 0.5


def check_estimates_in_dataset(estimates, frames, models, results_csv) -> None:
    """ValueError naming the first results row whose image or object the dataset does not have, or the
    file when its translations are not at the ground truth's depths (``check_depth_units``)."""
    images = {(f.scene_id, f.im_id) for f in frames}
    for line, e in enumerate(estimates, start=2):  # line 1 is the header
        if (e.scene_id, e.im_id) not in images:
            raise ValueError(f"{results_csv}: line {line}: image (scene {e.scene_id}, im {e.im_id}) is not in the dataset")
        if e.obj_id not in models:
            raise ValueError(f"{results_csv}: line {line}: object {e.obj_id} is not a model of the dataset {sorted(models)}")
    check_depth_units(estimates, frames, results_csv)


DEPTH_RANGE_FACTOR = 10.0  # how far outside the ground truth's depth range the typical estimate may lie


def check_depth_units(estimates, frames, results_csv) -> None:
    """ValueError with a unit hint when the median estimate depth is more than ``DEPTH_RANGE_FACTOR`` outside
    the ground truth's depth range: a file in metres (or in micrometres) would score 0 everywhere, silently.
    Single wild estimates are legitimate (a wrong pose) and pass."""
    gt_depths = [g.t[2] for f in frames for g in f.instances]
    if not estimates or not gt_depths:
        return
    low, high = min(gt_depths), max(gt_depths)
    depth = float(np.median([abs(e.t[2]) for e in estimates]))
    if low / DEPTH_RANGE_FACTOR <= depth <= high * DEPTH_RANGE_FACTOR:
        return
    ratio = np.sqrt(low * high) / max(depth, 1e-12)
    unit = "metres" if 300 < ratio < 3000 else "another unit"
    hint = (f"t is about {ratio:.3g}x too small (written in {unit}?)" if ratio > 1
            else f"t is about {1 / ratio:.3g}x too large")
    raise ValueError(f"{results_csv}: the median estimate depth is {depth * MM_PER_M:.4g} mm, but the ground truth "
                     f"lies at {low * MM_PER_M:.4g}-{high * MM_PER_M:.4g} mm: {hint}; BOP results hold t in millimetres")


def _stack(items, field: str, shape: tuple) -> np.ndarray:
    return np.array([getattr(i, field) for i in items], dtype=np.float64).reshape(-1, *shape)


def _full_masks(renderer, items, K) -> torch.Tensor:
    if not items:
        return torch.zeros((0, renderer.height, renderer.width), dtype=torch.bool)
    out = renderer.render([i.obj_id for i in items], _stack(items, "R", (3, 3)), _stack(items, "t", (3,)), K, rgb=False)
    return torch.from_numpy(out.masks_full)


def paper_records(estimates, frames, models, renderer) -> dict[int, dict[str, np.ndarray]]:
    """Per object: ``scores``, ``is_tp`` (per estimate), ``num_gt``; per detected GT instance ``iou``, ``vss``,
    ``add``, ``adds`` (fractions of the diameter), ``rot_deg``, ``trans_m`` of its matched estimate."""
    by_image = defaultdict(list)
    for e in estimates:
        by_image[(e.scene_id, e.im_id)].append(e)
    records: dict[int, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for frame in frames:
        gts = [g for g in frame.instances if g.obj_id in models]
        ests = by_image.get((frame.scene_id, frame.im_id), [])
        with Image.open(frame.rgb_path) as im:  # the header only
            size = im.size
        if (renderer.width, renderer.height) != size:
            renderer.resize(*size)
        gt_masks, est_masks = _full_masks(renderer, gts, frame.K), _full_masks(renderer, ests, frame.K)
        # Poses that project entirely outside the image have no box: they take no part in detection.
        in_image = gt_masks.flatten(1).any(1).tolist()
        gts, gt_masks = [g for g, keep in zip(gts, in_image) if keep], gt_masks[in_image]
        in_image = est_masks.flatten(1).any(1).tolist()
        ests, est_masks = [e for e, keep in zip(ests, in_image) if keep], est_masks[in_image]
        for g in gts:
            records[g.obj_id]["num_gt"].append(1)
        matched = match_detections_to_gt(
            mask_boxes(est_masks).reshape(-1, 4), [e.score for e in ests], [e.obj_id for e in ests],
            [0] * len(ests), mask_boxes(gt_masks).reshape(-1, 4), [g.obj_id for g in gts], [0] * len(gts),
        )
        for e, j in zip(ests, matched.tolist()):
            records[e.obj_id]["scores"].append(e.score)
            records[e.obj_id]["is_tp"].append(j >= 0)
        tp = [i for i, j in enumerate(matched.tolist()) if j >= 0]
        for i in tp:
            e, g = ests[i], gts[int(matched[i])]
            points, diameter = np.asarray(models[e.obj_id].mesh.vertices), models[e.obj_id].diameter
            rec = records[e.obj_id]
            rec["add"].append(float(add(e.R, e.t, g.R, g.t, points)) / diameter)
            rec["adds"].append(float(adds(e.R, e.t, g.R, g.t, points)) / diameter)
            rec["rot_deg"].append(float(rotation_error_deg(e.R, g.R)))
            rec["trans_m"].append(float(translation_error(e.t, g.t)))
        if tp:
            est_tp, gt_tp = est_masks[tp], gt_masks[matched[tp]]
            records_iou, records_vss = pose_iou(est_tp, gt_tp).tolist(), vss(est_tp, gt_tp).tolist()
            for i, iou, overlap in zip(tp, records_iou, records_vss):
                records[ests[i].obj_id]["iou"].append(iou)
                records[ests[i].obj_id]["vss"].append(overlap)
    return {obj_id: {k: np.asarray(v) for k, v in rec.items()} for obj_id, rec in sorted(records.items())}


def _mean_or_none(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def paper_rows(records, names) -> dict[str, dict]:
    """Table rows: F1 (best over thresholds), IoU (> 0.5), VSS (mean), ADD and ADD-S (< 10 % diameter)."""
    rows = {}
    for obj_id, rec in records.items():
        num_gt = len(rec.get("num_gt", ()))
        f1 = None
        if num_gt:
            _, _, _, f1s = f1_sweep(rec.get("scores", np.zeros(0)), rec.get("is_tp", np.zeros(0, bool)), num_gt)
            f1 = float(np.max(f1s))
        rows[names.get(obj_id, str(obj_id))] = {
            "F1": f1,
            "IoU": _mean_or_none(rec.get("iou", ()) > ACCEPT_IOU) if len(rec.get("iou", ())) else None,
            "VSS": _mean_or_none(rec.get("vss", ())),
            "ADD": _mean_or_none(rec.get("add", ()) < ACCEPT_ADD) if len(rec.get("add", ())) else None,
            "ADD-S": _mean_or_none(rec.get("adds", ()) < ACCEPT_ADD) if len(rec.get("adds", ())) else None,
        }
    return rows


def write_plots(records, models, names, plot_dir: Path) -> list[Path]:
    """F1 vs threshold (all objects pooled), PR per object, ADD(-S) recall vs threshold, error histograms."""
    paths = []
    scores = np.concatenate([r.get("scores", np.zeros(0)) for r in records.values()])
    is_tp = np.concatenate([r.get("is_tp", np.zeros(0, bool)) for r in records.values()])
    num_gt = sum(len(r.get("num_gt", ())) for r in records.values())
    if num_gt and len(scores):
        thresholds, precision, recall, f1 = f1_sweep(scores, is_tp, num_gt)
        paths.append(plot_f1_vs_threshold(thresholds, f1, plot_dir / "f1_vs_threshold.png", precision, recall))
        curves = {}
        for obj_id, r in records.items():
            if len(r.get("scores", ())) and len(r.get("num_gt", ())):
                _, p, rc = precision_recall_curve(r["scores"], r["is_tp"], len(r["num_gt"]))
                curves[names.get(obj_id, str(obj_id))] = (p, rc)
        paths.append(plot_precision_recall(curves, plot_dir / "precision_recall.png"))
    detected = {o: r for o, r in records.items() if len(r.get("add", ()))}
    if detected:
        # ADD-S for symmetric objects, ADD otherwise, as the paper reports them.
        recall_curves = {
            names.get(o, str(o)): add_recall_curve(r["adds" if models[o].is_symmetric else "add"], 1.0, ADD_FRACTIONS)
            for o, r in detected.items()
        }
        paths.append(plot_add_recall(ADD_FRACTIONS, recall_curves, plot_dir / "add_recall.png"))
        rot = {names.get(o, str(o)): r["rot_deg"] for o, r in detected.items()}
        trans = {names.get(o, str(o)): 1000 * r["trans_m"] for o, r in detected.items()}
        paths.append(plot_error_histogram(rot, plot_dir / "rotation_error.png", "rotation error (deg)"))
        paths.append(plot_error_histogram(trans, plot_dir / "translation_error.png", "translation error (mm)"))
    return paths


def _targets_or_all_gt(root: Path, frames) -> list[dict]:
    """BOP's test_targets_bop19.json when the dataset has it, else every annotated instance is a target."""
    if (root / "test_targets_bop19.json").is_file():
        return load_targets(root)
    counts = defaultdict(int)
    for f in frames:
        for g in f.instances:
            counts[(f.scene_id, f.im_id, g.obj_id)] += 1
    return [{"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for (s, i, o), n in sorted(counts.items())]


def evaluate_results(
    dataset_root, results_csv, out_dir, split: str = "test", models_subdir: str | None = None,
    names: dict[int, str] | None = None, renderer=None,
) -> dict:
    """Score ``results_csv`` against ``dataset_root/split`` and write the report (module docstring) to ``out_dir``.

    models_subdir: default ``models_eval`` when present (BOP computes errors on those), else ``models``.
    Returns ``{"paper": rows, "bop": evaluate_bop result without per-estimate arrays, "markdown": str}``.
    """
    root, out_dir, results_csv = Path(dataset_root), Path(out_dir), Path(results_csv)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root {root} does not exist")
    subdir = models_subdir or ("models_eval" if (root / "models_eval").is_dir() else "models")
    models = load_models(root, subdir)
    frames = load_frames(root, split)
    estimates = read_results_csv(results_csv)
    check_estimates_in_dataset(estimates, frames, models, results_csv)
    targets = _targets_or_all_gt(root, frames)
    target_images = {(t["scene_id"], t["im_id"]) for t in targets}
    frames = [f for f in frames if (f.scene_id, f.im_id) in target_images]
    names = LMO_NAMES if names is None else names

    own_renderer = renderer is None
    if own_renderer:
        from ssd6d.render.renderer import Renderer

        renderer = Renderer({i: m.mesh for i, m in models.items()}, 640, 480)
    try:
        records = paper_records(estimates, frames, models, renderer)
        bop = evaluate_bop(estimates, frames, models, targets, renderer)
    finally:
        if own_renderer:
            renderer.close()

    paper = paper_rows(records, names)
    bop_table = bop_rows(bop, names)
    markdown = (
        f"## Paper metrics ({len(estimates)} estimates, {sum(len(r.get('num_gt', ())) for r in records.values())}"
        f" ground-truth instances)\n\n{format_markdown(paper, PAPER_COLUMNS)}\n"
        f"## BOP'19 metrics ({bop['targets_count']} targets)\n\n{format_markdown(bop_table, BOP_COLUMNS)}"
        + "".join(f"\n_{note}_\n" for note in bop["notes"])
    )
    write_text_atomic(out_dir / "metrics.md", markdown)
    write_text_atomic(out_dir / "paper_metrics.csv", format_csv(paper, PAPER_COLUMNS))
    write_text_atomic(out_dir / "bop_metrics.csv", format_csv(bop_table, BOP_COLUMNS))
    summary = {k: v for k, v in bop.items() if k not in ("errors", "recalls")}
    summary["recalls"] = {k: None if v is None else np.asarray(v).tolist() for k, v in bop["recalls"].items()}
    write_text_atomic(out_dir / "metrics.json", json.dumps({"paper": paper, "bop": summary}, indent=1, default=str))
    write_plots(records, models, names, out_dir / "plots")
    return {"paper": paper, "bop": summary, "markdown": markdown}
