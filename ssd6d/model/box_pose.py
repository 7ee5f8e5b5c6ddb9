"""A view decision that sees the object: view and in-plane logits of given boxes (issue 27).

SSD-6D's own heads classify views with one 3x3 convolution at the default box's cell of a stride 16-32 map,
where a small object covers one to three cells. ``BoxPoseHead`` classifies each box from 6 x 6 RoIAlign
samples (``torchvision.ops.roi_align``) of the backbone's three finest maps (stride 8, 16, 32), concatenated,
through two 3x3 convolutions and two linear layers. With ``per_class`` the last layer predicts the views and
in-plane angles of each class and keeps those of the box's class (the view *of that object*; otherwise one set
of outputs shared by all objects must tell every object's views apart at once: on 8 LM-O objects the per-class
outputs learn twice as fast, on the demo's 3 the shared ones are as accurate and score higher, docs/lmo_cpu.md
and docs/view_accuracy.md). Where the features come from (``source``):

- ``"crop"``: the box, squared and enlarged by ``CROP_MARGIN``, is cut out of the network input and resized to
  ``crop_size`` pixels; the backbone runs again on these crops, so every object fills its input;
- ``"roi"``: the backbone's maps of the whole image (the SSD heads' pass); no second pass.

With ``refine_box`` the head also regresses each box's corners towards the object's whole box (issue 26: the
depth comes from the box, and the SSD heads' boxes put it 7-11 % off): ``box_deltas`` (N, 4), each corner's
move in units of ``DELTA_UNIT`` x the box's width or height (``box_deltas``, ``apply_box_deltas``). It sees
the object at ``crop_size`` pixels, where the SSD heads regress from one cell of a coarse map.

Which box the corner deltas are measured from (``refine_frame``): ``"box"``, the given box itself (``box_deltas``
in units of its width and height), or ``"square"``, the square the crop is cut from (before its margin). A crop
shows the square, not the box: the given box's shorter side is nowhere in it, so deltas from the box are
ill-posed along that side (a head trained so barely learns them: its training fit loss fell only from 0.68 to
0.50, where predicting zero gives 0.67). From the square, where the object's box lies is in the crop itself.
``SSD6D.box_pose_logits`` gives the deltas from the given boxes either way.

What the corner deltas are regressed from (``refine_features``): ``"shared"``, the view trunk's features (the
three maps sampled 6 x 6 through one stride-2 convolution: a cell is a sixth of the crop, where a corner must move
by a fortieth), or ``"fine"`` (``source="crop"`` only), a branch of its own: the stride-8 and stride-16 maps sampled
``FINE_SIZE`` x ``FINE_SIZE`` (the stride-8 map of a 96 px crop at its own resolution), with the given box drawn in
as a channel (each sample's share inside it, ``box_mask``), and its corners in the crop (``boxes_in_crops``)
given to the last layer, so the head sees where the box's edges lie against the object's. ``"fine_aux"``: the
deltas of ``"fine"``, and the view trunk regresses them too, as a training task only (``aux_box_deltas``, not
used to correct the box): with ``"fine"`` the view trunk no longer learns from the box loss, and its
validation views fell (docs/lmo_cpu.md, 2026-12-24).

With ``inplane_per_view`` the in-plane logits are those of each view, (N, V, R): the in-plane label is the turn
left after the pose's view is snapped to its nearest label view, and near the pole, where "up" turns fast with
the view's azimuth, that turn depends on which view it was snapped to (the label view's in-plane bin agrees with
the turn about the object's own viewing ray for 97 % of the poses at the equator and 40 % near the pole, at
level 1). A head with one in-plane answer for all views must guess; here each view has its own (a shared part
plus a per-view correction, which starts at zero), read at the true view in training, at each pooled view in
the hypothesis pool, and summed over the views' probabilities for the in-plane accuracy
(``inplane_given_views``, ``marginal_inplane_logits``).

Boxes are xyxy pixels of the network input, one (n_i, 4) tensor per image or a flat (N, 4) tensor with its
(N,) image indices. The labels are the SSD heads' (ray-relative view and in-plane, ``ssd6d.data.dataset``):
cutting a crop out of the image does not change how the object looks.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torchvision.ops import roi_align

SOURCES = ("crop", "roi")
REFINE_FRAMES = ("box", "square")
REFINE_FEATURES = ("shared", "fine", "fine_aux")
NUM_MAPS = 3        # the backbone's maps used: its three finest (stride 8, 16, 32 for the timm backbones)
ROI_SIZE = 6        # RoIAlign samples per side
FINE_MAPS = 2       # the backbone's maps the box correction's own branch samples (refine_features="fine"): stride 8, 16
FINE_SIZE = 12      # ... at this many RoIAlign samples per side
CROP_MARGIN = 1.15  # a crop's side over the box's longer side: the whole outline, with some context
TRAINING_JITTER = 0.1  # training boxes' corners move by up to this share of the box: a detector's boxes
DELTA_UNIT = TRAINING_JITTER  # box deltas in units of the training jitter: targets of order 1 for smooth L1


class BoxPose(NamedTuple):
    """The box pose head's outputs for N boxes: view (N, V) and in-plane (N, R) logits ((N, V, R) with
    ``inplane_per_view``: those of each view), and with ``refine_box`` the corner deltas (N, 4) towards the
    object's box (else None); with ``refine_features="fine_aux"`` the view trunk's own deltas (N, 4), a
    training task only (else None)."""

    view_logits: Tensor
    inplane_logits: Tensor
    box_deltas: Tensor | None = None
    aux_box_deltas: Tensor | None = None


def inplane_given_views(inplane_logits: Tensor, views: Tensor) -> Tensor:
    """In-plane logits (N, R) or per view (N, V, R) -> those at ``views`` (N,) or (N, k) -> (N, R) or (N, k, R)."""
    if inplane_logits.dim() == 2:
        return inplane_logits if views.dim() == 1 else inplane_logits[:, None].expand(-1, views.shape[1], -1)
    rows = torch.arange(len(views), device=views.device)
    return inplane_logits[rows, views] if views.dim() == 1 else inplane_logits[rows[:, None], views]


def marginal_inplane_logits(view_logits: Tensor, inplane_logits: Tensor) -> Tensor:
    """(N, R) log-probabilities of the in-plane bins over all views, ``log sum_v p(v) p(r | v)``, of per-view
    in-plane logits (N, V, R); (N, R) logits are returned as they are."""
    if inplane_logits.dim() == 2:
        return inplane_logits
    return torch.logsumexp(view_logits.log_softmax(-1)[..., None] + inplane_logits.log_softmax(-1), dim=1)


def box_sizes(boxes: Tensor) -> Tensor:
    """(N, 4) xyxy -> (N, 4) the width, height, width, height of each box (the units of its corners' deltas)."""
    return (boxes[:, 2:] - boxes[:, :2]).repeat(1, 2)


def box_deltas(boxes: Tensor, targets: Tensor) -> Tensor:
    """The corner deltas (N, 4) that move ``boxes`` onto ``targets`` (both (N, 4) xyxy)."""
    return (targets - boxes) / (box_sizes(boxes) * DELTA_UNIT)


def apply_box_deltas(boxes: Tensor, deltas: Tensor) -> Tensor:
    """``boxes`` (N, 4) xyxy moved by ``deltas`` (N, 4): the inverse of ``box_deltas``."""
    return boxes + deltas * box_sizes(boxes) * DELTA_UNIT


def square_boxes(boxes: Tensor, margin: float = CROP_MARGIN) -> Tensor:
    """(N, 4) xyxy -> squares about the same centres with sides ``margin`` x the longer side."""
    centre = (boxes[:, :2] + boxes[:, 2:]) / 2
    half = (boxes[:, 2:] - boxes[:, :2]).amax(dim=1, keepdim=True) * (margin / 2)
    return torch.cat([centre - half, centre + half], dim=1)


def boxes_in_crops(boxes: Tensor, margin: float = CROP_MARGIN) -> Tensor:
    """(N, 4) xyxy -> each box's corners in its crop (``square_boxes``), in [0, 1] of the crop's side."""
    squares = square_boxes(boxes, margin)
    side = squares[:, 2:3] - squares[:, 0:1]
    return (boxes - squares[:, :2].repeat(1, 2)) / side


def box_mask(boxes: Tensor, size: int) -> Tensor:
    """(N, 4) xyxy in [0, 1] -> (N, 1, size, size): the share of each cell of a size x size grid on the unit
    square that lies inside the box (its edges to a fraction of a cell)."""
    edges = torch.arange(size + 1, device=boxes.device, dtype=boxes.dtype) / size
    lo, hi = edges[:-1], edges[1:]

    def covered(a: Tensor, b: Tensor) -> Tensor:  # (N,) intervals -> (N, size) each cell's covered share
        return ((torch.minimum(b[:, None], hi) - torch.maximum(a[:, None], lo)).clamp(min=0) * size).clamp(max=1)

    return (covered(boxes[:, 1], boxes[:, 3])[:, :, None] * covered(boxes[:, 0], boxes[:, 2])[:, None, :])[:, None]


def rois(image_idx: Tensor, boxes: Tensor) -> Tensor:
    """(N, 5) RoIAlign boxes: image index, then xyxy."""
    return torch.cat([image_idx.to(boxes)[:, None], boxes], dim=1)


def flat_boxes(boxes: Sequence[Tensor]) -> tuple[Tensor, Tensor]:
    """Per-image boxes [(n_i, 4)] -> (image_idx (N,), boxes (N, 4)), images in order."""
    image_idx = torch.cat([torch.full((len(b),), i, dtype=torch.long, device=b.device) for i, b in enumerate(boxes)])
    return image_idx, torch.cat(list(boxes)).float()


def conv_bn_relu(in_channels: int, out_channels: int, stride: int = 1) -> list[nn.Module]:
    """A 3x3 convolution (no bias), BatchNorm and ReLU: the head's layers, to unpack into an ``nn.Sequential``."""
    return [nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False), nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True)]


class BoxPoseHead(nn.Module):
    """View and in-plane logits (and with ``refine_box`` corner deltas) of boxes:
    ``forward(images, maps, image_idx, boxes, labels, backbone)`` -> ``BoxPose``.

    Args:
        in_channels: channels of the backbone's ``NUM_MAPS`` finest maps.
        num_classes, num_views, num_inplanes: the label counts (foreground classes).
        source: ``"crop"`` or ``"roi"`` (module docstring).
        crop_size: the crops' side in pixels (``source="crop"``).
        per_class: views and in-plane angles per class, chosen by each box's label (else shared by all classes).
        refine_box: also regress each box's corners towards the object's box (shared by all classes).
        inplane_per_view: in-plane logits of each view (module docstring).
        width: the convolutions' channels.
        refine_frame: the box the corner deltas are measured from, ``"box"`` or ``"square"`` (module docstring).
        refine_features: what the corner deltas are regressed from, ``"shared"``, ``"fine"`` or
            ``"fine_aux"`` (module docstring).
    """

    def __init__(self, in_channels: Sequence[int], num_classes: int, num_views: int, num_inplanes: int,
                 source: str = "crop", crop_size: int = 96, per_class: bool = False, refine_box: bool = False,
                 inplane_per_view: bool = False, width: int = 128, refine_frame: str = "box",
                 refine_features: str = "shared"):
        super().__init__()
        if source not in SOURCES:
            raise ValueError(f"box_pose source must be one of {SOURCES}, got {source!r}")
        if refine_frame not in REFINE_FRAMES or (refine_frame == "square" and source != "crop"):
            raise ValueError(f"refine_frame must be one of {REFINE_FRAMES} ('square' with source 'crop'), "
                             f"got {refine_frame!r} with source {source!r}")
        if refine_features not in REFINE_FEATURES or (refine_features != "shared" and source != "crop"):
            raise ValueError(f"refine_features must be one of {REFINE_FEATURES} ('fine*' with source 'crop'), "
                             f"got {refine_features!r} with source {source!r}")
        self.refine_frame, self.refine_features = refine_frame, refine_features
        if len(in_channels) < NUM_MAPS:
            raise ValueError(f"the box pose head needs {NUM_MAPS} backbone maps, got {len(in_channels)}")
        self.source, self.crop_size = source, int(crop_size)
        self.features = nn.Sequential(
            *conv_bn_relu(sum(in_channels[:NUM_MAPS]), width), *conv_bn_relu(width, width, stride=2),
            nn.Flatten(),
            nn.Linear(width * ((ROI_SIZE + 1) // 2) ** 2, 256), nn.ReLU(inplace=True),
        )
        self.num_views, self.num_inplanes = num_views, num_inplanes
        self.num_sets = num_classes if per_class else 1  # sets of view / in-plane outputs
        self.view = nn.Linear(256, self.num_sets * num_views)
        self.inplane = nn.Linear(256, self.num_sets * num_inplanes)
        self.inplane_per_view = None
        if inplane_per_view:  # the per-view correction of the shared in-plane logits, zero at the start
            self.inplane_per_view = nn.Linear(256, self.num_sets * num_views * num_inplanes)
            nn.init.zeros_(self.inplane_per_view.weight)
            nn.init.zeros_(self.inplane_per_view.bias)
        self.box = self.box_features = self.aux_box = None
        if refine_box and refine_features != "shared":
            self.box_features = nn.Sequential(
                *conv_bn_relu(sum(in_channels[:FINE_MAPS]) + 1, width),  # + 1: the box's mask
                *conv_bn_relu(width, width, stride=2), *conv_bn_relu(width, width, stride=2),
                nn.Flatten(),
                nn.Linear(width * ((FINE_SIZE + 3) // 4) ** 2, 256), nn.ReLU(inplace=True),
            )
            self.box = nn.Linear(256 + 4, 4)
            if refine_features == "fine_aux":
                self.aux_box = nn.Linear(256, 4)
        elif refine_box:
            self.box = nn.Linear(256, 4)

    def reference_boxes(self, boxes: Tensor) -> Tensor:
        """(N, 4) given boxes -> the boxes the head's corner deltas are measured from (``refine_frame``)."""
        return square_boxes(boxes, 1.0) if self.refine_frame == "square" else boxes

    def forward(self, images: Tensor, maps: Sequence[Tensor] | None, image_idx: Tensor, boxes: Tensor, labels: Tensor,
                backbone: Callable[[Tensor], Sequence[Tensor]]) -> BoxPose:
        """images: (B, 3, S, S) the network input; maps: its backbone maps (needed for ``"roi"``);
        image_idx (N,), boxes (N, 4) xyxy input pixels, labels (N,) their 0-based foreground classes (read
        with ``per_class`` only);
        backbone: images -> maps (for ``"crop"``)."""
        if len(boxes) == 0:
            inplane_shape = (0, self.num_inplanes) if self.inplane_per_view is None else (0, self.num_views,
                                                                                          self.num_inplanes)
            no_deltas = images.new_zeros(0, 4)
            return BoxPose(images.new_zeros(0, self.num_views), images.new_zeros(inplane_shape),
                           None if self.box is None else no_deltas, None if self.aux_box is None else no_deltas)
        size = images.shape[-1]
        if self.source == "crop":
            crops = roi_align(images, rois(image_idx, square_boxes(boxes)), self.crop_size, aligned=True)
            maps, size = backbone(crops), self.crop_size
            whole = boxes.new_tensor([0.0, 0.0, size, size]).expand(len(crops), 4)
            regions = rois(torch.arange(len(crops), device=boxes.device), whole)
        else:
            regions = rois(image_idx, boxes)
        samples = [roi_align(m, regions, ROI_SIZE, spatial_scale=m.shape[-1] / size, sampling_ratio=2, aligned=True)
                   for m in list(maps)[:NUM_MAPS]]
        h = self.features(torch.cat(samples, dim=1))
        rows = torch.arange(len(h), device=h.device)
        sets = labels if self.num_sets > 1 else torch.zeros_like(labels)
        views = self.view(h).view(len(h), self.num_sets, self.num_views)[rows, sets]
        inplanes = self.inplane(h).view(len(h), self.num_sets, self.num_inplanes)[rows, sets]
        if self.inplane_per_view is not None:
            per_view = self.inplane_per_view(h).view(len(h), self.num_sets, self.num_views, self.num_inplanes)
            inplanes = inplanes[:, None] + per_view[rows, sets]
        return BoxPose(views, inplanes, None if self.box is None else self.corner_deltas(h, maps, regions, boxes, size),
                       None if self.aux_box is None else self.aux_box(h))

    def corner_deltas(self, h: Tensor, maps: Sequence[Tensor], regions: Tensor, boxes: Tensor, size: int) -> Tensor:
        """(N, 4) corner deltas: from the view trunk's features ``h`` (N, 256), or with ``refine_features="fine*"``
        from the crops' two finest ``maps`` sampled at ``regions`` with the given ``boxes`` drawn in."""
        if self.box_features is None:
            return self.box(h)
        in_crop = boxes_in_crops(boxes)
        samples = [roi_align(m, regions, FINE_SIZE, spatial_scale=m.shape[-1] / size, sampling_ratio=2, aligned=True)
                   for m in list(maps)[:FINE_MAPS]]
        fine = self.box_features(torch.cat([*samples, box_mask(in_crop, FINE_SIZE)], dim=1))
        return self.box(torch.cat([fine, in_crop - 0.5], dim=1))


def crop_offsets(n: int, amount: float = TRAINING_JITTER / 2) -> Tensor:
    """(n, 4) fixed corner offsets in units of a box's width or height: none for the first, the others spread
    within +-``amount`` (a scrambled Sobol sequence of a fixed seed), so each box is also seen shifted and scaled
    a little, as the head was trained (test-time averaging of its outputs over those crops)."""
    if n <= 1:
        return torch.zeros(n, 4)
    points = torch.quasirandom.SobolEngine(4, scramble=True, seed=0).draw(n - 1)
    return torch.cat([torch.zeros(1, 4), (points * 2 - 1) * amount])


def jitter_boxes(boxes: Tensor, generator: torch.Generator | None = None, amount: float = 0.1) -> Tensor:
    """(N, 4) boxes with each corner moved by up to ``amount`` of the box's width or height, uniformly: the
    boxes a detector gives (IoU with the truth mostly above 0.7), so training sees them."""
    size = box_sizes(boxes)
    noise = torch.rand(boxes.shape, generator=generator).to(boxes) * 2 - 1
    return boxes + noise * amount * size
