"""Detection on overlapping tiles: small objects seen at the size the network was trained on.

A network trained on crops of a camera (``data.K``: its focal lengths, its principal point shifted; see
``ssd6d.training.data_source``) sees objects larger than when the whole image is shrunk to its input.
At test time the image is cut into an n x n grid of tiles with 50 % overlap, each ``2 / (n + 1)`` of the
image's width and height, and each tile is detected as an image of its own: cropping keeps the camera, so
a tile's K is the image's with the principal point moved by the tile's corner, and its poses are already
in the camera frame. The merge drops detections touching a tile edge inside the image (cut objects; an
object under half a tile lies whole inside a neighbouring tile), then runs per-object NMS over all tiles.
The box pose head and the pose pools run only for the detections that can survive the merge (``premerge``):
an object lies in at most ``TILES_PER_POINT`` tiles, so the ``max_per_class`` best objects of a class bring
at most that many times as many detections. The cut is by score alone. The merge's own rules on the SSD heads'
boxes, before the box pose head corrects them, lost recall (held-out occluded scenes, ``refine=none``:
0.785 -> 0.746 with the edge rule, NMS and twice the caps, 0.641 with NMS alone); by score it stays 0.785
with 47 of 60 detections a frame posed there, and ~64 of ~175 on LM-O's real frames.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor
from torchvision.ops import batched_nms

from ssd6d.infer.decode import BoxDetections, top_per_group
from ssd6d.infer.detections import Detections, concatenate, select

TILES_PER_POINT = 4  # tiles overlapping by half: a point of the image lies in at most 4


def tile_windows(width: int, height: int, n: int) -> Tensor:
    """(n * n, 4) long ``x0, y0, x1, y1`` pixel windows, all of one size, of an n x n grid of tiles
    ``2 / (n + 1)`` of the image's sides with 50 % overlap (row major; n = 1: the whole image)."""
    if n < 1:
        raise ValueError(f"need at least one tile per side, got {n}")
    size_x, size_y = round(2 * width / (n + 1)), round(2 * height / (n + 1))
    starts_x = [round(i * (width - size_x) / max(n - 1, 1)) for i in range(n)]
    starts_y = [round(j * (height - size_y) / max(n - 1, 1)) for j in range(n)]
    return torch.tensor([[x, y, x + size_x, y + size_y] for y in starts_y for x in starts_x])


def tile_intrinsics(K: Tensor, windows: Tensor) -> Tensor:
    """(B, T, 3, 3): each image's K (B, 3, 3) with its principal point moved to each window's corner."""
    shift = torch.zeros(len(windows), 3, 3, dtype=K.dtype, device=K.device)
    shift[:, 0, 2], shift[:, 1, 2] = windows[:, 0].to(K), windows[:, 1].to(K)
    return K[:, None] - shift[None]


def premerge(kept: BoxDetections, tiles_per_image: int, max_per_class: int | None) -> Tensor:
    """The indices (ascending, so sorted by tile then score) of a batch's decoded detections (``BoxDetections``,
    each image of the batch one tile, ``tiles_per_image`` tiles per image in turn) among the
    ``TILES_PER_POINT * max_per_class`` best-scored of their object in their image (None: all)."""
    if max_per_class is None:
        return torch.arange(len(kept.scores), device=kept.scores.device)
    classes = int(kept.labels.max()) + 1 if len(kept.labels) else 1
    groups = kept.image_idx // tiles_per_image * classes + kept.labels
    return top_per_group(groups, kept.scores, TILES_PER_POINT * max_per_class)


def merge_tiles(tiles: list[Detections], windows: Tensor, image_size: tuple[int, int], nms_iou: float,
                top_k: int, max_per_class: int | None = None, edge_margin: float = 2.0) -> Detections:
    """One image's detections from its tiles' (boxes in tile pixels, in ``windows`` order): boxes moved to
    image pixels, detections within ``edge_margin`` pixels of an inner tile edge dropped, per-object NMS at
    ``nms_iou`` over all tiles, the ``max_per_class`` best of each object (None: all), the ``top_k`` best of
    those, sorted by decreasing score."""
    width, height = image_size
    moved = []
    for dets, (x0, y0, x1, y1) in zip(tiles, windows.tolist()):
        box = dets.boxes
        inner_edge = torch.zeros(len(box), dtype=torch.bool, device=box.device)
        if x0 > 0:
            inner_edge |= box[:, 0] <= edge_margin
        if y0 > 0:
            inner_edge |= box[:, 1] <= edge_margin
        if x1 < width:
            inner_edge |= box[:, 2] >= x1 - x0 - edge_margin
        if y1 < height:
            inner_edge |= box[:, 3] >= y1 - y0 - edge_margin
        kept = select(dets, ~inner_edge)
        moved.append(replace(kept, boxes=kept.boxes + box.new_tensor([x0, y0, x0, y0])))
    merged = concatenate(moved)
    keep = batched_nms(merged.boxes, merged.scores, merged.obj_ids, nms_iou)  # sorted by score
    if max_per_class is not None:
        keep = keep[top_per_group(merged.obj_ids[keep], merged.scores[keep], max_per_class)]
    return select(merged, keep[:top_k])
