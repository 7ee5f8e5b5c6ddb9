"""The SSD-6D network: backbone (``ssd6d.model.backbone``) + per-map prediction heads.

``SSD6D.forward`` takes RGB images ``(B, 3, S, S)`` in [0, 1] (square, any size the backbone accepts;
normalised inside with the backbone's mean/std) and returns raw tensors, no loss and no decoding:

    cls_logits (B, A, C+1)   index 0 = background
    view_logits (B, A, V)
    inplane_logits (B, A, R)
    box_offsets (B, A, 4)    ssd6d.geometry.boxes encoding relative to ``priors(S)``

with ``A = num_default_boxes(S)`` default boxes, ``priors(S)`` (A, 4) xyxy pixels in the same order.
"""

from __future__ import annotations

import torch
from torch import nn

from ssd6d.model.backbone import FreezableBackbone
from ssd6d.model.heads import PredictionHeads
from ssd6d.model.priors import DEFAULT_ASPECT_RATIOS, boxes_per_location, default_boxes, linear_scales


class SSD6D(nn.Module):
    """SSD-6D. ``aspect_ratios`` (one list per map, default ``DEFAULT_ASPECT_RATIOS`` for six maps) fixes
    the boxes per location; ``scales`` (maps + 1 fractions of the image side) default to ``linear_scales``;
    ``head_channels``: see ``PredictionHeads`` (0 = the paper's single 3x3 convolution per map).
    """

    def __init__(
        self,
        backbone: FreezableBackbone,
        num_classes: int,
        num_views: int,
        num_inplanes: int,
        aspect_ratios: list[list[float]] | None = None,
        scales: list[float] | None = None,
        head_channels: int = 0,
    ):
        super().__init__()
        num_maps = len(backbone.out_channels)
        if aspect_ratios is None:
            if num_maps != len(DEFAULT_ASPECT_RATIOS):
                raise ValueError(f"the backbone has {num_maps} maps: give aspect_ratios for each")
            aspect_ratios = DEFAULT_ASPECT_RATIOS
        self.backbone = backbone
        self.num_classes, self.num_views, self.num_inplanes = num_classes, num_views, num_inplanes
        self.aspect_ratios = [list(map(float, ratios)) for ratios in aspect_ratios]
        self.scales = list(scales) if scales is not None else linear_scales(num_maps)
        default_boxes(
            backbone.feature_sizes(backbone.default_image_size),
            backbone.default_image_size,
            self.scales,
            self.aspect_ratios,
        )  # fail early on an inconsistent configuration
        self.heads = PredictionHeads(
            backbone.out_channels,
            boxes_per_location(self.aspect_ratios),
            num_classes,
            num_views,
            num_inplanes,
            head_channels,
        )
        self.register_buffer("mean", torch.tensor(backbone.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(backbone.std).view(1, 3, 1, 1), persistent=False)
        self._priors: dict[int, torch.Tensor] = {}

    @property
    def default_image_size(self) -> int:
        return self.backbone.default_image_size

    def priors(self, image_size: int | None = None) -> torch.Tensor:
        """Default boxes (A, 4) xyxy pixels for ``image_size`` (default: the backbone's), cached, on CPU."""
        size = image_size or self.default_image_size
        if size not in self._priors:
            sizes = self.backbone.feature_sizes(size)
            self._priors[size] = default_boxes(sizes, size, self.scales, self.aspect_ratios)
        return self._priors[size]

    def num_default_boxes(self, image_size: int | None = None) -> int:
        """Total number of default boxes (predictions per image) at ``image_size``."""
        sizes = self.backbone.feature_sizes(image_size or self.default_image_size)
        return sum(f * f * k for f, k in zip(sizes, boxes_per_location(self.aspect_ratios)))

    def extra_repr(self) -> str:
        size = self.default_image_size
        return (
            f"classes={self.num_classes}, views={self.num_views}, inplanes={self.num_inplanes}, "
            f"default_boxes@{size}={self.num_default_boxes(size)}"
        )

    def forward(self, images: torch.Tensor) -> dict[str, torch.Tensor]:
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[2] != images.shape[3]:
            raise ValueError(f"expected square RGB images (B, 3, S, S), got {tuple(images.shape)}")
        self.backbone.feature_sizes(images.shape[-1])  # a clear error for images too small for the backbone
        maps = self.backbone((images - self.mean) / self.std)
        cls_logits, view_logits, inplane_logits, box_offsets = self.heads(maps)
        return {
            "cls_logits": cls_logits,
            "view_logits": view_logits,
            "inplane_logits": inplane_logits,
            "box_offsets": box_offsets,
        }
