"""The evaluation report of a BOP results CSV on a BOP dataset: the paper's metrics, BOP'19's, tables, plots.

``write_report(dataset_root, results_csv, out_dir, detections=None, targets="toolkit")`` writes to ``out_dir``
(``ssd6d.evaluate_results(results_csv, dataset_root)`` is the API's door to it):

- ``metrics.md`` (per-object tables like the paper's: F1, AP; pose IoU, VSS, ADD, ADD-S; and BOP's AR_VSD,
  AR_MSSD, AR_MSPD, AR), ``paper_metrics.csv``, ``bop_metrics.csv``, ``metrics.json``;
- with a detections file, COCO-style detection AP (AP@[.5:.95], AP50, AP75 by pycocotools, as BOP's 2D
  detection task: ``ssd6d.eval.coco``) in ``metrics.md`` and ``metrics.json``, and the files it was computed
  on, ``coco_ground_truth.json`` and ``coco_detections.json`` (pycocotools' ``COCO`` / ``loadRes`` read them);
- ``plots/``: F1 against the detection threshold, precision-recall, ADD(-S) recall against the threshold
  (fraction of the diameter), histograms of rotation and translation errors.

Paper metrics, as in SSD-6D: detection F1 (the best over the score thresholds) and AP use the network's 2D
boxes, pose IoU the boxes of the rendered poses (records: ``ssd6d.eval.paper_records``; the acceptance
thresholds, ADD(-S) < 0.1 x diameter and pose IoU > 0.5: ``ssd6d.eval.pose.is_add_correct``,
``is_pose_iou_correct``).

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

Inputs are checked before any scoring (``ssd6d.eval.report_checks``): a detection box outside its image, or reaching past it by more than half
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

from ssd6d.data.bop import load_frames, load_models, load_targets, read_detections_json, read_results_csv
from ssd6d.eval.bop import TOOLKIT_RULE, VISIB_GT_MIN, evaluate_bop
from ssd6d.eval.coco import COCO_METRICS, coco_detection_ap, coco_ground_truth, coco_results
from ssd6d.eval.detection import average_precision, f1_sweep, precision_recall_curve
from ssd6d.eval.paper_records import link_detections, paper_records
from ssd6d.eval.plots import (
    plot_add_recall,
    plot_error_histogram,
    plot_f1_vs_threshold,
    plot_precision_recall,
)
from ssd6d.eval.pose import add_recall_curve, is_add_correct, is_pose_iou_correct
from ssd6d.eval.report_checks import (
    check_detections_in_dataset,
    check_estimates_in_dataset,
    detection_key,
    estimate_key,
    repeat_note,
    repeated_entries,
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
TARGET_RULES = {"toolkit": TOOLKIT_RULE, "visib_fract": VISIB_GT_MIN}  # targets= -> evaluate_bop's visib_gt_min


def _mean_or_none(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _accepted_fraction(is_correct, values) -> float | None:
    """The fraction of ``values`` the paper's acceptance test ``is_correct`` (``ssd6d.eval.pose``) passes."""
    return float(is_correct(values).double().mean()) if len(values) else None


def paper_rows(records, names) -> dict[str, dict]:
    """Table rows: F1 (best over thresholds), AP (all-point), IoU (> 0.5; None without it), VSS (mean), ADD
    and ADD-S (< 10 % diameter)."""
    rows = {}
    for obj_id, rec in records.items():
        num_gt = rec.get("num_gt", 0)
        f1 = ap = None
        if num_gt:
            scores, is_tp = rec.get("scores", np.zeros(0)), rec.get("is_tp", np.zeros(0, bool))
            f1 = float(np.max(f1_sweep(scores, is_tp, num_gt)[3]))
            ap = average_precision(*precision_recall_curve(scores, is_tp, num_gt)[1:])
        rows[names.get(obj_id, str(obj_id))] = {
            "F1": f1,
            "AP": ap,
            "IoU": _accepted_fraction(is_pose_iou_correct, rec.get("iou", ())),
            "VSS": _mean_or_none(rec.get("vss", ())),
            # add/adds are fractions of the diameter already: the paper's threshold of a diameter of 1
            "ADD": _accepted_fraction(lambda errors: is_add_correct(errors, 1.0), rec.get("add", ())),
            "ADD-S": _accepted_fraction(lambda errors: is_add_correct(errors, 1.0), rec.get("adds", ())),
        }
    return rows


def write_plots(records, models, names, plot_dir: Path) -> list[Path]:
    """F1 vs threshold (all objects pooled), PR per object, ADD(-S) recall vs threshold, error histograms."""
    paths = []
    scores = np.concatenate([r.get("scores", np.zeros(0)) for r in records.values()])
    is_tp = np.concatenate([r.get("is_tp", np.zeros(0, bool)) for r in records.values()])
    num_gt = sum(r.get("num_gt", 0) for r in records.values())
    if num_gt and len(scores):
        thresholds, precision, recall, f1 = f1_sweep(scores, is_tp, num_gt)
        paths.append(plot_f1_vs_threshold(thresholds, f1, plot_dir / "f1_vs_threshold.png", precision, recall))
        curves = {}
        for obj_id, r in records.items():
            if len(r.get("scores", ())) and r.get("num_gt", 0):
                _, p, rc = precision_recall_curve(r["scores"], r["is_tp"], r["num_gt"])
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


def coco_section(coco: dict | None, why_not: str | None) -> str:
    """The report's COCO AP table (values x 100) and what it was computed on, or why it was not."""
    if coco is None:
        return f"\n## COCO detection AP\n\n_Not computed: {why_not}._\n"
    cells = " | ".join(f"{100 * coco[m]:.1f}" if coco[m] is not None else "n/a" for m in COCO_METRICS)
    return (f"\n## COCO detection AP ({coco['detections']} detections, {coco['ground_truth']} ground-truth boxes, "
            f"{coco['images']} images)\n\n| boxes | AP@[.5:.95] | AP50 | AP75 |\n|---|---|---|---|\n"
            f"| {coco['boxes']} | {cells} |\n\n_pycocotools' COCOeval (bbox) on ground truth made as BOP's "
            f"scene_gt_coco{'' if coco['boxes'] == 'amodal' else '_modal'}.json is, from scene_gt_info.json, for "
            "the targets' images; the files: coco_ground_truth.json, coco_detections.json beside this report._\n")


def write_coco(frames, models, boxes, out_dir: Path, coco_boxes: str) -> tuple[dict | None, str | None]:
    """COCO detection AP of the detection ``boxes`` (``ssd6d.eval.coco``) with the files it is computed on
    written to ``out_dir``; (None, why) without detections or without scene_gt_info.json boxes."""
    if boxes is None:
        return None, "it needs the network's boxes, detections=<detections.json>"
    ground_truth = coco_ground_truth(frames, set(models), coco_boxes)
    if ground_truth is None:
        return None, "the dataset has no scene_gt_info.json (bbox_obj, bbox_visib) to take the boxes from"
    results = coco_results(boxes, ground_truth)
    write_text_atomic(out_dir / "coco_ground_truth.json", json.dumps(ground_truth))
    write_text_atomic(out_dir / "coco_detections.json", json.dumps(results))
    coco = coco_detection_ap(ground_truth, results)
    counts = {"boxes": coco_boxes, "images": len(ground_truth["images"]),
              "ground_truth": len(ground_truth["annotations"]), "detections": len(results)}
    return {**coco, **counts}, None


def evaluation_models(root) -> str:
    """The models folder BOP computes errors on: ``models_eval`` when the dataset has one, else ``models``."""
    return "models_eval" if (Path(root) / "models_eval").is_dir() else "models"


def write_report(
    dataset_root, results_csv, out_dir, split: str = "test", models_subdir: str | None = None,
    names: dict[int, str] | None = None, renderer=None, detections=None, targets: str = "toolkit",
    coco_boxes: str = "amodal",
) -> dict:
    """Score ``results_csv`` against ``dataset_root/split`` and write the report (module docstring) to ``out_dir``.

    models_subdir: default ``models_eval`` when present (BOP computes errors on those), else ``models``.
    detections: BOP 2D detection results JSON (one box per estimate) for the detection metrics, or None
    (the rendered poses' boxes stand in). targets: valid ground truth of the BOP metrics, "toolkit" (the
    inst_count most visible instances, the BOP leaderboard's rule) or "visib_fract" (visib_fract >= 0.1).
    coco_boxes: the COCO AP's ground-truth boxes, "amodal" (BOP's default, the whole object's) or "modal"
    (the visible part's), see ``ssd6d.eval.coco``.
    Returns ``{"paper": rows, "bop": evaluate_bop result without per-estimate arrays, "coco": AP, AP50, AP75
    and counts, or None, "notes": [str], "markdown": str}``.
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

    coco, coco_missing = write_coco(frames, models, boxes, out_dir, coco_boxes)
    paper = paper_rows(records, names)
    bop_table = bop_rows(bop, names)
    notes = [detection_note(detections, len(boxes or ())), *input_notes]
    bop_notes = [target_note(targets, targets_file), *bop["notes"]]
    markdown = (
        f"## Paper metrics ({len(estimates)} estimates, {sum(r.get('num_gt', 0) for r in records.values())}"
        f" ground-truth instances)\n\n{format_markdown(paper, PAPER_COLUMNS)}"
        + "".join(f"\n_{note}_\n" for note in notes)
        + f"\n## BOP'19 metrics ({bop['targets_count']} targets)\n\n{format_markdown(bop_table, BOP_COLUMNS)}"
        + "".join(f"\n_{note}_\n" for note in bop_notes)
        + coco_section(coco, coco_missing)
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
                      json.dumps({"paper": paper, "paper_meta": meta, "bop": summary, "coco": coco}, indent=1,
                                 default=str))
    write_plots(records, models, names, out_dir / "plots")
    return {"paper": paper, "bop": summary, "coco": coco, "notes": notes, "markdown": markdown}
