"""The SSD-6D network: backbone (``ssd6d.model.backbone``) + per-map prediction heads.

``SSD6D.forward`` takes RGB images ``(B, 3, S, S)`` in [0, 1] (square, any size the backbone accepts;
normalised inside with the backbone's mean/std) and returns raw tensors, no loss and no decoding:

    cls_logits (B, A, C+1)   index 0 = background
    view_logits (B, A, V)    not with ``ssd_pose=False``
    inplane_logits (B, A, R) not with ``ssd_pose=False``
    box_offsets (B, A, 4)    ssd6d.geometry.boxes encoding relative to ``priors(S)``

with ``A = num_default_boxes(S)`` default boxes, ``priors(S)`` (A, 4) xyxy pixels in the same order.

With a box pose head (``box_pose="crop"`` or ``"roi"``, ``ssd6d.model.box_pose``) the pool's views and in-plane
angles come from it instead, per detected box: ``forward`` also returns ``pose_maps`` (the backbone's maps, for
``box_pose_logits``), and given ``boxes`` (one (n_i, 4) tensor per image, xyxy input pixels: the training
instances) and their ``box_labels`` (one (n_i,) tensor of 0-based foreground classes per image)
``box_view_logits`` (N, V) and ``box_inplane_logits`` (N, R; (N, V, R) with ``box_inplane_per_view``) of them,
images in order (with ``box_refine`` also ``box_deltas`` (N, 4), ``ssd6d.model.box_pose.box_deltas``).
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from ssd6d.model.backbone import BACKBONES, FreezableBackbone, build_backbone
from ssd6d.model.box_pose import NUM_MAPS, BoxPose, BoxPoseHead, apply_box_deltas, box_deltas, flat_boxes
from ssd6d.model.heads import PredictionHeads
from ssd6d.model.priors import DEFAULT_ASPECT_RATIOS, boxes_per_location, default_boxes, linear_scales


class SSD6D(nn.Module):
    """SSD-6D. ``aspect_ratios`` (one list per map, default ``DEFAULT_ASPECT_RATIOS`` for six maps) fixes
    the boxes per location; ``scales`` (maps + 1 fractions of the image side) default to ``linear_scales``;
    ``head_channels``: see ``PredictionHeads`` (0 = the paper's single 3x3 convolution per map);
    ``box_pose``: None (the paper's: views from the SSD heads), ``"crop"`` or ``"roi"`` (``BoxPoseHead``, with
    crops of ``box_pose_crop`` pixels, outputs per class with ``box_pose_per_class``, in-plane logits of each view
    with ``box_inplane_per_view``, and with ``box_refine`` a correction of each box that the translation then
    comes from, its deltas measured from the box or the crop's square, ``box_refine_frame``, and regressed from
    the view trunk's features or a finer branch of their own, ``box_refine_features``).
    ``ssd_pose``: the SSD heads predict views and in-plane angles too (the paper's); False, with a box pose
    head, leaves them classes and boxes (their views are then only trained and measured, and on the stride-8
    map their convolution costs the most of any trained layer: ``docs/benchmarks.md``).
    """

    # oneDNN's CPU convolutions run faster on channels-last maps (benchmarks/bench_frozen.py, docs/benchmarks.md)
    channels_last_on_cpu = True

    def __init__(
        self,
        backbone: FreezableBackbone,
        num_classes: int,
        num_views: int,
        num_inplanes: int,
        aspect_ratios: list[list[float]] | None = None,
        scales: list[float] | None = None,
        head_channels: int = 0,
        box_pose: str | None = None,
        box_pose_crop: int = 96,
        box_pose_per_class: bool = False,
        box_refine: bool = False,
        box_inplane_per_view: bool = False,
        box_refine_frame: str = "box",
        box_refine_features: str = "shared",
        ssd_pose: bool = True,
    ):
        super().__init__()
        if (box_refine or box_inplane_per_view or not ssd_pose) and box_pose is None:
            raise ValueError("box_refine, box_inplane_per_view and ssd_pose=False need a box pose head "
                             "(box_pose: crop or roi)")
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
            ssd_pose,
        )
        self.box_pose = (None if box_pose is None else
                         BoxPoseHead(backbone.out_channels, num_classes, num_views, num_inplanes, box_pose,
                                     box_pose_crop, box_pose_per_class, box_refine, box_inplane_per_view,
                                     refine_frame=box_refine_frame, refine_features=box_refine_features))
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

    def backbone_maps(self, images: torch.Tensor, num_maps: int | None = None) -> list[torch.Tensor]:
        """The backbone's maps (all, or the ``num_maps`` finest) of [0, 1] RGB images (normalised here)."""
        x = (images - self.mean) / self.std
        if self.channels_last_on_cpu and x.device.type == "cpu":
            x = x.contiguous(memory_format=torch.channels_last)
        return self.backbone(x, num_maps)

    def forward(self, images: torch.Tensor, boxes: list[torch.Tensor] | None = None,
                box_labels: list[torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
        if images.ndim != 4 or images.shape[1] != 3 or images.shape[2] != images.shape[3]:
            raise ValueError(f"expected square RGB images (B, 3, S, S), got {tuple(images.shape)}")
        self.backbone.feature_sizes(images.shape[-1])  # a clear error for images too small for the backbone
        maps = self.backbone_maps(images)
        cls_logits, view_logits, inplane_logits, box_offsets = self.heads(maps)
        outputs = {"cls_logits": cls_logits, "box_offsets": box_offsets}
        if view_logits is not None:
            outputs["view_logits"], outputs["inplane_logits"] = view_logits, inplane_logits
        if self.box_pose is not None:
            outputs["pose_maps"] = maps[:NUM_MAPS]
            if boxes is not None:
                image_idx, flat = flat_boxes(boxes)
                pose = self.box_pose_logits(images, outputs, image_idx, flat, torch.cat(list(box_labels)).long())
                outputs["box_view_logits"], outputs["box_inplane_logits"] = pose.view_logits, pose.inplane_logits
                if pose.box_deltas is not None:
                    outputs["box_deltas"] = pose.box_deltas
                if pose.aux_box_deltas is not None:
                    outputs["box_aux_deltas"] = pose.aux_box_deltas
        return outputs

    def box_pose_logits(self, images: torch.Tensor, outputs: dict, image_idx: torch.Tensor, boxes: torch.Tensor,
                        labels: torch.Tensor) -> BoxPose:
        """View (N, V) and in-plane (N, R; per view (N, V, R)) logits (and with ``box_refine`` corner deltas
        (N, 4), measured from the given boxes whatever the head's ``refine_frame``) of boxes (N, 4) xyxy in
        images[image_idx] (the network input that gave ``outputs``) of 0-based classes ``labels`` (N,), from the box
        pose head."""
        if self.box_pose is None:
            raise ValueError("this network has no box pose head (box_pose=None): its views come from the SSD heads")
        pose = self.box_pose(images, outputs.get("pose_maps"), image_idx, boxes, labels,
                             lambda crops: self.backbone_maps(crops, NUM_MAPS))
        if pose.box_deltas is None or self.box_pose.refine_frame == "box":
            return pose
        reference = self.box_pose.reference_boxes(boxes)
        from_boxes = [None if d is None else box_deltas(boxes, apply_box_deltas(reference, d))
                      for d in (pose.box_deltas, pose.aux_box_deltas)]
        return pose._replace(box_deltas=from_boxes[0], aux_box_deltas=from_boxes[1])


def build_ssd6d(
    backbone: str,
    num_classes: int,
    num_views: int,
    num_inplanes: int,
    image_size: int,
    pretrained: bool | str | Path = False,
    freeze_backbone: bool = False,
    aspect_ratios: list[list[float]] | None = None,
    scales: list[float] | None = None,
    trainable_stages: int = 0,
    head_channels: int = 0,
    box_pose: str | None = None,
    box_pose_crop: int = 96,
    box_pose_per_class: bool = False,
    box_refine: bool = False,
    box_inplane_per_view: bool = False,
    box_refine_frame: str = "box",
    box_refine_features: str = "shared",
    ssd_pose: bool = True,
) -> SSD6D:
    """An SSD6D network on backbone ``backbone`` (a name of ``ssd6d.model.BACKBONES``) for square
    ``image_size`` inputs. ``pretrained`` / ``freeze_backbone`` / ``trainable_stages`` (the last stages of a
    frozen backbone that still train) go to ``build_backbone``; the small timm
    backbones take ``image_size`` as their default size, InceptionV4 keeps 299 as its default (give
    ``image_size`` to ``priors`` explicitly); ``head_channels``, ``box_pose``, ``box_pose_crop``,
    ``box_pose_per_class``, ``box_refine``, ``box_inplane_per_view``, ``box_refine_frame``,
    ``box_refine_features`` and ``ssd_pose`` as in ``SSD6D``.
    Raises ValueError for an input too small for the backbone."""
    if backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {backbone!r}; expected one of {sorted(BACKBONES)}")
    kwargs = {} if backbone == "inception_v4" else {"default_image_size": image_size}
    net = build_backbone(
        backbone, pretrained=pretrained, freeze=freeze_backbone, trainable_stages=trainable_stages, **kwargs
    )
    net.feature_sizes(image_size)  # raises when the maps would vanish
    return SSD6D(net, num_classes, num_views, num_inplanes, aspect_ratios, scales, head_channels, box_pose,
                 box_pose_crop, box_pose_per_class, box_refine, box_inplane_per_view, box_refine_frame,
                 box_refine_features, ssd_pose)
