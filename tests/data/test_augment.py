"""Tests for ssd6d.data.augment.PhotometricAugment."""

import pytest
import torch
from kornia.augmentation import GeometricAugmentationBase2D, IntensityAugmentationBase2D
from kornia.augmentation.base import _AugmentationBase

from ssd6d.data.augment import PhotometricAugment

PROBABILITIES = ("brightness_p", "contrast_p", "saturation_p", "hue_p", "gamma_p", "blur_p", "motion_blur_p",
                 "noise_p", "jpeg_p")
ALL_OFF = dict.fromkeys(PROBABILITIES, 0)
ALL_ON = dict.fromkeys(PROBABILITIES, 1)
STRONG = dict(
    ALL_ON, brightness=0.4, contrast=0.5, saturation=0.8, hue=0.2, gamma=0.5, blur_sigma=(1.0, 2.0),
    motion_blur_kernel=7, noise_std=0.1, jpeg_quality=(10, 30)
)


def _colourful(batch=4, size=32, seed=0):
    """(B, 3, H, W) smooth colour gradients in [0.2, 0.8] (room to move both ways)."""
    g = torch.Generator().manual_seed(seed)
    ramp = torch.linspace(0, 1, size)
    base = torch.stack(
        [ramp[None].expand(size, size), ramp[:, None].expand(size, size), 1 - ramp[None].expand(size, size)]
    )
    return 0.2 + 0.6 * (0.5 * base + 0.5 * torch.rand(batch, 3, 1, 1, generator=g))


def test_strong_settings_change_the_image():
    images = _colourful()
    out = PhotometricAugment(**STRONG)(images)
    assert out.shape == images.shape and out.dtype == images.dtype
    assert (out - images).abs().mean() > 0.05
    assert out.min() >= 0 and out.max() <= 1


@pytest.mark.parametrize(
    "only",
    [
        {"brightness": 0.3, "brightness_p": 1},
        {"contrast": 0.4, "contrast_p": 1},
        {"saturation": 0.8, "saturation_p": 1},
        {"hue": 0.2, "hue_p": 1},
        {"gamma": 0.5, "gamma_p": 1},
        {"blur_sigma": (1.5, 2.0), "blur_p": 1},
        {"motion_blur_kernel": 7, "motion_blur_p": 1},
        {"noise_std": 0.05, "noise_p": 1},
        {"jpeg_quality": (10, 30), "jpeg_p": 1},
    ],
)
def test_each_operation_follows_its_own_arguments(only):
    images = 0.2 + 0.6 * torch.rand(
        4, 3, 32, 32, generator=torch.Generator().manual_seed(8)
    )  # textured, for blur
    torch.manual_seed(0)
    out = PhotometricAugment(**{**ALL_OFF, **only})(images)
    assert (out - images).abs().mean() > 0.01
    torch.manual_seed(0)
    assert torch.equal(PhotometricAugment(**ALL_OFF)(images), images)  # probability 0: untouched


def test_strength_semantics():
    grey = torch.full((64, 3, 16, 16), 0.5)
    torch.manual_seed(1)
    shifted = PhotometricAugment(**{**ALL_OFF, "brightness": 0.2, "brightness_p": 1})(grey) - grey
    # One additive shift per image, within [-0.2, 0.2], spread over most of that range.
    assert torch.allclose(shifted, shifted[:, :1, :1, :1].expand_as(shifted), atol=1e-6)
    assert shifted.abs().max() <= 0.2 + 1e-6 and shifted.abs().max() > 0.15
    torch.manual_seed(2)
    noise = PhotometricAugment(**{**ALL_OFF, "noise_std": 0.05, "noise_p": 1})(grey) - grey
    assert noise.std().item() == pytest.approx(0.05, rel=0.05)
    assert noise.mean().abs() < 0.002


def test_gamma_keeps_black_and_white_and_bends_the_mid_tones():
    ramp = torch.linspace(0, 1, 11).expand(64, 3, 4, 11).contiguous()
    torch.manual_seed(3)
    out = PhotometricAugment(**{**ALL_OFF, "gamma": 0.3, "gamma_p": 1})(ramp)
    assert torch.allclose(out[..., 0], torch.zeros(())) and torch.allclose(out[..., -1], torch.ones(()))
    assert (out.diff(dim=-1) > 0).all()  # monotone
    g = torch.log(out[:, 0, 0, 5]) / torch.log(torch.tensor(0.5))  # the exponent of each image, from x = 0.5
    assert torch.allclose(out, ramp ** g[:, None, None, None], atol=1e-5)
    assert g.min() >= 0.7 - 1e-4 and g.max() <= 1.3 + 1e-4 and g.max() - g.min() > 0.4


def test_jpeg_codes_only_its_share_of_the_batch():
    """JPEG (8 x 8 blocks) changes a textured image, keeps its shape, range and any size; with jpeg_p = 0.5
    about half of the images are coded and the others are left exactly as they were."""
    images = 0.2 + 0.6 * torch.rand(40, 3, 20, 28, generator=torch.Generator().manual_seed(9))
    torch.manual_seed(4)
    out = PhotometricAugment(**{**ALL_OFF, "jpeg_quality": (20, 60), "jpeg_p": 0.5})(images)
    assert out.shape == images.shape and out.min() >= 0 and out.max() <= 1
    changed = (out - images).abs().flatten(1).amax(1) > 0
    assert 10 <= changed.sum() <= 30
    assert (out[changed] - images[changed]).abs().mean() > 0.02
    assert torch.equal(out[~changed], images[~changed])
    torch.manual_seed(4)
    assert torch.equal(PhotometricAugment(**{**ALL_OFF, "jpeg_quality": (20, 60), "jpeg_p": 0.5})(images), out)


def test_no_flip_or_geometric_operation():
    augment = PhotometricAugment(**STRONG)
    ops = [m for m in augment.modules() if isinstance(m, _AugmentationBase)]
    assert len(ops) == 9
    assert all(isinstance(op, IntensityAugmentationBase2D) for op in ops)
    assert not any(isinstance(op, GeometricAugmentationBase2D) for op in ops)
    names = " ".join(type(m).__name__ for m in augment.modules()).lower()
    for geometric in ("flip", "affine", "crop", "rotat", "perspective", "resize", "elastic", "translate"):
        assert geometric not in names


def test_image_geometry_is_kept():
    """A left-bright image with a marker in the top-left corner keeps both after every op."""
    images = torch.full((8, 3, 32, 32), 0.25)
    images[..., :16] = 0.7
    images[..., 2:6, 2:6] = 1.0
    torch.manual_seed(3)
    out = PhotometricAugment(**ALL_ON)(images)  # default strengths, every op applied
    grey = out.mean(dim=1)  # (B, H, W)
    assert (grey[..., :16].mean(dim=(1, 2)) > grey[..., 16:].mean(dim=(1, 2)) + 0.1).all()
    marker = grey[:, 2:6, 2:6].mean(dim=(1, 2))
    assert (marker > grey[:, 2:6, 26:30].mean(dim=(1, 2))).all()
    assert (marker > grey[:, 26:30, 2:6].mean(dim=(1, 2))).all()


def test_same_seed_same_output():
    images = _colourful(seed=4)
    augment = PhotometricAugment()
    torch.manual_seed(5)
    first = augment(images)
    torch.manual_seed(5)
    second = augment(images)
    torch.manual_seed(6)
    other = augment(images)
    assert torch.equal(first, second)
    assert not torch.equal(first, other)


def test_batch_in_unit_range():
    images = torch.rand(3, 3, 20, 28, generator=torch.Generator().manual_seed(7))
    out = PhotometricAugment(**STRONG)(images)
    assert out.shape == (3, 3, 20, 28) and out.dtype == torch.float32
    assert out.min() >= 0 and out.max() <= 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_runs_on_the_tensor_device():
    out = PhotometricAugment(**STRONG)(_colourful().cuda())
    assert out.is_cuda and out.min() >= 0 and out.max() <= 1


def test_bad_input():
    augment = PhotometricAugment()
    with pytest.raises(ValueError, match=r"expected a \(B, 3, H, W\) float batch, got \(3, 8, 8\)"):
        augment(torch.rand(3, 8, 8))
    with pytest.raises(ValueError, match="float batch"):
        augment(torch.zeros(1, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(ValueError, match="hue must be in"):
        PhotometricAugment(hue=0.7)
    with pytest.raises(ValueError, match="blur_kernel must be an odd size"):
        PhotometricAugment(blur_kernel=4)
    with pytest.raises(ValueError, match="motion_blur_kernel must be an odd size"):
        PhotometricAugment(motion_blur_kernel=2)
    with pytest.raises(ValueError, match="gamma must be in"):
        PhotometricAugment(gamma=1.0)
    with pytest.raises(ValueError, match="jpeg_quality must be"):
        PhotometricAugment(jpeg_quality=(0, 50))
    with pytest.raises(ValueError, match="p must be in"):
        PhotometricAugment(jpeg_p=1.5)


@pytest.mark.parametrize("chosen_only", [True, False])
@pytest.mark.parametrize("op", ["brightness_p", "hue_p", "gamma_p", "blur_p", "noise_p"])
def test_each_op_changes_its_share_of_the_batch_only(op, chosen_only):
    """Run on the chosen images only (training) or as Kornia draws (the held-out scenes), an op of
    probability 0.5 changes about half of the images and leaves the others exactly as they were."""
    images = 0.2 + 0.6 * torch.rand(60, 3, 16, 16, generator=torch.Generator().manual_seed(3))
    torch.manual_seed(1)
    out = PhotometricAugment(**{**ALL_OFF, op: 0.5}, chosen_only=chosen_only)(images)
    changed = (out - images).abs().flatten(1).amax(1) > 0
    assert 18 <= changed.sum() <= 42
    assert torch.equal(out[~changed], images[~changed])


def test_both_ways_of_drawing_give_the_same_strengths():
    """The chosen-only ops draw from Kornia's distributions: the mean change per image of the default
    augmentation agrees with Kornia's own draws within a few standard errors (and is not zero)."""
    images = 0.2 + 0.6 * torch.rand(8, 3, 16, 16, generator=torch.Generator().manual_seed(5))
    changes = []
    for chosen_only in (True, False):
        augment = PhotometricAugment(jpeg_p=0, chosen_only=chosen_only)
        torch.manual_seed(2)
        per_image = [(augment(images) - images).abs().mean((1, 2, 3)) for _ in range(100)]
        changes.append(torch.stack(per_image).flatten())
    (new, kornia), error = changes, (changes[0].var() / 800 + changes[1].var() / 800).sqrt()
    assert new.mean() > 0.05 and kornia.mean() > 0.05
    assert abs(new.mean() - kornia.mean()) < 4 * error
