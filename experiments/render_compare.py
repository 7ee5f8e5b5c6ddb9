"""Render and compare: a learned score of how well a pose hypothesis explains the image around its detection.

The outline verification (``verify``) sees only where a pose's silhouette lies; many poses share an outline
(an object from its left and from its right), and on clutter a wrong outline can line up with background edges.
Here each hypothesis is drawn (points of its surface, shaded, on black) into the same square crop of the image as its detection, and
a small network compares the two: both crops go through the first two stages of a frozen ImageNet
EfficientNet-Lite0 (stride 4 and 8, the latter upsampled to 1/4), and a trained head reads the image's map, the
render's, their product and the render's mask, and gives one logit per hypothesis. ``train_comparator.py`` trains it
on the refined pools of synthetic training scenes to rank each detection's hypotheses by their pose error (its
logits compare hypotheses of one detection); ``train_depth_corrector.py`` trains the same network to regress the
factor a pose's depth is off by. Neither beat the outline verification on held-out synthetic scenes
(``docs/lmo_cpu.md``, "Render and compare"), so neither is part of the pipeline.

Crops: the detection's box made square (``CROP_MARGIN`` x its longer side) and resampled to ``size`` pixels by
RoIAlign (aligned: output pixel i samples input coordinate x0 + (i + 0.5) * side / size - 0.5), so a hypothesis
rendered with ``crop_intrinsics`` lands on the same pixels.
Conventions: metres, ``x_cam = R @ x_model + t``, OpenCV camera, xyxy boxes, images (N, 3, S, S) in [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from torch import Tensor, nn
from torchvision.ops import roi_align

from ssd6d.model.backbone import create_timm_model
from ssd6d.model.box_pose import CROP_MARGIN, rois, square_boxes

CROP_SIZE = 64
FEATURE_CHANNELS = 24 + 40  # EfficientNet-Lite0's stride-4 and stride-8 stages


def crop_windows(boxes: Tensor, margin: float = CROP_MARGIN) -> Tensor:
    """(N, 4) xyxy detection boxes -> the square windows (N, 4) their crops are cut from."""
    return square_boxes(torch.as_tensor(boxes, dtype=torch.float64), margin)


def crop_intrinsics(K: Tensor, windows: Tensor, size: int) -> Tensor:
    """(N, 3, 3) intrinsics of the ``size`` x ``size`` crops of ``windows`` (N, 4) from an image with K (3, 3)."""
    K = torch.as_tensor(K, dtype=torch.float64).reshape(3, 3)
    windows = torch.as_tensor(windows, dtype=torch.float64)
    step = (windows[:, 2] - windows[:, 0]) / size  # input pixels per crop pixel
    out = K.expand(len(windows), 3, 3).clone()
    out[:, 0, 0], out[:, 1, 1] = K[0, 0] / step, K[1, 1] / step
    out[:, 0, 1] = K[0, 1] / step
    out[:, 0, 2] = (K[0, 2] - windows[:, 0] + 0.5) / step - 0.5
    out[:, 1, 2] = (K[1, 2] - windows[:, 1] + 0.5) / step - 0.5
    return out


def image_crops(image: Tensor, windows: Tensor, size: int = CROP_SIZE) -> Tensor:
    """(N, 3, size, size) crops of ``image`` (3, H, W) at ``windows`` (N, 4) xyxy (bilinear, zero outside)."""
    boxes = torch.as_tensor(windows, dtype=torch.float32)
    return roi_align(image[None].float(), rois(torch.zeros(len(boxes)), boxes), size, sampling_ratio=2, aligned=True)


@dataclass(frozen=True, eq=False)
class SurfacePoints:
    """Points sampled evenly over each mesh's surface, what ``splat_renders`` draws: points, normals (O, P, 3)
    float32 (model frame, metres; unit normals), colours (O, P, 3) in [0, 1] (vertex colours interpolated, or
    the visual's colour), and ``index`` {obj_id: row}."""

    points: Tensor
    normals: Tensor
    colours: Tensor
    index: dict

    @classmethod
    def sample(cls, meshes: Mapping[int, trimesh.Trimesh], count: int = 16000, seed: int = 0) -> SurfacePoints:
        points, normals, colours = [], [], []
        for mesh in meshes.values():
            xyz, faces = trimesh.sample.sample_surface(mesh, count, seed=seed)
            visual = mesh.visual.to_color() if hasattr(mesh.visual, "to_color") else mesh.visual  # textures
            vertex_colours = np.asarray(visual.vertex_colors, dtype=np.float64)[:, :3] / 255.0
            if len(vertex_colours) != len(mesh.vertices):
                vertex_colours = np.full((len(mesh.vertices), 3), 0.7)
            corners = mesh.vertices[mesh.faces[faces]]  # (P, 3, 3)
            weights = trimesh.triangles.points_to_barycentric(corners, xyz)
            colours.append((vertex_colours[mesh.faces[faces]] * weights[:, :, None]).sum(1).clip(0, 1))
            points.append(xyz)
            normals.append(mesh.face_normals[faces])
        as_tensor = lambda x: torch.as_tensor(np.stack(x), dtype=torch.float32)
        return cls(as_tensor(points), as_tensor(normals), as_tensor(colours),
                   {int(obj_id): k for k, obj_id in enumerate(meshes)})


def splat_renders(surface: SurfacePoints, obj_ids: Sequence[int], R: Tensor, t: Tensor, K_crops: Tensor,
                  size: int = CROP_SIZE, depth_tolerance: float = 0.004) -> Tensor:
    """Renders (N, 4, size, size) (RGB, then the mask) of hypotheses R (N, 3, 3), t (N, 3) of ``obj_ids``, each
    with its crop's intrinsics K_crops (N, 3, 3), drawn from ``surface``'s points in one batch: each pixel
    averages the colours of its points within ``depth_tolerance`` (m) of its nearest, shaded by a light at
    the camera (0.3 + 0.7 |cos|); pixels that no point hit but whose neighbours did take their mean (closing
    the gaps between samples)."""
    rows = torch.as_tensor([surface.index[int(i)] for i in obj_ids], dtype=torch.long)
    n = len(rows)
    R, t, K_crops = (torch.as_tensor(x, dtype=torch.float32) for x in (R, t, K_crops))
    X = surface.points[rows] @ R.transpose(1, 2) + t[:, None]  # (N, P, 3) camera frame
    normals = surface.normals[rows] @ R.transpose(1, 2)
    shade = 0.3 + 0.7 * (normals * X).sum(-1).abs() / X.norm(dim=-1).clamp(min=1e-9)
    z = X[..., 2]
    uv = (X @ K_crops.transpose(1, 2))[..., :2] / z.clamp(min=1e-6)[..., None]
    u, v = uv.round().long().unbind(-1)
    inside = (z > 0) & (u >= 0) & (u < size) & (v >= 0) & (v < size)
    pixel = torch.arange(n)[:, None] * size * size + v.clamp(0, size - 1) * size + u.clamp(0, size - 1)
    pixel, depth = pixel[inside], z[inside]
    nearest = torch.full((n * size * size,), float("inf")).scatter_reduce(0, pixel, depth, "amin")
    front = depth <= nearest[pixel] + depth_tolerance
    pixel = pixel[front]
    colour = (surface.colours[rows] * shade[..., None])[inside][front]
    total = torch.zeros(n * size * size, 4).index_add_(0, pixel, torch.cat([colour, torch.ones(len(colour), 1)], 1))
    total = total.view(n, size, size, 4).permute(0, 3, 1, 2)
    hit = (total[:, 3:] > 0).float()
    image = total[:, :3] / total[:, 3:].clamp(min=1)
    near = nn.functional.avg_pool2d(torch.cat([image * hit, hit], 1), 3, stride=1, padding=1)
    filled = (hit == 0) & (near[:, 3:] > 0.3)  # an empty pixel with hits around it
    image = torch.where(filled, near[:, :3] / near[:, 3:].clamp(min=1e-6), image)
    return torch.cat([image, hit + filled.float()], dim=1)


class PoseComparator(nn.Module):
    """Logits (N,) of hypotheses from the features of their image crops and renders (module docstring).

    ``features(crops (N, 3, S, S))`` -> (N, FEATURE_CHANNELS, S/4, S/4) from the frozen backbone (computed once
    per detection for the image, once per hypothesis for its render); ``forward(image_features, render_features,
    masks (N, 1, S, S))`` -> (N,) logits. width: the head's channels."""

    def __init__(self, width: int = 64, pretrained: bool = True):
        super().__init__()
        self.body = create_timm_model("tf_efficientnet_lite0", pretrained, features_only=True, out_indices=(1, 2))
        self.body.eval()  # frozen, BatchNorm statistics included (``train`` keeps it so)
        for p in self.body.parameters():
            p.requires_grad_(False)
        c = FEATURE_CHANNELS
        self.head = nn.Sequential(  # 1x1 first: the comparison per position, then where it holds
            nn.Conv2d(3 * c + 1, width, 1, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, padding=1, bias=False), nn.BatchNorm2d(width), nn.ReLU(inplace=True),
            nn.Conv2d(width, width, 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(width),
            nn.ReLU(inplace=True),
        )
        self.out = nn.Linear(2 * width, 1)

    def train(self, mode: bool = True) -> PoseComparator:
        super().train(mode)
        self.body.eval()
        return self

    @torch.no_grad()
    def features(self, crops: Tensor) -> Tensor:
        """(N, FEATURE_CHANNELS, S/4, S/4) of crops (N, 3, S, S) in [0, 1] (the weights' mean = std = 0.5)."""
        fine, coarse = self.body((crops - 0.5) / 0.5)
        return torch.cat([fine, nn.functional.interpolate(coarse, size=fine.shape[-2:], mode="nearest")], dim=1)

    def forward(self, image_features: Tensor, render_features: Tensor, masks: Tensor) -> Tensor:
        size = image_features.shape[-1]
        mask = nn.functional.adaptive_avg_pool2d(masks.to(image_features), size)
        x = torch.cat([image_features, render_features, image_features * render_features, mask], dim=1)
        h = self.head(x)
        return self.out(torch.cat([h.mean((2, 3)), h.amax((2, 3))], dim=1))[:, 0]



def save_head(model: PoseComparator, path) -> None:
    """The trained head only: the frozen backbone comes from its installed ImageNet weights."""
    torch.save({k: v for k, v in model.state_dict().items() if not k.startswith("body.")}, path)
