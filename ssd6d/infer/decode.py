"""Network outputs -> scored, non-overlapping 2D detections.

Conventions: boxes ``xyxy`` pixels of the network input (S x S); class scores are the softmax over
``cls_logits`` (B, A, C+1) with index 0 = background, so foreground class ``c`` (0-based, 0..C-1) is
logit ``c + 1``. Everything is batched over images and default boxes: candidates of all images go
through one ``torchvision.ops.batched_nms`` call, keyed by image and class.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor
from torchvision.ops import batched_nms

from ssd6d.geometry.boxes import DEFAULT_VARIANCES, decode_boxes


class BoxDetections(NamedTuple):
    """Kept detections of a batch, flat over images, sorted by image then decreasing score.

    image_idx, prior_idx, labels: (N,) long (labels are 0-based foreground classes); scores: (N,);
    boxes: (N, 4) xyxy pixels of the network input.
    """

    image_idx: Tensor
    prior_idx: Tensor
    labels: Tensor
    scores: Tensor
    boxes: Tensor


def class_thresholds(score_threshold: float | list[float] | Tensor, num_classes: int) -> Tensor:
    """A scalar or per-class threshold as (C,) float; ValueError for a wrong length or a value outside [0, 1]."""
    thresholds = torch.as_tensor(score_threshold, dtype=torch.float32)
    if thresholds.dim() == 0:
        thresholds = thresholds.expand(num_classes).clone()
    if thresholds.shape != (num_classes,):
        raise ValueError(
            f"score_threshold must be a scalar or {num_classes} values (one per class), "
            f"got shape {tuple(thresholds.shape)}"
        )
    if ((thresholds < 0) | (thresholds > 1)).any():
        raise ValueError(f"score thresholds must lie in [0, 1], got {thresholds.tolist()}")
    return thresholds


def rank_within_group(group: Tensor, scores: Tensor) -> tuple[Tensor, Tensor]:
    """Order of items by group, then decreasing score, and each item's rank within its group.

    group, scores: (N,). Returns ``order`` (N,) long (a permutation) and ``rank`` (N,) long, the rank
    of item ``order[k]`` (0 = best of its group), so ``order[rank < k]`` keeps the top k of every group.
    """
    by_score = scores.argsort(descending=True, stable=True)
    order = by_score[group[by_score].argsort(stable=True)]
    sorted_group = group[order]
    first = torch.searchsorted(sorted_group, sorted_group, right=False)  # index of each group's first item
    return order, torch.arange(len(order), device=order.device) - first


def top_per_group(group: Tensor, scores: Tensor, k: int) -> Tensor:
    """Indices (ascending) of the ``k`` highest-scored items of every group; group, scores: (N,)."""
    order, rank = rank_within_group(group, scores)
    return order[rank < k].sort().values


def decode_detections(
    cls_logits: Tensor,
    box_offsets: Tensor,
    priors: Tensor,
    score_threshold: Tensor,
    nms_iou: float = 0.45,
    top_k: int = 100,
    pre_nms_top_k: int = 1000,
    variances: tuple[float, float] = DEFAULT_VARIANCES,
    max_per_class: int | None = None,
) -> BoxDetections:
    """Threshold, per-class NMS and per-image top-k of SSD outputs.

    Args:
        cls_logits: (B, A, C+1), background at 0. box_offsets: (B, A, 4) against ``priors`` (A, 4) xyxy.
        score_threshold: (C,) per-class minimum score (see ``class_thresholds``); kept scores are strictly above.
        nms_iou: IoU above which a lower-scored box of the same image and class is suppressed.
        top_k: most detections kept per image. pre_nms_top_k: most candidates per image entering NMS
            (bounds its cost when many boxes pass a low threshold). max_per_class: most detections kept per
            image and class, before top_k (None: no cap), so a low threshold does not let one class's
            clutter crowd the others out of the top_k.
    Returns:
        BoxDetections (possibly empty).
    """
    B, A, C1 = cls_logits.shape
    if box_offsets.shape != (B, A, 4) or priors.shape != (A, 4):
        raise ValueError(
            f"need box_offsets (B, A, 4) = {(B, A, 4)} and priors (A, 4) = {(A, 4)}, "
            f"got {tuple(box_offsets.shape)} and {tuple(priors.shape)}"
        )
    if score_threshold.shape != (C1 - 1,):
        raise ValueError(f"score_threshold must have shape ({C1 - 1},), got {tuple(score_threshold.shape)}")
    scores = cls_logits.softmax(dim=-1)[..., 1:]  # (B, A, C)
    image_idx, prior_idx, labels = (scores > score_threshold.to(scores)).nonzero(as_tuple=True)
    candidate_scores = scores[image_idx, prior_idx, labels]

    order, rank = rank_within_group(image_idx, candidate_scores)
    pre = order[rank < pre_nms_top_k]
    image_idx, prior_idx, labels, candidate_scores = (
        image_idx[pre],
        prior_idx[pre],
        labels[pre],
        candidate_scores[pre],
    )
    boxes = decode_boxes(box_offsets[image_idx, prior_idx], priors.to(box_offsets)[prior_idx], variances)

    group = image_idx * (C1 - 1) + labels
    keep = batched_nms(boxes, candidate_scores, group, nms_iou)
    if max_per_class is not None:
        keep = keep[top_per_group(group[keep], candidate_scores[keep], max_per_class)]
    order, rank = rank_within_group(image_idx[keep], candidate_scores[keep])
    keep = keep[order[rank < top_k]]
    return BoxDetections(image_idx[keep], prior_idx[keep], labels[keep], candidate_scores[keep], boxes[keep])
