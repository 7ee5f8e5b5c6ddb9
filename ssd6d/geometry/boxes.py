"""2D box regression targets: SSD's centre/size encoding of a box relative to a default box.

Boxes are ``xyxy`` pixels. A box ``g`` is encoded against a default box ``d`` (both converted to centre
``(cx, cy)`` and size ``(w, h)``) as

    t_x = (g_cx - d_cx) / (v_c * d_w)      t_w = log(g_w / d_w) / v_s
    t_y = (g_cy - d_cy) / (v_c * d_h)      t_h = log(g_h / d_h) / v_s

with variances ``(v_c, v_s) = (0.1, 0.2)`` (SSD's choice: it scales the offsets of typical matches to
about unit size, so the smooth-L1 loss weighs centre and size alike). ``decode_boxes`` is the exact
inverse. Both are differentiable. Box IoU is ``torchvision.ops.box_iou``.

``boxes_of_masks`` is the one mask -> box rule: the tight box covering whole pixels (``x2`` = last column
+ 1), NaN for an empty mask (it has no box; a caller that wants another answer, e.g. zeros or an error,
asks for it explicitly).
"""

from __future__ import annotations

import torch
from torchvision.ops import box_convert

DEFAULT_VARIANCES = (0.1, 0.2)


def _check_boxes(name: str, boxes: torch.Tensor) -> None:
    if boxes.shape[-1] != 4:
        raise ValueError(f"{name} must have shape (..., 4), got {tuple(boxes.shape)}")


def boxes_of_masks(masks: torch.Tensor) -> torch.Tensor:
    """Tight xyxy boxes (..., 4) float32 of boolean masks (..., H, W), pixel edges: a mask whose pixels span
    columns a..b and rows c..d gets (a, c, b + 1, d + 1). An empty mask gets (NaN, NaN, NaN, NaN).
    Batched (no loop over masks), so it also serves a whole training batch on the device."""
    if masks.dim() < 2:
        raise ValueError(f"masks must have shape (..., H, W), got {tuple(masks.shape)}")
    masks = masks.bool()
    H, W = masks.shape[-2:]

    def first_and_end(hit: torch.Tensor, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        first = hit.float().argmax(-1)  # argmax finds the first True
        end = n - hit.flip(-1).float().argmax(-1)  # one past the last True
        return first, end

    x1, x2 = first_and_end(masks.any(-2), W)
    y1, y2 = first_and_end(masks.any(-1), H)
    boxes = torch.stack([x1, y1, x2, y2], -1).float()
    return boxes.masked_fill(~masks.flatten(-2).any(-1)[..., None], float("nan"))


def encode_boxes(
    gt_xyxy: torch.Tensor, default_xyxy: torch.Tensor, variances: tuple[float, float] = DEFAULT_VARIANCES
) -> torch.Tensor:
    """Offsets of boxes ``gt_xyxy`` (N, 4) relative to ``default_xyxy`` (N, 4), pairwise. Returns (N, 4).

    Raises ValueError for mismatched shapes or a box of non-positive width or height (its log-size
    offset would be infinite).
    """
    _check_boxes("gt_xyxy", gt_xyxy)
    _check_boxes("default_xyxy", default_xyxy)
    if gt_xyxy.shape != default_xyxy.shape:
        raise ValueError(
            f"gt_xyxy {tuple(gt_xyxy.shape)} and default_xyxy {tuple(default_xyxy.shape)} differ"
        )
    g = box_convert(gt_xyxy, "xyxy", "cxcywh")
    d = box_convert(default_xyxy, "xyxy", "cxcywh")
    if (g[..., 2:] <= 0).any() or (d[..., 2:] <= 0).any():
        raise ValueError("encode_boxes needs boxes with x2 > x1 and y2 > y1")
    v_c, v_s = variances
    centre = (g[..., :2] - d[..., :2]) / (v_c * d[..., 2:])
    size = torch.log(g[..., 2:] / d[..., 2:]) / v_s
    return torch.cat([centre, size], dim=-1)


def decode_boxes(
    offsets: torch.Tensor, default_xyxy: torch.Tensor, variances: tuple[float, float] = DEFAULT_VARIANCES
) -> torch.Tensor:
    """Boxes (..., N, 4) xyxy from ``offsets`` (..., N, 4) relative to ``default_xyxy`` (N, 4).

    The inverse of ``encode_boxes``; leading batch dimensions of ``offsets`` broadcast over the default boxes.
    """
    _check_boxes("offsets", offsets)
    _check_boxes("default_xyxy", default_xyxy)
    if offsets.shape[-2] != default_xyxy.shape[-2]:
        raise ValueError(
            f"offsets {tuple(offsets.shape)} do not match default boxes {tuple(default_xyxy.shape)}"
        )
    d = box_convert(default_xyxy, "xyxy", "cxcywh")
    v_c, v_s = variances
    centre = d[..., :2] + offsets[..., :2] * v_c * d[..., 2:]
    size = d[..., 2:] * torch.exp(offsets[..., 2:] * v_s)
    return box_convert(torch.cat([centre, size], dim=-1), "cxcywh", "xyxy")
