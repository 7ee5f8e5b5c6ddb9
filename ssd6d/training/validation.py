"""Validation of a training run on held-out synthetic images.

Metrics (``val/`` prefix):
- ``loss_*``: the training loss terms on the validation batches (mean over batches);
- ``class_accuracy``, ``view_accuracy``, ``inplane_accuracy``: argmax correctness on the positive default
  boxes (the boxes matched to an instance, as in training; class over background + C, view and in-plane
  whatever the class; view and in-plane not for SSD heads without them, ``ssd_pose=False``), and
  ``mean_accuracy``, their mean;
- with a box pose head (``ssd6d.model.box_pose``): ``box_view_accuracy``, ``box_inplane_accuracy``, its argmax
  correctness on every instance at its exact box (per-view in-plane logits summed over the view probabilities,
  ``marginal_inplane_logits``), and ``mean_accuracy`` averages class and these two instead
  (they are the views the pool is made of);
- ``precision``, ``recall``, ``f1``: decoded detections (score > ``score_threshold``, per-class NMS)
  greedily matched to the ground-truth boxes at IoU > 0.5 with the right class (``ssd6d.eval.detection``);
  ``recall_visib_<lo>-<hi>``: the recall of the instances whose visible fraction is in [lo, hi) (the stage
  report's bins, ``ssd6d.eval.stages.VISIBILITY_BINS``), where the ground truth gives ``visib_fract``.

Pictures: the first images with ground-truth boxes (green) and their best detections (red, "obj_id score").
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from typing import NamedTuple

import torch
from torch import nn
from torchvision.utils import draw_bounding_boxes

from ssd6d.eval.detection import match_detections_to_gt
from ssd6d.eval.stages import VISIBILITY_BINS
from ssd6d.infer.decode import BoxDetections, class_thresholds, decode_detections
from ssd6d.model.box_pose import marginal_inplane_logits
from ssd6d.training.batches import TrainingBatch, instance_pose_targets

# (metric name, lo, hi) of each visible-fraction bin of the stage report: recall_visib_0-0.5, ...
VISIBILITY_KEYS = tuple((f"recall_visib_{lo:g}-{min(hi, 1):g}", lo, hi) for _, lo, hi in VISIBILITY_BINS)


class ValidationResult(NamedTuple):
    metrics: dict[str, float]
    pictures: torch.Tensor  # (N, 3, S, S) uint8


def positive_box_hits(outputs: dict[str, torch.Tensor], batch: TrainingBatch) -> dict[str, torch.Tensor]:
    """Correct argmax predictions (counts) of class, view and in-plane (where the SSD heads predict them) on
    the positive default boxes."""
    t = batch.targets
    predicted = (("class", "cls_logits", t.labels), ("view", "view_logits", t.views),
                 ("inplane", "inplane_logits", t.inplanes))
    return {f"{name}_accuracy": (outputs[key].argmax(-1) == labels)[t.positive].sum()
            for name, key, labels in predicted if key in outputs}


def detection_matches(detections: BoxDetections, ground_truth: list[dict], first_image: int) -> torch.Tensor:
    """Index of the batch's ground-truth instance (labels 1..C, images concatenated) each detection (labels
    0-based) matched, -1 for a false positive (``ssd6d.eval.detection.match_detections_to_gt``)."""
    gt_image_ids = torch.cat([torch.full((len(g["labels"]),), first_image + i) for i, g in enumerate(ground_truth)])
    return match_detections_to_gt(
        detections.boxes.cpu(), detections.scores.cpu(), detections.labels.cpu() + 1,
        detections.image_idx.cpu() + first_image,
        torch.cat([g["boxes"] for g in ground_truth]), torch.cat([g["labels"] for g in ground_truth]), gt_image_ids,
    )


def draw_detections(image: torch.Tensor, gt: dict, detections: BoxDetections, index: int, obj_ids: list[int],
                    max_boxes: int = 10) -> torch.Tensor:
    """(3, S, S) uint8 picture of image ``index`` of a batch with its ground truth and its ``max_boxes``
    best detections."""
    picture = (image.detach().cpu().clamp(0, 1) * 255).to(torch.uint8)
    if len(gt["boxes"]):
        picture = draw_bounding_boxes(picture, gt["boxes"], colors="lime", width=1)
    mine = torch.nonzero(detections.image_idx.cpu() == index).squeeze(1)[:max_boxes]  # sorted by score
    if len(mine):
        labels = [f"{obj_ids[c]} {s:.2f}" for c, s in zip(detections.labels.cpu()[mine].tolist(),
                                                           detections.scores.cpu()[mine].tolist())]
        picture = draw_bounding_boxes(picture, detections.boxes.detach().cpu()[mine], labels, colors="red", width=1)
    return picture


@torch.no_grad()
def validate(
    model: nn.Module,
    batches: Iterable[TrainingBatch],
    priors: torch.Tensor,
    loss_fn: nn.Module,
    obj_ids: list[int],
    device: torch.device,
    score_threshold: float = 0.5,
    nms_iou: float = 0.45,
    num_pictures: int = 4,
) -> ValidationResult:
    """Metrics of the module docstring for ``model`` (an SSD6D, not DDP-wrapped) on ``batches``; the
    model is put in eval mode and back in its previous mode."""
    was_training = model.training
    box_pose = getattr(model, "box_pose", None)
    model.eval()
    thresholds = class_thresholds(score_threshold, len(obj_ids))
    priors = priors.to(device)
    sums: dict[str, float] = defaultdict(float)
    num_batches = num_positive = num_detections = num_gt = true_positives = num_images = num_instances = 0
    pictures = []
    for batch in batches:
        batch = batch.to(device)
        if box_pose is None:
            outputs, box_targets = model(batch.images), None
        else:
            boxes, classes, box_targets = instance_pose_targets(batch.ground_truth, device,
                                                                reference=box_pose.reference_boxes)
            outputs = model(batch.images, boxes, classes)
            inplane = marginal_inplane_logits(outputs["box_view_logits"], outputs["box_inplane_logits"])
            for name, logits, labels in zip(("box_view", "box_inplane"), (outputs["box_view_logits"], inplane),
                                            box_targets):
                sums[f"val/{name}_accuracy"] += float((logits.argmax(-1) == labels).sum())
            num_instances += len(box_targets[0])
        for key, value in loss_fn(outputs, batch.targets, box_targets).items():
            if key != "num_pos":
                sums[f"val/{key if key.startswith('loss') else 'loss_' + key}"] += float(value)
        for key, hits in positive_box_hits(outputs, batch).items():
            sums[f"val/{key}"] += float(hits)
        num_positive += int(batch.targets.positive.sum())
        detections = decode_detections(outputs["cls_logits"], outputs["box_offsets"], priors, thresholds, nms_iou)
        matched = detection_matches(detections, batch.ground_truth, num_images)
        true_positives += int((matched >= 0).sum())
        found = torch.zeros(sum(len(g["labels"]) for g in batch.ground_truth), dtype=torch.bool)
        found[matched[matched >= 0]] = True
        visib = torch.cat([g.get("visib_fract", torch.full((len(g["labels"]),), math.nan)).float()
                           for g in batch.ground_truth])
        for key, lo, hi in VISIBILITY_KEYS:
            in_bin = (visib >= lo) & (visib < hi)
            sums[f"{key}/found"] += float(found[in_bin].sum())
            sums[f"{key}/count"] += float(in_bin.sum())
        num_detections += len(detections.scores)
        num_gt += sum(len(g["labels"]) for g in batch.ground_truth)
        for i in range(min(num_pictures - len(pictures), len(batch.images))):
            pictures.append(draw_detections(batch.images[i], batch.ground_truth[i], detections, i, obj_ids))
        num_images += len(batch.images)
        num_batches += 1
    model.train(was_training)
    if num_batches == 0:
        raise ValueError("validate got no batches")
    metrics = {key: value / num_batches for key, value in sums.items() if key.startswith("val/loss")}
    for key in ("class_accuracy", "view_accuracy", "inplane_accuracy"):
        if f"val/{key}" in sums:
            metrics[f"val/{key}"] = sums[f"val/{key}"] / max(num_positive, 1)
    pose_keys = ("view", "inplane")
    if box_pose is not None:
        pose_keys = ("box_view", "box_inplane")
        for key in pose_keys:
            metrics[f"val/{key}_accuracy"] = sums[f"val/{key}_accuracy"] / max(num_instances, 1)
    metrics["val/mean_accuracy"] = sum(metrics[f"val/{k}_accuracy"] for k in ("class", *pose_keys)) / 3
    metrics["val/precision"] = true_positives / max(num_detections, 1)
    metrics["val/recall"] = true_positives / max(num_gt, 1)
    metrics["val/f1"] = 2 * true_positives / max(num_detections + num_gt, 1)
    for key, _, _ in VISIBILITY_KEYS:
        if sums[f"{key}/count"]:
            metrics[f"val/{key}"] = sums[f"{key}/found"] / sums[f"{key}/count"]
    metrics["val/num_positive_boxes"] = float(num_positive)
    return ValidationResult(metrics, torch.stack(pictures) if pictures else torch.zeros(0, 3, 1, 1, dtype=torch.uint8))
