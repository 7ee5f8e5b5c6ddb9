"""Where accuracy is lost, stage by stage: per BOP'19 target, detection and the pose error of each stage.

For every valid ground-truth instance of a target (the toolkit rule: per image and object, the ``inst_count``
most visible instances) the matched detection is the one of its object whose network box the detection
metrics' greedy matching (``ssd6d.eval.detection``: detections in descending score, IoU > 0.5 with the
instance's ``bbox_obj``) gives it. Its pose errors are taken at four stages:

- ``top``: the network's highest-scored hypothesis, p(view) * p(in-plane), unrefined;
- ``pool_best``: the best hypothesis of the unrefined pool (what a perfect choice before refining would give);
- ``chosen``: the pose the pipeline outputs (verification's choice after refinement);
- ``refined_best``: the best hypothesis of the refined pool (what a perfect verification would give).

Errors are BOP's MSSD / diameter and MSPD x 640 / width (px); a target without a matched detection has
infinite errors at every stage. ``approx AR`` of a stage is the mean over BOP's thresholds (0.05 ... 0.5 of
the diameter, 5 ... 50 px) of the share of targets below it: one estimate per target, so it equals BOP's
AR_MSSD / AR_MSPD whenever the matched detection is also the best-scored estimate of its target. Also per
target: the depth ratio z / z_gt of the top hypothesis (the translation from the box, before refinement) and
of the network's box fitted with the ground-truth rotation (how good the box alone is for depth).

Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, xyxy boxes.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ssd6d.eval.bop import MSPD_THRESHOLDS, MSSD_THRESHOLDS, TOOLKIT_RULE, valid_gt_mask
from ssd6d.eval.bop_errors import mspd, mssd, symmetry_transformations
from ssd6d.eval.detection import match_detections_to_gt
from ssd6d.eval.plots import plot_stage_recall
from ssd6d.eval.pose import model_points
from ssd6d.eval.tables import write_text_atomic
from ssd6d.infer.detections import Detections
from ssd6d.infer.pool import fit_translation_to_box

STAGES = ("top", "pool_best", "chosen", "refined_best")
STAGE_NAMES = {"top": "network's top", "pool_best": "pool's best", "chosen": "chosen",
               "refined_best": "refined pool's best"}
VISIBILITY_BINS = (("< 0.5", 0.0, 0.5), ("0.5 - 0.8", 0.5, 0.8), (">= 0.8", 0.8, math.inf))
MATCH_IOU = 0.5
BOX_FIT_ITERATIONS = 5


@dataclass(frozen=True)
class StageObject:
    """What the errors need of one object: its evaluation points (P, 3) m, symmetries (M, 4, 4), diameter m
    and convex-hull vertices (H, 3) m (for the box fit)."""

    points: torch.Tensor
    symmetries: torch.Tensor
    diameter: float
    hull: torch.Tensor

    @classmethod
    def of(cls, model) -> StageObject:
        """From an ``ssd6d.data.bop.ObjectModel``."""
        symmetries = symmetry_transformations(model.symmetries_discrete, model.symmetries_continuous or ())
        hull = torch.as_tensor(np.asarray(model.mesh.convex_hull.vertices), dtype=torch.float64)
        return cls(model_points(np.asarray(model.mesh.vertices)), symmetries, float(model.diameter), hull)


@dataclass(frozen=True)
class TargetStages:
    """One valid ground-truth instance and what each stage made of it (module docstring). mssd: {stage:
    MSSD / diameter}, mspd: {stage: px at 640 width}; inf when undetected. depth_ratio, depth_ratio_gt_R:
    z / z_gt (NaN when undetected)."""

    scene_id: int
    im_id: int
    obj_id: int
    visib_fract: float
    detected: bool
    detected_visib: bool
    mssd: dict
    mspd: dict
    depth_ratio: float
    depth_ratio_gt_R: float


def _matches(gt_boxes: torch.Tensor, boxes: torch.Tensor, scores: torch.Tensor) -> list[int]:
    """For each GT box (G, 4), the index of the detection among ``boxes`` (D, 4) that the detection metrics'
    greedy matching gives it (``ssd6d.eval.detection.match_detections_to_gt``: in descending score, each
    detection takes its best free GT box of IoU > MATCH_IOU), or -1."""
    matched = [-1] * len(gt_boxes)
    if len(boxes) == 0:
        return matched
    one_group_d, one_group_g = [0] * len(boxes), [0] * len(gt_boxes)  # one image, one object
    gt_of_detection = match_detections_to_gt(boxes, scores, one_group_d, one_group_d, gt_boxes, one_group_g,
                                             one_group_g, MATCH_IOU)
    for d, g in enumerate(gt_of_detection.tolist()):
        if g >= 0:
            matched[g] = d
    return matched


def frame_stages(frame, targets: Sequence[Mapping], network: Detections, refined: Detections,
                 objects: Mapping[int, StageObject], image_width: int,
                 image_height: int | None = None) -> list[TargetStages]:
    """The ``TargetStages`` of one BOP ``frame`` (its ``targets``: records with obj_id and inst_count) from
    its detections before (``network``) and after refinement (``refined``, the same detections in the same
    order, as ``ssd6d.pipeline.detect_stages`` returns them). With ``image_height`` the ground-truth rotation's box
    fit reads a box side at the image's edge as cut there, as the pool's does (``fit_translation_to_box``)."""
    if len(network) != len(refined) or not torch.equal(network.obj_ids, refined.obj_ids):
        raise ValueError(f"network and refined detections differ: {len(network)} against {len(refined)}")
    out = []
    K = torch.as_tensor(frame.K, dtype=torch.float64)
    for target in targets:
        obj_id = int(target["obj_id"])
        instances = [g for g in frame.instances if g.obj_id == obj_id]
        valid = valid_gt_mask(instances, int(target["inst_count"]), TOOLKIT_RULE, (frame.scene_id, frame.im_id, obj_id))
        gts = sorted((g for g, v in zip(instances, valid) if v), key=lambda g: -g.visib_fract)
        if not gts:
            continue
        mine = (network.obj_ids == obj_id).nonzero()[:, 0]
        boxes, scores = network.boxes[mine], network.scores[mine]
        matched = _matches(torch.as_tensor(np.stack([g.bbox_obj for g in gts])), boxes, scores)
        visib = torch.as_tensor(np.stack([g.bbox_visib for g in gts]))
        hits_visib = _matches(visib, boxes, scores)
        for gt, match, hit_visib in zip(gts, matched, hits_visib):
            stages = _stage_errors(gt, None if match < 0 else int(mine[match]), network, refined, objects[obj_id],
                                   K, image_width, image_height)
            out.append(TargetStages(frame.scene_id, frame.im_id, obj_id, float(gt.visib_fract), match >= 0,
                                    hit_visib >= 0, *stages))
    return out


def _stage_errors(gt, d: int | None, network: Detections, refined: Detections, obj: StageObject, K, width: int,
                  height: int | None = None):
    """(mssd, mspd, depth_ratio, depth_ratio_gt_R) of GT instance ``gt`` and detection ``d`` (None: missed)."""
    if d is None:
        missed = dict.fromkeys(STAGES, math.inf)
        return missed, dict(missed), math.nan, math.nan
    R = torch.cat([network.pool_R[d], refined.pool_R[d]]).double()  # (2P, 3, 3)
    t = torch.cat([network.pool_t[d], refined.pool_t[d]]).double()
    R_gt, t_gt = (torch.as_tensor(x, dtype=torch.float64)[None].expand(len(R), *np.shape(x)) for x in (gt.R, gt.t))
    P, top, chosen = network.pool_R.shape[1], int(network.best[d]), int(refined.best[d])  # refined may hold fewer
    errors = {}
    for name, values in (("mssd", mssd(R, t, R_gt, t_gt, obj.points, obj.symmetries) / obj.diameter),
                         ("mspd", mspd(R, t, R_gt, t_gt, K, obj.points, obj.symmetries) * 640.0 / width)):
        values = values.tolist()
        errors[name] = {"top": values[top], "pool_best": min(values[:P]), "chosen": values[P + chosen],
                        "refined_best": min(values[P:])}
    z_gt = float(gt.t[2])
    t_fit = fit_translation_to_box(network.boxes[d][None].double(), K[None], R_gt[:1], t[top][None],
                                   obj.hull[None], BOX_FIT_ITERATIONS, None if height is None else (width, height))
    return errors["mssd"], errors["mspd"], float(t[top, 2]) / z_gt, float(t_fit[0, 2]) / z_gt


# ----------------------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------------------
def recall_curve(errors: Sequence[float], thresholds) -> np.ndarray:
    """Share of ``errors`` below each threshold, (T,)."""
    errors = np.asarray(errors, dtype=np.float64)
    return (errors[:, None] < np.asarray(thresholds)[None]).mean(0) if errors.size else np.full(len(thresholds),
                                                                                                  np.nan)


def approx_ar(records: Sequence[TargetStages], metric: str, stage: str) -> float:
    """Mean over BOP's thresholds of the share of ``records`` whose ``metric`` error at ``stage`` is below."""
    thresholds = MSSD_THRESHOLDS if metric == "mssd" else MSPD_THRESHOLDS
    return float(np.mean(recall_curve([getattr(r, metric)[stage] for r in records], thresholds)))


def _median_abs_log(ratios) -> float:
    ratios = np.asarray([r for r in ratios if np.isfinite(r) and r > 0])
    return float(np.median(np.abs(np.log(ratios)))) if ratios.size else math.nan


def summary_row(records: Sequence[TargetStages]) -> dict:
    """The row of a group of targets: counts, detection recalls, approx AR_MSSD per stage, chosen / refined
    best, approx AR_MSPD of the chosen pose and the median |log z / z_gt| of the top hypothesis and of the
    box with the GT rotation."""
    if not records:
        raise ValueError("a summary needs at least one target")
    row = {"targets": len(records), "recall": float(np.mean([r.detected for r in records])),
           "recall_visib": float(np.mean([r.detected_visib for r in records]))}
    for stage in STAGES:
        row[stage] = approx_ar(records, "mssd", stage)
    row["chosen / refined_best"] = row["chosen"] / row["refined_best"] if row["refined_best"] > 0 else math.nan
    row["chosen MSPD"] = approx_ar(records, "mspd", "chosen")
    row["depth err top"] = _median_abs_log(r.depth_ratio for r in records)
    row["depth err GT R"] = _median_abs_log(r.depth_ratio_gt_R for r in records)
    return row


COLUMNS = ("targets", "recall", "recall_visib", *STAGES, "chosen / refined_best", "chosen MSPD", "depth err top",
           "depth err GT R")


def grouped_rows(records: Sequence[TargetStages], names: Mapping[int, str] | None = None) -> tuple[dict, dict]:
    """(per object, per visible fraction) summary rows, each with an ``all`` row last."""
    names = names or {}
    by_object = {}
    for obj_id in sorted({r.obj_id for r in records}):
        by_object[names.get(obj_id, str(obj_id))] = summary_row([r for r in records if r.obj_id == obj_id])
    by_visibility = {}
    for label, lo, hi in VISIBILITY_BINS:
        group = [r for r in records if lo <= r.visib_fract < hi]
        if group:
            by_visibility[label] = summary_row(group)
    by_object["all"] = by_visibility["all"] = summary_row(records)
    return by_object, by_visibility


def stage_table(records: Sequence[TargetStages]) -> str:
    """Markdown: approx AR_MSSD and AR_MSPD of every stage over all targets."""
    lines = ["| stage | approx. AR_MSSD | approx. AR_MSPD |", "|---|---|---|"]
    for stage in STAGES:
        lines.append(f"| {STAGE_NAMES[stage]} | {approx_ar(records, 'mssd', stage):.3f} | "
                     f"{approx_ar(records, 'mspd', stage):.3f} |")
    return "\n".join(lines) + "\n"


def _cell(column: str, value) -> str:
    if column == "targets":
        return str(value)
    return "n/a" if value is None or not np.isfinite(value) else f"{value:.3f}"


def markdown_rows(rows: Mapping[str, Mapping], title: str) -> str:
    """A Markdown table of ``grouped_rows`` rows (fractions and ratios with three decimals)."""
    lines = ["| " + " | ".join([title, *COLUMNS]) + " |", "|" + "---|" * (len(COLUMNS) + 1)]
    for name, row in rows.items():
        label = f"**{name}**" if name == "all" else name
        lines.append("| " + " | ".join([label, *(_cell(c, row[c]) for c in COLUMNS)]) + " |")
    return "\n".join(lines) + "\n"


def records_csv(records: Sequence[TargetStages]) -> str:
    """One CSV line per target: ids, visibility, detection, each stage's errors, depth ratios."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    header = ["scene_id", "im_id", "obj_id", "visib_fract", "detected", "detected_visib",
              *(f"{m}_{s}" for m in ("mssd", "mspd") for s in STAGES), "depth_ratio", "depth_ratio_gt_R"]
    writer.writerow(header)
    for r in records:
        writer.writerow([r.scene_id, r.im_id, r.obj_id, r.visib_fract, int(r.detected), int(r.detected_visib),
                         *(getattr(r, m)[s] for m in ("mssd", "mspd") for s in STAGES), r.depth_ratio,
                         r.depth_ratio_gt_R])
    return buffer.getvalue()


def stage_recalls(records: Sequence[TargetStages]) -> dict[str, dict[str, np.ndarray]]:
    """{metric: {stage: recall at each of BOP's thresholds}} for the plot."""
    return {metric: {STAGE_NAMES[s]: recall_curve([getattr(r, metric)[s] for r in records], thresholds)
                     for s in STAGES}
            for metric, thresholds in (("mssd", MSSD_THRESHOLDS), ("mspd", MSPD_THRESHOLDS))}


def stage_summary(records: Sequence[TargetStages], title: str = "") -> str:
    """Markdown: a heading, the stage table and the detection recall of all ``records``."""
    row = summary_row(records)
    return (f"## Stages ({len(records)} targets{', ' + title if title else ''})\n\n{stage_table(records)}"
            f"\n_detected (IoU > 0.5 with bbox_obj): {row['recall']:.3f}; chosen / refined pool's best: "
            f"{row['chosen / refined_best']:.2f}_\n")


def write_stage_report(records: Sequence[TargetStages], out_dir, names: Mapping[int, str] | None = None,
                       title: str = "") -> str:
    """Write ``stages.md`` (the stage table, per object, per visible fraction), ``targets.csv`` and
    ``stage_recall.png`` to ``out_dir``; returns the Markdown."""
    if not records:
        raise ValueError("no valid ground-truth targets: nothing to report")
    out_dir = Path(out_dir)
    by_object, by_visibility = grouped_rows(records, names)
    markdown = (f"{stage_summary(records, title)}"
                f"\n### Per object (approx. AR_MSSD per stage)\n\n{markdown_rows(by_object, 'object')}"
                f"\n### By visible fraction\n\n{markdown_rows(by_visibility, 'visib_fract')}"
                "\n_recall: a same-object detection with IoU > 0.5 with bbox_obj (recall_visib: with bbox_visib); "
                "stages: approx. AR_MSSD (mean recall over 0.05 ... 0.5 of the diameter, undetected = wrong); "
                "depth err: median abs(log z / z_gt) of the top hypothesis and of the network's box fitted with the "
                "ground-truth rotation._\n")
    write_text_atomic(out_dir / "stages.md", markdown)
    write_text_atomic(out_dir / "targets.csv", records_csv(records))
    plot_stage_recall(stage_recalls(records), {"mssd": MSSD_THRESHOLDS, "mspd": MSPD_THRESHOLDS},
                      out_dir / "stage_recall.png", title)
    return markdown
