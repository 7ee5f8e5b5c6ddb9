"""The per-view render bank: crops, intrinsics, cache."""

import math

import numpy as np
import pytest
import torch
import trimesh

from ssd6d.render import view_bank
from ssd6d.render.view_bank import ViewBankConfig, bank_key, crop_intrinsics, load_or_render_view_bank


@pytest.fixture(scope="module")
def meshes():
    box = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    box.visual.vertex_colors = np.tile([200, 80, 40, 255], (len(box.vertices), 1)).astype(np.uint8)
    cone = trimesh.creation.cone(0.03, 0.09, sections=32)
    cone.visual.vertex_colors = np.tile([40, 160, 220, 255], (len(cone.vertices), 1)).astype(np.uint8)
    return {3: box, 7: cone}


CONFIG = ViewBankConfig(view_level=0, distances=(0.3, 0.5), crop_size=48, num_lights=2)


@pytest.fixture(scope="module")
def bank(meshes, tmp_path_factory):
    return load_or_render_view_bank(meshes, CONFIG, tmp_path_factory.mktemp("cache"), progress=False)


def test_crop_intrinsics_fit_the_bounding_sphere():
    K = crop_intrinsics(0.05, 0.4, 64)
    assert K[0, 2] == K[1, 2] == 31.5 and K[0, 0] == K[1, 1]
    # the sphere's tangent rays project 32 - 1.5 px from the centre
    tangent = math.tan(math.asin(0.05 / 0.4))
    assert K[0, 0] * tangent == pytest.approx(32 - view_bank.CROP_MARGIN_PX)
    with pytest.raises(ValueError, match="inside the object's bounding sphere"):
        crop_intrinsics(0.05, 0.04, 64)


def test_bank_shapes_and_silhouettes_inside_the_crop(bank):
    O, V, L, D, c = 2, len(bank.views), 2, 2, 48
    assert bank.obj_ids == (3, 7)
    assert bank.rgb.shape == (O, V, L, D, 3, c, c) and bank.rgb.dtype == torch.uint8
    assert bank.alpha.shape == (O, V, D, c, c)
    assert (bank.area > 50).all()  # every view shows its object
    border = bank.alpha[..., 0, :].any() | bank.alpha[..., -1, :].any() | bank.alpha[..., :, 0].any() \
        | bank.alpha[..., :, -1].any()
    assert not border  # the bounding sphere fits: nothing touches the crop's edge
    # the crop is centred on the object's origin: the silhouette's centroid is near the crop centre
    ys, xs = torch.nonzero(bank.alpha[0, 0, 0], as_tuple=True)
    assert abs(xs.float().mean() - 23.5) < 6 and abs(ys.float().mean() - 23.5) < 6
    # the object's pixels are lit (not black) and differ between the two lightings
    lit = bank.rgb[0, 0, :, 0].float().mean(1)[:, bank.alpha[0, 0, 0]]
    assert lit.mean() > 20 and (lit[0] - lit[1]).abs().mean() > 1


def test_the_cache_is_read_back_and_keyed_by_meshes_and_settings(meshes, bank, tmp_path_factory, monkeypatch):
    cache = tmp_path_factory.mktemp("cache2")
    first = load_or_render_view_bank(meshes, CONFIG, cache, progress=False)
    monkeypatch.setattr(view_bank, "render_view_bank", lambda *a, **k: pytest.fail("rendered again"))
    again = load_or_render_view_bank(meshes, CONFIG, cache, progress=False)
    assert torch.equal(first.rgb, again.rgb) and torch.equal(first.K, again.K) and again.obj_ids == first.obj_ids
    assert len(list(cache.iterdir())) == 1
    other = ViewBankConfig(view_level=0, distances=(0.3,), crop_size=48, num_lights=2)
    assert bank_key(meshes, other) != bank_key(meshes, CONFIG)
    moved = {k: m.copy() for k, m in meshes.items()}
    moved[3].apply_translation([0.001, 0, 0])
    assert bank_key(moved, CONFIG) != bank_key(meshes, CONFIG)


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="distances"):
        ViewBankConfig(distances=())
    with pytest.raises(ValueError, match="crop_size"):
        ViewBankConfig(crop_size=4)


@pytest.mark.slow  # spawn-started render processes
def test_worker_processes_render_the_same_bank(meshes, bank):
    parallel = view_bank.render_view_bank(meshes, CONFIG, progress=False, workers=2)
    assert torch.equal(parallel.alpha, bank.alpha)
    assert (parallel.rgb.int() - bank.rgb.int()).abs().max() <= 1
