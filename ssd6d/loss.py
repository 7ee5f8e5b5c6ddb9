"""The SSD-6D loss: MultiBox classification and box regression plus view and in-plane classification.

    L = ( sum_{neg} L_class + sum_{pos} (L_class + alpha L_fit + beta L_view + gamma L_inplane) ) / N

``L_class``, ``L_view``, ``L_inplane``: softmax cross-entropy; ``L_fit``: smooth L1 (beta 1) summed over
the 4 box offsets (``ssd6d.geometry.boxes`` encoding); ``pos``: the default boxes matched to an instance
(``ssd6d.data.targets``); ``N``: the number of positives in the batch (1 when there are none, so the loss
stays defined). View and in-plane targets are already symmetry-canonical; nothing special here.

With a box pose head (``ssd6d.model.box_pose``) the predictions also hold ``box_view_logits`` (N, V) and
``box_inplane_logits`` (N, R; per view (N, V, R), read at the true view) of the N training instances, and
``forward`` gets their ``box_targets`` (views (N,), in-plane bins (N,)): ``total`` adds
``beta loss_box_view + gamma loss_box_inplane``, cross-entropies averaged over the instances. The SSD heads'
view terms stay (the single-shot decision is still trained and measured) unless the network has none
(``ssd_pose=False``: predictions without ``view_logits``).
With ``box_refine`` the predictions hold ``box_deltas`` (N, 4) and ``box_targets`` a third tensor, the deltas
from each (jittered) training box to the instance's box: ``total`` adds ``alpha loss_box_fit`` (smooth L1 summed
over the 4 corners, averaged over the instances), and with ``box_aux_deltas`` (the view trunk's own deltas,
``box_refine_features="fine_aux"``) ``alpha loss_box_fit_aux`` of the same targets.

Hard-negative mining, per image: the negatives with the highest background cross-entropy,
``floor(neg_pos_ratio * num_positives)`` of them (1:2 by default). An image without positives (no
object, or none matched) contributes its ``negatives_per_empty_image`` hardest negatives, so empty
backgrounds still teach the network to say "background".
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from ssd6d.data.targets import Targets
from ssd6d.model.box_pose import inplane_given_views


def hard_negative_mask(
    background_loss: torch.Tensor,
    positive: torch.Tensor,
    neg_pos_ratio: float = 2.0,
    negatives_per_empty_image: int = 8,
) -> torch.Tensor:
    """The hardest negatives of each image: ``background_loss`` (B, A), the classification loss of each
    default box against background; ``positive`` (B, A) bool. Returns (B, A) bool, never on a positive."""
    num_pos = positive.sum(dim=1)
    wanted = torch.where(num_pos > 0, (neg_pos_ratio * num_pos).long(), negatives_per_empty_image)
    num_neg = torch.minimum(wanted, (~positive).sum(dim=1))
    loss = background_loss.detach().masked_fill(positive, float("-inf"))
    rank = loss.argsort(dim=1, descending=True).argsort(dim=1)  # rank of each box in its image, 0 = hardest
    return rank < num_neg[:, None]


class SSD6DLoss(nn.Module):
    """``forward(predictions, targets)`` with the ``SSD6D`` output dict (B, A, ...) and stacked ``Targets``
    (B, A) returns ``total`` and its unweighted, N-normalised parts ``loss_cls_pos``, ``loss_cls_neg``,
    ``loss_fit``, ``loss_view``, ``loss_inplane`` (these two where the SSD heads predict views), plus ``num_pos``
    (long); ``total = loss_cls_pos + loss_cls_neg + alpha loss_fit + beta loss_view + gamma loss_inplane``."""

    def __init__(
        self,
        alpha: float = 1.5,
        beta: float = 2.5,
        gamma: float = 1.5,
        neg_pos_ratio: float = 2.0,
        negatives_per_empty_image: int = 8,
    ):
        super().__init__()
        if neg_pos_ratio < 0 or negatives_per_empty_image < 0:
            raise ValueError(
                f"need neg_pos_ratio, negatives_per_empty_image >= 0, got "
                f"{neg_pos_ratio}, {negatives_per_empty_image}"
            )
        self.alpha, self.beta, self.gamma = alpha, beta, gamma
        self.neg_pos_ratio, self.negatives_per_empty_image = neg_pos_ratio, negatives_per_empty_image

    def forward(self, predictions: dict[str, torch.Tensor], targets: Targets,
                box_targets: tuple[torch.Tensor, ...] | None = None) -> dict[str, torch.Tensor]:
        cls_logits = predictions["cls_logits"]
        if (
            cls_logits.shape[:2] != targets.labels.shape
            or predictions["box_offsets"].shape != targets.box_offsets.shape
        ):
            raise ValueError(
                f"predictions {tuple(cls_logits.shape)} do not match targets {tuple(targets.labels.shape)}"
                " (same images and default boxes expected)"
            )
        positive = targets.positive
        cls_loss = F.cross_entropy(cls_logits.flatten(0, 1), targets.labels.flatten(), reduction="none")
        cls_loss = cls_loss.view_as(targets.labels)  # on negatives this is the background loss
        negative = hard_negative_mask(cls_loss, positive, self.neg_pos_ratio, self.negatives_per_empty_image)
        num_pos = positive.sum()
        n = num_pos.clamp(min=1).to(cls_loss.dtype)
        parts = {
            "loss_cls_pos": cls_loss[positive].sum() / n,
            "loss_cls_neg": cls_loss[negative].sum() / n,
            "loss_fit": F.smooth_l1_loss(
                predictions["box_offsets"][positive], targets.box_offsets[positive], reduction="sum"
            )
            / n,
        }
        total = parts["loss_cls_pos"] + parts["loss_cls_neg"] + self.alpha * parts["loss_fit"]
        if "view_logits" in predictions:  # the SSD heads' own views (not with ssd_pose=False)
            for name, key, labels, weight in (
                ("loss_view", "view_logits", targets.views, self.beta),
                ("loss_inplane", "inplane_logits", targets.inplanes, self.gamma),
            ):
                logits = predictions[key][positive]
                parts[name] = F.cross_entropy(logits, labels[positive], reduction="sum") / n
                total = total + weight * parts[name]
        if "box_view_logits" in predictions:
            if box_targets is None:
                raise ValueError("the network has a box pose head: give box_targets (views, inplanes) of its boxes")
            views, inplanes = box_targets[:2]
            refine = "box_deltas" in predictions
            # the box correction, and the view trunk's own deltas (box_refine_features="fine_aux"), a task only
            fit_keys = {k: v for k, v in (("box_deltas", "loss_box_fit"), ("box_aux_deltas", "loss_box_fit_aux"))
                        if k in predictions}
            if refine and len(box_targets) < 3:
                raise ValueError("the box pose head refines boxes: give box_targets (views, inplanes, box deltas)")
            if len(views):
                parts["loss_box_view"] = F.cross_entropy(predictions["box_view_logits"], views)
                # per-view in-plane logits are read at the true view (ssd6d.model.box_pose)
                parts["loss_box_inplane"] = F.cross_entropy(
                    inplane_given_views(predictions["box_inplane_logits"], views), inplanes)
                for key, part in fit_keys.items():
                    parts[part] = (F.smooth_l1_loss(predictions[key], box_targets[2], reduction="sum")
                                   / len(views))
            else:  # no instance in the batch: zero, still in the graph
                parts["loss_box_view"] = parts["loss_box_inplane"] = total * 0
                for part in fit_keys.values():
                    parts[part] = total * 0
            total = total + self.beta * parts["loss_box_view"] + self.gamma * parts["loss_box_inplane"]
            for part in fit_keys.values():
                total = total + self.alpha * parts[part]
        return dict(total=total, **parts, num_pos=num_pos)
