"""experiments/render_compare.py (a tried design, not in the pipeline): crops and their intrinsics agree pixel for
pixel, the point renders match the renderer's silhouettes, and the comparator's frozen features stay frozen."""

import sys
from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial.transform import Rotation

from ssd6d.render.renderer import Renderer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
from render_compare import (
    PoseComparator,
    SurfacePoints,
    crop_intrinsics,
    crop_windows,
    image_crops,
    splat_renders,
)

K = torch.tensor([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def test_a_point_projected_with_the_crop_intrinsics_lands_where_the_crop_samples_its_image_position():
    # an image whose value is its own x (channel 0) and y (channel 1) coordinate: bilinear sampling is exact
    ys, xs = torch.meshgrid(torch.arange(480.0), torch.arange(640.0), indexing="ij")
    image = torch.stack([xs, ys, torch.zeros_like(xs)])
    windows = crop_windows(torch.tensor([[200.0, 150.0, 290.0, 230.0], [401.3, 90.7, 433.9, 140.2]]))
    crops = image_crops(image, windows, 32)
    K_crops = crop_intrinsics(K, windows, 32)
    rng = np.random.default_rng(0)
    for k in range(2):
        i, j = rng.integers(4, 28, size=(2, 10))  # crop pixels, column i, row j
        X = torch.linalg.solve(K_crops[k], torch.tensor(np.stack([i, j, np.ones(10)]), dtype=torch.float64))
        uv = K @ X
        uv = uv[:2] / uv[2]
        assert torch.allclose(crops[k, 0, j, i].double(), uv[0], atol=1e-3)
        assert torch.allclose(crops[k, 1, j, i].double(), uv[1], atol=1e-3)


def test_point_renders_cover_the_renderers_silhouettes():
    mesh = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    mesh.visual.vertex_colors = np.tile([200, 60, 30, 255], (len(mesh.vertices), 1))
    surface = SurfacePoints.sample({3: mesh}, count=8000)
    R = torch.as_tensor(Rotation.random(4, random_state=1).as_matrix())
    t = torch.tensor([[0.03, -0.02, 0.7]], dtype=torch.float64).expand(4, 3)
    centre = (K @ t[0])[:2] / t[0, 2]
    windows = torch.cat([centre - 50, centre + 50])[None].expand(4, 4)
    K_crops = crop_intrinsics(K, windows, 64)
    drawn = splat_renders(surface, [3] * 4, R, t, K_crops, size=64)
    with Renderer({3: mesh}, 64, 64) as renderer:
        for k in range(4):
            mask = torch.from_numpy(renderer.render([3], R[k:k + 1], t[k:k + 1], K_crops[k]).masks_visib[0])
            ours = drawn[k, 3] > 0
            iou = (mask & ours).sum() / (mask | ours).sum()
            assert iou > 0.85, (k, float(iou))
            colour = drawn[k, :3, mask & ours].mean(1)
            assert colour[0] > 2 * colour[1] > 2 * colour[2] * 0.9, colour  # red, shaded
    assert drawn[:, 3].flatten(1).amax(1).eq(1).all() and drawn[:, 3, 0, 0].eq(0).all()  # object inside, corner empty


def test_the_comparators_backbone_stays_frozen_while_its_head_trains():
    torch.manual_seed(0)
    model = PoseComparator(width=16, pretrained=False)
    crops = torch.rand(4, 3, 64, 64)
    before = model.features(crops)
    model.train()
    optimizer = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.1)
    head_before = [p.detach().clone() for p in model.head.parameters()]
    loss = model(before, model.features(torch.rand(4, 3, 64, 64)), torch.ones(4, 1, 64, 64)).sum()
    loss.backward()
    optimizer.step()
    assert torch.equal(model.features(crops), before)  # weights and BatchNorm statistics untouched
    assert any(not torch.equal(a, b) for a, b in zip(head_before, model.head.parameters()))
