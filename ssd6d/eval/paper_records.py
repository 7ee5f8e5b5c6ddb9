"""The paper's per-object records of a results file: each estimate's (or detection's) box matched to the rendered
ground truth, and the errors of the found instances' estimates (ADD, ADD-S, rotation, translation, VSS, pose IoU).

How a detection goes with its estimate, and what stands in without detections: ``ssd6d.eval.report``'s docstring.
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, xyxy boxes.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch
from torchvision.ops import clip_boxes_to_image

from ssd6d.eval.detection import match_detections_to_gt
from ssd6d.eval.pose import add, adds, mask_boxes, pose_iou, rotation_error_deg, translation_error, vss
from ssd6d.eval.report_checks import image_size


def _stack(items, field: str, shape: tuple) -> np.ndarray:
    return np.array([getattr(i, field) for i in items], dtype=np.float64).reshape(-1, *shape)


def _full_masks(renderer, items, K) -> torch.Tensor:
    if not items:
        return torch.zeros((0, renderer.height, renderer.width), dtype=torch.bool)
    out = renderer.render([i.obj_id for i in items], _stack(items, "R", (3, 3)), _stack(items, "t", (3,)), K, rgb=False)
    return torch.from_numpy(out.masks_full)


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
    """Per object: ``scores``, ``is_tp`` (per detection), ``num_gt`` (a count, absent without ground truth);
    per found GT instance ``add``, ``adds``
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
            records[g.obj_id]["num_gt"] = records[g.obj_id].get("num_gt", 0) + 1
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
    return {obj_id: {k: v if k == "num_gt" else np.asarray(v) for k, v in rec.items()}
            for obj_id, rec in sorted(records.items())}
