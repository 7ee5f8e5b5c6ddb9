"""Pictures of detections: boxes with object ids and scores, and each detection's best pose drawn as the
rendered model's outline and its 3D axes (x red, y green, z blue, half the object's diameter long).

Conventions: images (H, W, 3) RGB float in [0, 1] or uint8; metres; ``x_cam = R @ x_model + t``;
OpenCV camera; boxes ``xyxy`` pixels.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np
import skimage.util
import torch

from ssd6d.data.bop import ObjectModel
from ssd6d.geometry.camera import project_points, transform_points
from ssd6d.infer.detections import Detections
from ssd6d.render.overlay import PALETTE, overlay_masks
from ssd6d.render.renderer import Renderer

AXIS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))  # RGB for model x, y, z


def axis_pixels(detections: Detections, K: np.ndarray, models: Mapping[int, ObjectModel]) -> np.ndarray:
    """(N, 4, 2) int pixels of each best pose's origin and x, y, z axis ends (half a diameter long)."""
    lengths = torch.tensor([0.5 * models[i].diameter for i in detections.obj_ids.tolist()], dtype=torch.float64)
    ends = torch.cat([torch.zeros(1, 3), torch.eye(3)]).double() * lengths[:, None, None]  # (N, 4, 3)
    points = transform_points(detections.best_R.double(), detections.best_t.double(), ends)
    return project_points(points, torch.from_numpy(K)).round().int().numpy()


def draw_detections(
    image: np.ndarray,
    detections: Detections,
    K: np.ndarray,
    models: Mapping[int, ObjectModel],
    renderer: Renderer | None = None,
) -> np.ndarray:
    """The image (H, W, 3) uint8 RGB with every detection drawn; "no detections" written when empty.

    ``renderer`` (holding the models' meshes, at the image size) draws the outlines of the best poses;
    without one only boxes and axes are drawn.
    """
    canvas = skimage.util.img_as_float32(np.asarray(image))
    if canvas.ndim != 3 or canvas.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3), got {canvas.shape}")
    height, width = canvas.shape[:2]
    K = np.asarray(K, dtype=np.float64)
    R, t = detections.best_R.double().numpy(), detections.best_t.double().numpy()
    obj_ids = detections.obj_ids.tolist()
    colours = PALETTE[np.arange(len(detections)) % len(PALETTE)]
    if renderer is not None and len(detections):
        masks = renderer.render(obj_ids, R, t, K, rgb=False).masks_full
        canvas = overlay_masks(canvas, masks, colours, alpha=0.15)
    out = np.ascontiguousarray((canvas * 255 + 0.5).clip(0, 255).astype(np.uint8))
    if not len(detections):
        cv2.putText(
            out, "no detections", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 0), 2, cv2.LINE_AA
        )
        return out
    line = max(1, round(min(width, height) / 240))
    axes = axis_pixels(detections, K, models)
    for i, (obj_id, score) in enumerate(zip(obj_ids, detections.scores.tolist())):
        colour = tuple(int(c * 255) for c in colours[i])
        x1, y1, x2, y2 = (round(v) for v in detections.boxes[i].tolist())
        cv2.rectangle(out, (x1, y1), (x2, y2), colour, line)
        cv2.putText(
            out,
            f"obj {obj_id} {score:.2f}",
            (x1, max(12, y1 - 4)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4 * line,
            colour,
            line,
            cv2.LINE_AA,
        )
        for k, axis_colour in enumerate(AXIS_COLOURS):
            cv2.line(out, tuple(axes[i, 0].tolist()), tuple(axes[i, k + 1].tolist()), axis_colour, line, cv2.LINE_AA)
    return out
