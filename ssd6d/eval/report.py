"""The evaluation report of a BOP results CSV on a BOP dataset: the paper's metrics, BOP'19's, tables, plots.

``evaluate_results(dataset_root, results_csv, out_dir, detections=None, targets="toolkit")`` writes to ``out_dir``:

- ``metrics.md`` (per-object tables like the paper's: F1, AP; pose IoU, VSS, ADD, ADD-S; and BOP's AR_VSD,
  AR_MSSD, AR_MSPD, AR), ``paper_metrics.csv``, ``bop_metrics.csv``, ``metrics.json``;
- ``plots/``: F1 against the detection threshold, precision-recall, ADD(-S) recall against the threshold
  (fraction of the diameter), histograms of rotation and translation errors.

Paper metrics, as in SSD-6D: detection F1 (the best over the score thresholds) and AP use the network's 2D
boxes, pose IoU the boxes of the rendered poses.

- With a detections file (BOP's 2D detection results, ``ssd6d.data.bop.read_detections_json``, as
  ``python -m ssd6d.detect`` writes it next to results.csv): its boxes, clipped to the image, are matched
  greedily by score to the boxes of the rendered ground truth of the same object in the image (IoU > 0.5,
  ``ssd6d.eval.detection``). Each box goes with one estimate of the results CSV: within an (image, object)
  the k-th best-scored box with the k-th best-scored estimate (ties in file order), so both files must hold
  as many entries per (image, object); ssd6d writes one box per estimate, with its score. The pose metrics
  of a found ground-truth instance are those of its box's estimate: pose IoU (> 0.5) = IoU of the boxes of
  the estimate's and the ground truth's rendered masks, VSS = IoU of those masks (0 when the estimate
  renders outside the image), ADD and ADD-S (< 10 % of the diameter).
- Without one, the boxes of the estimates' rendered masks stand in for the network's (estimates that render
  entirely outside the image take no part), and the report says so. Pose IoU is then not computed ("n/a"):
  a match already means an IoU > 0.5 of the same two boxes, so it would read 100 % whatever the poses.

Inputs are checked before any scoring: a detection box outside its image, or reaching past it by more than half
the image (corners [x1, y1, x2, y2] where BOP has [x, y, w, h]), stops with the file and the entry; rows of the
results CSV (and detection entries) that repeat an earlier one exactly are kept, as BOP scores every row, and
reported (a warning and a note under the paper table); a dataset without test_targets_bop19.json gets a
warning, and the note under the BOP table says where the targets came from.

Pose IoU, VSS, ADD and ADD-S are fractions/means over the found ground-truth instances. The ground truth of the
paper metrics is every annotated instance (of a model) in the targets' images whose rendering falls in the
image. BOP metrics: ``evaluate_bop`` on the targets (test_targets_bop19.json, else every (image, object) with an
instance >= 10 % visible, the way BOP made its targets files), valid ground truth by the toolkit rule
(``targets="toolkit"``, the inst_count most visible instances) or by ``visib_fract >= 0.1``
(``targets="visib_fract"``), see ``ssd6d.eval.bop``; VSD needs depth (without it "not computed", never 0).
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, xyxy boxes.
"""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torchvision.ops import clip_boxes_to_image

from ssd6d.data.bop import (
    MM_PER_M,
    load_frames,
    load_models,
    load_targets,
    read_detections_json,
    read_results_csv,
)
from ssd6d.eval.bop import TOOLKIT_RULE, VISIB_GT_MIN, evaluate_bop
from ssd6d.eval.detection import average_precision, f1_sweep, match_detections_to_gt, precision_recall_curve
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


TARGET_RULES = {"toolkit": TOOLKIT_RULE, "visib_fract": VISIB_GT_MIN}  # targets= -> evaluate_bop's visib_gt_min


# How far past the image's border a box may reach, as a fraction of the image's width or height: a box of the
# whole object (ssd6d's, BOP's bbox_obj) reaches past it by the part of the object the image cuts off
PAST_BORDER_TOLERANCE = 0.5


def image_size(frame) -> tuple[int, int]:
    """(width, height) of a frame's RGB image, from its header (the image is not read)."""
    with Image.open(frame.rgb_path) as im:
        return im.size


def box_outside_image(box: np.ndarray, width: int, height: int) -> str | None:
    """Why xyxy ``box`` cannot be a detection in a ``width`` x ``height`` image (None when it can): it does not
    overlap the image, or reaches past its border by more than ``PAST_BORDER_TOLERANCE`` of the image's size."""
    x1, y1, x2, y2 = box.tolist()
    if x1 >= width or y1 >= height or x2 <= 0 or y2 <= 0:
        return f"it lies outside the {width} x {height} image"
    margin_x, margin_y = PAST_BORDER_TOLERANCE * width, PAST_BORDER_TOLERANCE * height
    if x1 < -margin_x or y1 < -margin_y or x2 > width + margin_x or y2 > height + margin_y:
        return (f"it reaches from ({x1:g}, {y1:g}) to ({x2:g}, {y2:g}), more than half the {width} x {height} "
                "image past its border")
    return None


def check_detections_in_dataset(detections, frames, models, detections_json) -> None:
    """ValueError naming the first detection whose image or object the dataset does not have, or whose box
    lies outside its image or far past it (``box_outside_image``: corners given as [x1, y1, x2, y2], say)."""
    frame_of = {(f.scene_id, f.im_id): f for f in frames}
    sizes = {}
    for i, d in enumerate(detections):
        where = f"{detections_json}: detection {i}"
        if (d.scene_id, d.im_id) not in frame_of:
            raise ValueError(f"{where}: image (scene {d.scene_id}, im {d.im_id}) is not in the dataset")
        if d.obj_id not in models:
            raise ValueError(f"{where}: object {d.obj_id} is not a model of the dataset {sorted(models)}")
        if (d.scene_id, d.im_id) not in sizes:
            sizes[(d.scene_id, d.im_id)] = image_size(frame_of[(d.scene_id, d.im_id)])
        problem = box_outside_image(d.box, *sizes[(d.scene_id, d.im_id)])
        if problem is not None:
            x1, y1, x2, y2 = d.box.tolist()
            raise ValueError(f"{where}: 'bbox' [{x1:g}, {y1:g}, {x2 - x1:g}, {y2 - y1:g}] is not a box of image "
                             f"(scene {d.scene_id}, im {d.im_id}): {problem}. BOP boxes are [x, y, w, h] (top-left "
                             "corner, width, height), not corners [x1, y1, x2, y2]")


def repeated_entries(items, key) -> int:
    """How many of ``items`` repeat an earlier one exactly (equal ``key(item)``)."""
    seen = set()
    repeats = 0
    for item in items:
        k = key(item)
        repeats += k in seen
        seen.add(k)
    return repeats


def estimate_key(e) -> tuple:
    return e.scene_id, e.im_id, e.obj_id, e.score, e.R.tobytes(), e.t.tobytes()


def detection_key(d) -> tuple:
    return d.scene_id, d.im_id, d.obj_id, d.score, d.box.tobytes()


def repeat_note(path, repeats: int, total: int, what: str) -> str | None:
    """The warning (and report note) for ``repeats`` exact repeats among ``total`` entries of ``path``."""
    if not repeats:
        return None
    return (f"{path}: {repeats} of {total} {what} repeat an earlier one exactly: they are kept and scored as "
            "estimates of their own, as BOP scores every row (a repeat of a found instance's estimate is a false "
            "positive, and can take a target's place in the BOP recalls); remove them if they are not meant")


def _by_score(items) -> dict[tuple[int, int, int], list[int]]:
    """Indices of ``items`` per (scene_id, im_id, obj_id), by descending score (ties in their order)."""
    groups = defaultdict(list)
    for i in sorted(range(len(items)), key=lambda i: -items[i].score):  # sorted is stable
        groups[(items[i].scene_id, items[i].im_id, items[i].obj_id)].append(i)
    return groups


def link_detections(detections, estimates, detections_json="detections", results_csv="results") -> list[int]:
    """Index into ``estimates`` of each detection's estimate: within an (image, object), the k-th best-scored
    detection goes with the k-th best-scored estimate. ValueError naming both files and the first (image,
    object) where they hold different numbers of entries."""
    dets, ests = _by_score(detections), _by_score(estimates)
    for key in sorted(dets.keys() | ests.keys()):
        if len(dets.get(key, ())) != len(ests.get(key, ())):
            raise ValueError(
                f"{detections_json} and {results_csv} do not pair one box to one estimate: (scene {key[0]}, "
                f"im {key[1]}, obj {key[2]}) has {len(dets.get(key, ()))} detection(s) and "
                f"{len(ests.get(key, ()))} estimate(s)")
    estimate_of = [0] * len(detections)
    for key, det_idx in dets.items():
        for d, e in zip(det_idx, ests[key]):
            estimate_of[d] = e
    return estimate_of


def _clipped_boxes(detections, width: int, height: int) -> torch.Tensor:
    if not detections:
        return torch.zeros((0, 4), dtype=torch.float64)
    boxes = torch.as_tensor(np.stack([d.box for d in detections]), dtype=torch.float64)
    return clip_boxes_to_image(boxes, (height, width))


def paper_records(estimates, frames, models, renderer, detections=None) -> dict[int, dict[str, np.ndarray]]:
    """Per object: ``scores``, ``is_tp`` (per detection), ``num_gt``; per found GT instance ``add``, ``adds``
    (fractions of the diameter), ``rot_deg``, ``trans_m``, ``vss`` of its estimate and, with ``detections``
    (``Detection2D``, one per estimate, see ``link_detections``), ``iou``. Without ``detections`` the boxes of
    the estimates' rendered masks are the detections (module docstring)."""
    by_image = defaultdict(list)
    for e in estimates:
        by_image[(e.scene_id, e.im_id)].append(e)
    dets_by_image = defaultdict(list)
    if detections is not None:
        estimate_of = link_detections(detections, estimates)
        for d, e in zip(detections, estimate_of):
            dets_by_image[(d.scene_id, d.im_id)].append((d, estimates[e]))
    records: dict[int, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for frame in frames:
        gts = [g for g in frame.instances if g.obj_id in models]
        size = image_size(frame)
        if (renderer.width, renderer.height) != size:
            renderer.resize(*size)
        gt_masks = _full_masks(renderer, gts, frame.K)
        # Ground truth that projects entirely outside the image has no box: it takes no part.
        in_image = gt_masks.flatten(1).any(1).tolist()
        gts, gt_masks = [g for g, keep in zip(gts, in_image) if keep], gt_masks[in_image]
        if detections is None:
            ests = by_image.get((frame.scene_id, frame.im_id), [])
            est_masks = _full_masks(renderer, ests, frame.K)
            in_image = est_masks.flatten(1).any(1).tolist()  # no rendered box, no detection
            ests, est_masks = [e for e, keep in zip(ests, in_image) if keep], est_masks[in_image]
            boxes, found_by = mask_boxes(est_masks).reshape(-1, 4), ests
        else:
            pairs = dets_by_image.get((frame.scene_id, frame.im_id), [])
            found_by, ests = [d for d, _ in pairs], [e for _, e in pairs]
            est_masks = _full_masks(renderer, ests, frame.K)
            boxes = _clipped_boxes(found_by, *size)
        for g in gts:
            records[g.obj_id]["num_gt"].append(1)
        matched = match_detections_to_gt(
            boxes, [d.score for d in found_by], [d.obj_id for d in found_by], [0] * len(found_by),
            mask_boxes(gt_masks).reshape(-1, 4), [g.obj_id for g in gts], [0] * len(gts),
        )
        for d, j in zip(found_by, matched.tolist()):
            records[d.obj_id]["scores"].append(d.score)
            records[d.obj_id]["is_tp"].append(j >= 0)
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
            overlaps = vss(est_tp, gt_tp).tolist()
            ious = pose_iou(est_tp, gt_tp).tolist() if detections is not None else [None] * len(tp)
            for i, iou, overlap in zip(tp, ious, overlaps):
                records[ests[i].obj_id]["vss"].append(overlap)
                if iou is not None:
                    records[ests[i].obj_id]["iou"].append(iou)
    return {obj_id: {k: np.asarray(v) for k, v in rec.items()} for obj_id, rec in sorted(records.items())}


def _mean_or_none(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def paper_rows(records, names) -> dict[str, dict]:
    """Table rows: F1 (best over thresholds), AP (all-point), IoU (> 0.5; None without it), VSS (mean), ADD
    and ADD-S (< 10 % diameter)."""
    rows = {}
    for obj_id, rec in records.items():
        num_gt = len(rec.get("num_gt", ()))
        f1 = ap = None
        if num_gt:
            scores, is_tp = rec.get("scores", np.zeros(0)), rec.get("is_tp", np.zeros(0, bool))
            f1 = float(np.max(f1_sweep(scores, is_tp, num_gt)[3]))
            ap = average_precision(*precision_recall_curve(scores, is_tp, num_gt)[1:])
        rows[names.get(obj_id, str(obj_id))] = {
            "F1": f1,
            "AP": ap,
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


TARGETS_FILE = "test_targets_bop19.json"


def dataset_targets(root: Path, frames) -> list[dict]:
    """BOP's test_targets_bop19.json when the dataset has it, else made the way BOP made those files (the
    toolkit's ``get_im_targets``) from every frame: per image and object, inst_count = its instances with
    visib_fract >= 0.1 (every instance without scene_gt_info.json), objects with none left out."""
    if (root / TARGETS_FILE).is_file():
        return load_targets(root, TARGETS_FILE)
    counts = defaultdict(int)
    for f in frames:
        for g in f.instances:
            if g.visib_fract is None or g.visib_fract >= VISIB_GT_MIN:
                counts[(f.scene_id, f.im_id, g.obj_id)] += 1
    return [{"scene_id": s, "im_id": i, "obj_id": o, "inst_count": n} for (s, i, o), n in sorted(counts.items())]


def _target_rule(targets: str) -> float:
    if targets not in TARGET_RULES:
        raise ValueError(f"targets must be one of {sorted(TARGET_RULES)}, got {targets!r}")
    return TARGET_RULES[targets]


def detection_note(detections_json, num_detections: int) -> str:
    """What the detection metrics were computed from (shown under the paper table)."""
    if detections_json is None:
        return ("No detections file: detection F1/AP are computed from the boxes of the estimates' rendered "
                "poses, not from the network's boxes, and pose IoU is not computed (it would be 100 % by "
                "construction). Pass detections=<detections.json> for the paper's protocol.")
    return (f"Detection F1/AP from the {num_detections} network boxes of {detections_json}; pose IoU, VSS, "
            "ADD and ADD-S from the rendered poses of their estimates.")


def missing_targets_warning(targets_file: Path, num_images: int) -> str:
    return (f"{targets_file} not found: the targets are made from the ground truth of all {num_images} images "
            "of the split (per image and object, its instances >= 10 % visible), not BOP's list, which may hold "
            "fewer images and instances; the BOP numbers are then not the leaderboard's. Put the dataset's "
            f"{TARGETS_FILE} there to score on it")


def target_note(targets: str, targets_file: Path | None) -> str:
    """Which targets and which ground truth the BOP recalls count (shown under the BOP table); ``targets_file``
    is the file they come from, None when they were made from the ground truth."""
    source = (f"{targets_file}" if targets_file is not None else
              f"the ground truth ({TARGETS_FILE} not found: per image and object, the instances >= 10 % visible)")
    if targets == "toolkit":
        return (f"Targets from {source}. Valid ground truth: per image and object, the inst_count most visible "
                "instances (the BOP toolkit's rule).")
    return (f"Targets from {source}. Valid ground truth: the instances of the targets' objects with visib_fract "
            ">= 0.1 (the BOP toolkit's earlier rule, not the leaderboard's).")


def evaluation_models(root) -> str:
    """The models folder BOP computes errors on: ``models_eval`` when the dataset has one, else ``models``."""
    return "models_eval" if (Path(root) / "models_eval").is_dir() else "models"


def evaluate_results(
    dataset_root, results_csv, out_dir, split: str = "test", models_subdir: str | None = None,
    names: dict[int, str] | None = None, renderer=None, detections=None, targets: str = "toolkit",
) -> dict:
    """Score ``results_csv`` against ``dataset_root/split`` and write the report (module docstring) to ``out_dir``.

    models_subdir: default ``models_eval`` when present (BOP computes errors on those), else ``models``.
    detections: BOP 2D detection results JSON (one box per estimate) for the detection metrics, or None
    (the rendered poses' boxes stand in). targets: valid ground truth of the BOP metrics, "toolkit" (the
    inst_count most visible instances, the BOP leaderboard's rule) or "visib_fract" (visib_fract >= 0.1).
    Returns ``{"paper": rows, "bop": evaluate_bop result without per-estimate arrays, "notes": [str],
    "markdown": str}``.
    """
    root, out_dir, results_csv = Path(dataset_root), Path(out_dir), Path(results_csv)
    visib_gt_min = _target_rule(targets)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset root {root} does not exist")
    models = load_models(root, models_subdir or evaluation_models(root))
    frames = load_frames(root, split)
    estimates = read_results_csv(results_csv)
    check_estimates_in_dataset(estimates, frames, models, results_csv)
    input_notes = [repeat_note(results_csv, repeated_entries(estimates, estimate_key), len(estimates), "rows")]
    boxes = None
    if detections is not None:
        detections = Path(detections)
        boxes = read_detections_json(detections)
        check_detections_in_dataset(boxes, frames, models, detections)
        link_detections(boxes, estimates, detections, results_csv)  # fails early, naming both files
        input_notes.append(repeat_note(detections, repeated_entries(boxes, detection_key), len(boxes), "entries"))
    input_notes = [note for note in input_notes if note is not None]  # shown under the paper table too
    targets_file = root / TARGETS_FILE if (root / TARGETS_FILE).is_file() else None
    missing_targets = [] if targets_file else [missing_targets_warning(root / TARGETS_FILE, len(frames))]
    for note in [*input_notes, *missing_targets]:
        warnings.warn(note, stacklevel=2)
    target_list = dataset_targets(root, frames)
    target_images = {(t["scene_id"], t["im_id"]) for t in target_list}
    frames = [f for f in frames if (f.scene_id, f.im_id) in target_images]
    names = LMO_NAMES if names is None else names

    own_renderer = renderer is None
    if own_renderer:
        from ssd6d.render.renderer import Renderer

        renderer = Renderer({i: m.mesh for i, m in models.items()}, 640, 480)
    try:
        records = paper_records(estimates, frames, models, renderer, boxes)
        bop = evaluate_bop(estimates, frames, models, target_list, renderer, visib_gt_min=visib_gt_min)
    finally:
        if own_renderer:
            renderer.close()

    paper = paper_rows(records, names)
    bop_table = bop_rows(bop, names)
    notes = [detection_note(detections, len(boxes or ())), *input_notes]
    bop_notes = [target_note(targets, targets_file), *bop["notes"]]
    markdown = (
        f"## Paper metrics ({len(estimates)} estimates, {sum(len(r.get('num_gt', ())) for r in records.values())}"
        f" ground-truth instances)\n\n{format_markdown(paper, PAPER_COLUMNS)}"
        + "".join(f"\n_{note}_\n" for note in notes)
        + f"\n## BOP'19 metrics ({bop['targets_count']} targets)\n\n{format_markdown(bop_table, BOP_COLUMNS)}"
        + "".join(f"\n_{note}_\n" for note in bop_notes)
    )
    write_text_atomic(out_dir / "metrics.md", markdown)
    write_text_atomic(out_dir / "paper_metrics.csv", format_csv(paper, PAPER_COLUMNS))
    write_text_atomic(out_dir / "bop_metrics.csv", format_csv(bop_table, BOP_COLUMNS))
    summary = {k: v for k, v in bop.items() if k not in ("errors", "recalls")}
    summary["recalls"] = {k: None if v is None else np.asarray(v).tolist() for k, v in bop["recalls"].items()}
    summary["targets"] = targets
    summary["targets_file"] = None if targets_file is None else str(targets_file)
    meta = {"detections": None if detections is None else str(detections), "notes": notes}
    write_text_atomic(out_dir / "metrics.json",
                      json.dumps({"paper": paper, "paper_meta": meta, "bop": summary}, indent=1, default=str))
    write_plots(records, models, names, out_dir / "plots")
    return {"paper": paper, "bop": summary, "notes": notes, "markdown": markdown}
