"""The V x R hypothesis pool: top views x top in-plane angles of each detection, each a full 6D pose.

Conventions: metres; ``x_cam = R @ x_model + t``; OpenCV camera; boxes ``xyxy`` pixels of the image whose
intrinsics are ``K``.

Every detection's view and in-plane distributions (softmax of the logits; views its class cannot take,
e.g. the redundant half of a symmetric object's sphere, masked out first) give the top ``top_views``
views and top ``top_inplanes`` angles; each of the ``top_views * top_inplanes`` pairs becomes a rotation
from the reference table, a translation from the box through the pair's reference box
(``translation_from_box``), and a score ``p(view) * p(in-plane)``. Optionally (``box_fit_iterations``) the
translation is then refined until the mesh's projected box matches the detected one
(``fit_translation_to_box``): the table assumes the on-axis box and is biased off-axis.

Off-axis correction (``off_axis=True``, the default): a network that learned appearance classifies the
view of the object relative to the ray it is seen along, not relative to the optical axis, and its training
labels are taken that way (``ssd6d.data.dataset.PoseLabeler`` labels ``R_ray(t)^T @ R``, see
``ssd6d.geometry.rotation``). An object at ``t`` seen with the ray-relative pose ``R`` then has the pose
``R_ray @ R``, ``R_ray = ray_rotation(t)`` the smallest rotation taking the optical axis onto the ray
``t / |t|`` (the ray through the object origin, as estimated from the box; its direction does not depend
on the correction). ``off_axis=False`` only for old checkpoints trained on labels taken from ``R`` itself
(relative to the optical axis).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from ssd6d.geometry.box_translation import translation_from_box
from ssd6d.geometry.rotation import ray_rotation
from ssd6d.model.box_pose import inplane_given_views


class HypothesisPool(NamedTuple):
    """Pose hypotheses of N detections, P = top_views * top_inplanes each, by decreasing score.

    R: (N, P, 3, 3); t: (N, P, 3) metres; scores: (N, P) p(view) * p(in-plane);
    view_idx, inplane_idx: (N, P) long indices into the configuration's views and in-plane angles.
    """

    R: Tensor
    t: Tensor
    scores: Tensor
    view_idx: Tensor
    inplane_idx: Tensor


BORDER_MARGIN = 1.0  # px: a box side this close to the image's edge is where the image ends, not the object


def fit_translation_to_box(
    boxes: Tensor, K: Tensor, R: Tensor, t: Tensor, points: Tensor, iterations: int = 3,
    image_size: tuple[int, int] | None = None,
) -> Tensor:
    """Refine translations so the mesh's projected box matches the detected box.

    The reference table's translation assumes the box of the on-axis object; off-axis, perspective
    stretches the box (about 10 % at LM-O's image corners), which biases the depth. Each iteration projects
    ``points`` at (R, t), scales t along its ray by the ratio of box diagonals and shifts it so the box
    centres agree (the centre of the rescaled box predicted about the projected origin). Differentiable.
    With ``image_size`` (width, height) a box side at the image's edge (within ``BORDER_MARGIN`` of it, or beyond:
    a detector trained on boxes of masks on the canvas puts a cut object's side there) is taken as cut there: the scale comes from the axes whose two sides are both inside (none:
    the depth stays), and each axis is placed by its centre, or by its one side inside, or not at all.

    Args:
        boxes: (M, 4) xyxy pixels; K: (M, 3, 3); R: (M, 3, 3); t: (M, 3) initial translations (z > 0);
        points: (M, H, 3) the mesh's points (e.g. its convex hull, padded by repeating a point).
        image_size: (width, height) of the image the boxes are cut to (None: every side is the object's).
    Returns:
        (M, 3) translations.
    """
    focal = torch.stack([K[:, 0, 0], K[:, 1, 1]], dim=-1)
    principal = K[:, :2, 2]
    # the detected box in normalised camera coordinates (K^-1 keeps it axis-aligned)
    lo, hi = (boxes[:, :2] - principal) / focal, (boxes[:, 2:] - principal) / focal
    lo_inside, hi_inside = torch.ones_like(lo, dtype=torch.bool), torch.ones_like(hi, dtype=torch.bool)
    if image_size is not None:
        lo_inside = boxes[:, :2] > BORDER_MARGIN
        hi_inside = boxes[:, 2:] < boxes.new_tensor(image_size) - BORDER_MARGIN
    whole = lo_inside & hi_inside  # (M, 2): the axes whose extent is the object's
    target_diag = ((hi - lo).square() * whole).sum(-1).sqrt()
    rotated = points @ R.transpose(-1, -2)  # only t changes between iterations
    for _ in range(iterations):
        cam = rotated + t[:, None, :]
        uv = cam[..., :2] / cam[..., 2:]
        box_lo, box_hi = uv.amin(dim=1), uv.amax(dim=1)
        diag = ((box_hi - box_lo).square() * whole).sum(-1).sqrt()
        scale = torch.where(whole.any(-1), diag / target_diag.clamp(min=1e-12), torch.ones_like(diag))
        origin = t[:, :2] / t[:, 2:]
        # moving the object along its ray by `scale` shrinks its image about the projected origin
        moved_lo = origin + (box_lo - origin) / scale[:, None]
        moved_hi = origin + (box_hi - origin) / scale[:, None]
        shift = torch.where(whole, (lo + hi - moved_lo - moved_hi) / 2,
                            torch.where(lo_inside, lo - moved_lo, torch.where(hi_inside, hi - moved_hi, 0.0)))
        z = t[:, 2] * scale
        t = torch.cat([(origin + shift) * z[:, None], z[:, None]], dim=-1)
    return t


def hypothesis_pool(
    boxes: Tensor,
    K: Tensor,
    labels: Tensor,
    view_logits: Tensor,
    inplane_logits: Tensor,
    rotations: Tensor,
    diag: Tensor,
    centre_offset: Tensor,
    view_mask: Tensor,
    points: Tensor | None = None,
    box_fit_iterations: int = 0,
    top_views: int = 3,
    top_inplanes: int = 3,
    z_ref: float = 0.5,
    off_axis: bool = True,
    image_size: tuple[int, int] | None = None,
) -> HypothesisPool:
    """Pose hypotheses of N detections.

    Args:
        boxes: (N, 4) xyxy pixels. K: (N, 3, 3) intrinsics of each detection's image.
        labels: (N,) long 0-based classes, indexing the per-class tables.
        view_logits: (N, V); inplane_logits: (N, R), or (N, V, R) per view (``ssd6d.model.box_pose``).
        rotations: (V, R, 3, 3) of the (view, in-plane) pairs (shared by all classes).
        diag: (C, V, R) and centre_offset: (C, V, R, 2), the classes' reference tables at ``z_ref``.
        view_mask: (C, V) bool, the views each class can take (at least one per class).
        points: (C, H, 3) each class's mesh points (convex hull, padded), needed for box_fit_iterations > 0.
        box_fit_iterations: ``fit_translation_to_box`` iterations after the table's translation (0: none).
        top_views, top_inplanes: pool size per detection (capped at V and R).
        off_axis: apply the off-axis correction (module docstring): True for networks trained on
            ray-relative labels, False only for old checkpoints trained on on-axis labels.
        image_size: (width, height) of the image the boxes lie in: the box fit then reads a side at its edge as
            cut there (``fit_translation_to_box``); None: every side is the object's.
    Returns:
        HypothesisPool with P = min(top_views, V) * min(top_inplanes, R).
    """
    N, V = view_logits.shape
    R_bins = inplane_logits.shape[-1]
    if not view_mask.any(dim=1).all():
        raise ValueError("view_mask leaves a class without any view")
    masked = view_logits.masked_fill(~view_mask[labels], float("-inf"))
    view_p, view_idx = masked.softmax(dim=1).topk(min(top_views, V), dim=1)  # (N, v)
    # each pooled view's best in-plane angles (the same for every view unless the logits are per view)
    inplane_p, inplane_idx = (inplane_given_views(inplane_logits, view_idx).softmax(dim=-1)
                              .topk(min(top_inplanes, R_bins), dim=-1))  # (N, v, r)
    v, r = view_idx.shape[1], inplane_idx.shape[2]
    view_idx = view_idx[:, :, None].expand(N, v, r).reshape(N, v * r)
    inplane_idx = inplane_idx.reshape(N, v * r)
    scores = (view_p[:, :, None] * inplane_p).reshape(N, v * r)
    P = v * r

    class_idx = labels[:, None].expand(N, P)
    R = rotations.to(boxes)[view_idx, inplane_idx]  # (N, P, 3, 3)
    if N == 0:
        return HypothesisPool(R, boxes.new_zeros(0, P, 3), scores, view_idx, inplane_idx)
    flat_boxes = boxes[:, None].expand(N, P, 4).reshape(-1, 4)
    flat_K = K[:, None].expand(N, P, 3, 3).reshape(-1, 3, 3)
    t = translation_from_box(
        flat_boxes,
        flat_K,
        diag.to(boxes)[class_idx, view_idx, inplane_idx].reshape(-1),
        centre_offset.to(boxes)[class_idx, view_idx, inplane_idx].reshape(-1, 2),
        z_ref,
    ).reshape(N, P, 3)
    if off_axis:
        R = ray_rotation(t) @ R
    if box_fit_iterations > 0:
        if points is None:
            raise ValueError("box_fit_iterations > 0 needs the classes' mesh points")
        t = fit_translation_to_box(
            flat_boxes,
            flat_K,
            R.reshape(-1, 3, 3),
            t.reshape(-1, 3),
            points.to(boxes)[class_idx.reshape(-1)],
            box_fit_iterations,
            image_size,
        ).reshape(N, P, 3)
    return HypothesisPool(R, t, scores, view_idx, inplane_idx)
