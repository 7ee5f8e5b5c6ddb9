"""SSD-6D prediction heads: one 3x3 convolution per feature map predicting, for each default box,
``C + 1`` class logits (index 0 = background), ``V`` view logits, ``R`` in-plane logits and 4 box offsets
(``ssd6d.geometry.boxes`` encoding). The paper's heads are that one convolution (``hidden_channels=0``);
``hidden_channels > 0`` puts a 3x3 convolution + BatchNorm + ReLU of that width before it, per map. With
``pose=False`` they predict the class logits and box offsets only (a network whose views come from a box pose
head, ``ssd6d.model.box_pose``).

Outputs are flattened map by map, row-major over locations, then box: the order of
``ssd6d.model.priors.default_boxes``, so prediction ``a`` belongs to default box ``a``.
"""

from __future__ import annotations

import torch
from torch import nn


class PredictionHeads(nn.Module):
    """Per-map 3x3 convolutions. ``forward(maps)`` with ``maps[k]: (B, in_channels[k], f_k, f_k)`` returns
    ``(cls_logits (B, A, C+1), view_logits (B, A, V), inplane_logits (B, A, R), box_offsets (B, A, 4))``,
    the view and in-plane logits None with ``pose=False``."""

    def __init__(
        self,
        in_channels: list[int],
        boxes_per_location: list[int],
        num_classes: int,
        num_views: int,
        num_inplanes: int,
        hidden_channels: int = 0,
        pose: bool = True,
    ):
        super().__init__()
        if len(in_channels) != len(boxes_per_location):
            raise ValueError(f"{len(in_channels)} feature maps but {len(boxes_per_location)} box counts")
        if min(num_classes, num_views, num_inplanes) < 1:
            raise ValueError(
                f"need >= 1 class, view and in-plane bin, got {num_classes}, {num_views}, {num_inplanes}"
            )
        self.pose = pose
        self.splits = (num_classes + 1, num_views, num_inplanes, 4) if pose else (num_classes + 1, 4)
        per_box = sum(self.splits)
        def head(c: int, k: int) -> nn.Module:
            if hidden_channels <= 0:
                return nn.Conv2d(c, k * per_box, kernel_size=3, padding=1)
            return nn.Sequential(
                nn.Conv2d(c, hidden_channels, kernel_size=3, padding=1, bias=False),
                nn.BatchNorm2d(hidden_channels),
                nn.ReLU(inplace=True),
                nn.Conv2d(hidden_channels, k * per_box, kernel_size=3, padding=1),
            )

        self.convs = nn.ModuleList(head(c, k) for c, k in zip(in_channels, boxes_per_location))

    def forward(self, maps: list[torch.Tensor]) -> tuple[torch.Tensor, ...]:
        if len(maps) != len(self.convs):
            raise ValueError(f"expected {len(self.convs)} feature maps, got {len(maps)}")
        per_box = sum(self.splits)
        # (B, k * D, H, W) -> (B, H, W, k * D) -> (B, H * W * k, D): locations row-major, then box
        flat = [
            conv(x).permute(0, 2, 3, 1).reshape(x.shape[0], -1, per_box) for conv, x in zip(self.convs, maps)
        ]
        outputs = torch.cat(flat, dim=1).split(self.splits, dim=-1)
        if not self.pose:
            return outputs[0], None, None, outputs[1]
        return outputs
