"""Cut-outs (ssd6d.data.cutouts) and their pasting as distractors of composed scenes (ssd6d.data.compose)."""

import math

import numpy as np
import pytest
import torch
from PIL import Image

from ssd6d.assets import LMO_DEMO_ROOT
from ssd6d.data.bop import load_models
from ssd6d.data.compose import CompositionConfig, SceneComposer
from ssd6d.data.cutouts import HELD_OUT_EVERY, cutout_paths, load_cutouts, square_cutout
from ssd6d.data.dataset import PoseLabeler
from ssd6d.geometry.views import ViewConfig
from ssd6d.render.view_bank import ViewBankConfig, render_view_bank

S = 96


def _picture(height=40, width=60, box=(5, 10, 25, 50), colour=(200, 40, 20)):
    """An (H, W, 4) uint8 picture: a transparent surround of another colour, an opaque box (r0, c0, r1, c1)."""
    rgba = np.zeros((height, width, 4), np.uint8)
    rgba[..., :3] = (0, 255, 0)  # the surround's colour, which must not show
    r0, c0, r1, c1 = box
    rgba[r0:r1, c0:c1, :3] = colour
    rgba[r0:r1, c0:c1, 3] = 255
    return rgba


def test_a_cutout_is_its_opaque_part_centred_in_a_square_and_premultiplied():
    cutout = square_cutout(_picture(), 40)  # the 20 x 40 box fills the square's width, centred in its height
    assert cutout.shape == (4, 40, 40) and cutout.dtype == np.uint8
    alpha = cutout[3] / 255.0
    rows = np.nonzero(alpha.mean(1) > 0.5)[0]
    assert rows.min() in (9, 10) and rows.max() in (29, 30)  # 20 rows of 40, centred
    assert alpha[12:28, 0].min() > 0.9 and alpha[12:28, -1].min() > 0.9  # it reaches both sides
    rgb = cutout[:3] / 255.0
    assert (rgb <= alpha + 2 / 255).all()  # premultiplied: none of the surround's green
    assert rgb[1, 20].max() < 0.2
    assert abs(rgb[0, 20, 20] - 200 / 255) < 0.02


def test_an_opaque_picture_or_an_empty_one_is_no_cutout():
    opaque = _picture(box=(0, 0, 40, 60))
    assert square_cutout(opaque, 32) is None
    assert square_cutout(_picture(box=(0, 0, 0, 0)), 32) is None


def test_every_tenth_picture_is_held_out(tmp_path):
    for i in range(25):
        Image.fromarray(_picture(box=(5, 5, 30, 10 + i))).save(tmp_path / f"p{i:02d}.png")
    (tmp_path / "notes.txt").write_text("not a picture")
    train, held_out = cutout_paths(tmp_path, "train"), cutout_paths(tmp_path, "held_out")
    assert [p.name for p in held_out] == [f"p{i:02d}.png" for i in range(0, 25, HELD_OUT_EVERY)]
    assert len(train) == 22 and not set(train) & set(held_out)
    cutouts = load_cutouts(tmp_path, size=16, max_images=5, split="train")
    assert cutouts.shape == (5, 4, 16, 16) and cutouts.dtype == torch.uint8
    with pytest.raises(FileNotFoundError, match="tuxpaint-stamps-default"):
        cutout_paths(tmp_path / "missing")
    with pytest.raises(ValueError, match="split must be"):
        cutout_paths(tmp_path, "test")


@pytest.fixture(scope="module")
def bank_and_labeler():
    """The demo objects' level-0 bank (6 views, one light, 48 px crops) and labels."""
    models = load_models(LMO_DEMO_ROOT)
    bank = render_view_bank({i: m.mesh for i, m in models.items()},
                            ViewBankConfig(view_level=0, distances=(0.5,), crop_size=48, num_lights=1), progress=False)
    return bank, PoseLabeler(models, ViewConfig(0, True, -30.0, 30.0, 15.0))


def _composer(bank_and_labeler, cutouts=None, **fields):
    """A composer at 96 px over black backgrounds."""
    K = torch.tensor([[100.0, 0, 47.5], [0, 100, 47.5], [0, 0, 1]], dtype=torch.float64)
    config = CompositionConfig(image_size=S, background_color_jitter=0.0, procedural_background_p=0.0,
                               distance_range=(0.4, 0.8), inplane_min_deg=-30, inplane_max_deg=30, **fields)
    return SceneComposer(*bank_and_labeler, torch.zeros(2, 3, 32, 32, dtype=torch.uint8), K, config, cutouts=cutouts)


def _opaque_squares(n=3, size=64):
    """n cut-outs that are whole opaque squares of grey levels 0.3, 0.5, ...: what is pasted is measurable."""
    grey = torch.tensor([0.3 + 0.2 * i for i in range(n)])
    rgb = (grey[:, None, None, None] * torch.ones(n, 3, size, size) * 255).round().to(torch.uint8)
    return torch.cat([rgb, torch.full((n, 1, size, size), 255, dtype=torch.uint8)], 1)


@pytest.mark.parametrize("side", [0.25, 0.5])  # 24 px from the 32 px level, 48 px from the 64 px one
def test_pasted_cutouts_have_the_drawn_size_and_stay_premultiplied(bank_and_labeler, side):
    composer = _composer(bank_and_labeler, _opaque_squares(), distractor_size=(side, side), cutout_p=1.0, instance_gain_jitter=0.0)
    layers = composer.distractors(torch.Generator().manual_seed(0), 64)
    rgb, alpha = layers[:, :3], layers[:, 3]
    assert layers.shape == (64, 4, S, S) and alpha.min() >= 0 and alpha.max() <= 1
    assert (rgb <= alpha[:, None] + 1e-5).all()
    expected = (side * S) ** 2  # a turned square keeps its area
    area = alpha.flatten(1).sum(1)
    ys, xs = torch.meshgrid(torch.arange(S), torch.arange(S), indexing="ij")
    centre_y, centre_x = (alpha * ys).flatten(1).sum(1) / area, (alpha * xs).flatten(1).sum(1) / area
    reach = side * S * math.sqrt(2) / 2 + 1  # the half-diagonal: a square this far from the sides is whole
    inside = (centre_y > reach) & (centre_y < S - 1 - reach) & (centre_x > reach) & (centre_x < S - 1 - reach)
    assert inside.sum() >= 3
    assert torch.allclose(area[inside], torch.full_like(area[inside], expected), rtol=0.05)
    assert (area <= expected * 1.05).all()
    grey = rgb[:, 0].flatten(1).sum(1) / area  # each paste's colour is one of the cut-outs' own
    assert ((grey[inside, None] - torch.tensor([0.3, 0.5, 0.7])).abs().amin(1) < 0.02).all()
    assert (rgb[:, 0] == rgb[:, 1]).all()  # no tint without the gain jitter


def test_cutouts_replace_the_share_of_distractors_asked_for_and_draw_nothing_when_off(bank_and_labeler):
    cutouts = _opaque_squares(size=64)
    half = _composer(bank_and_labeler, cutouts, distractor_size=(0.3, 0.3), cutout_p=0.5)
    layers = half.distractors(torch.Generator().manual_seed(1), 200)
    alpha = layers[:, 3]
    # the random shapes are filled with the (black) backgrounds, the cut-outs are grey: colour tells them apart
    pasted = layers[:, :3].flatten(1).amax(1) > 0.1
    assert 0.35 < pasted.float().mean() < 0.65
    assert (alpha.flatten(1).amax(1) > 0.99).all()
    images, gt = _composer(bank_and_labeler, cutouts, cutout_p=0.0, max_distractors=3).compose(
        torch.Generator().manual_seed(2), 4)
    before, gt_before = _composer(bank_and_labeler, None, max_distractors=3).compose(torch.Generator().manual_seed(2), 4)
    assert torch.equal(images, before)  # off, the batches of before
    assert all(torch.equal(a["boxes"], b["boxes"]) for a, b in zip(gt, gt_before))


def test_cutout_settings_are_checked(bank_and_labeler):
    with pytest.raises(ValueError, match="cutout_p must be in"):
        CompositionConfig(image_size=64, cutout_p=1.5)
    with pytest.raises(ValueError, match="needs cutouts"):
        _composer(bank_and_labeler, None, cutout_p=0.5)
