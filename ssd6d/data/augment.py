"""Photometric augmentation of training batches (Kornia), to narrow the synthetic-to-real gap.

Images: torch ``(B, 3, H, W)`` float RGB in [0, 1], on any device; the output has the same shape,
device and dtype, clamped to [0, 1].

Only photometric (pixel-value) operations: no flips, crops, rotations or any other geometric
transform. SSD-6D's labels — boxes, the viewpoint class and the in-plane rotation class — are tied
to the image geometry (a horizontal flip would turn an object into its mirror image, with no valid
viewpoint/in-plane label), so boxes and labels pass through unchanged and need no handling here.
Randomness comes from torch's global generator: the output is reproducible under
``torch.manual_seed``.
"""

from __future__ import annotations

import torch
from kornia import augmentation as K
from torch import nn


class PhotometricAugment(nn.Module):
    """Random brightness, contrast, saturation, hue, gamma, Gaussian and motion blur, Gaussian noise and
    JPEG compression.

    Each operation is applied to each image independently with its probability ``*_p``;
    strengths are:
    - ``brightness``: additive shift drawn from [-brightness, brightness];
    - ``contrast``: gain drawn from [1 - c, 1 + c] (Kornia's contrast multiplies the pixel values,
      so with the additive brightness it models exposure and sensor-gain changes);
    - ``saturation``: factor drawn from [1 - s, 1 + s];
    - ``hue``: shift drawn from [-hue, hue] in turns (0.5 = 180 degrees);
    - ``gamma``: exponent drawn from [1 - gamma, 1 + gamma] (x -> x^g: a camera's response curve, which
      brightens or darkens the mid-tones and keeps black and white);
    - ``blur_sigma``: (min, max) Gaussian sigma in pixels, with a ``blur_kernel`` x ``blur_kernel`` kernel;
    - ``motion_blur_kernel``: the length in pixels (odd) of a motion blur in a random direction;
    - ``noise_std``: standard deviation of additive Gaussian noise (in [0, 1] intensity units);
    - ``jpeg_quality``: (min, max) JPEG quality in [1, 100] (block and ringing artefacts of compressed
      photos; lower is stronger).

    ``chosen_only`` runs each op on the images it is applied to only (the same distribution as Kornia's own
    draws, at less cost); False draws as Kornia does (the held-out scenes' ``ssd6d.data.synthetic_scenes``).

    The defaults are moderate settings for sim-to-real (renders are too clean and too evenly lit).
    Order: colour ops and gamma, then blur (optics), then noise (sensor), then JPEG (the file). No
    geometric operation at all (see the module docstring).
    """

    def __init__(
        self,
        brightness: float = 0.2,
        brightness_p: float = 0.8,
        contrast: float = 0.3,
        contrast_p: float = 0.8,
        saturation: float = 0.3,
        saturation_p: float = 0.8,
        hue: float = 0.02,
        hue_p: float = 0.5,
        gamma: float = 0.3,
        gamma_p: float = 0.5,
        blur_sigma: tuple[float, float] = (0.1, 1.5),
        blur_kernel: int = 5,
        blur_p: float = 0.3,
        motion_blur_kernel: int = 5,
        motion_blur_p: float = 0.1,
        noise_std: float = 0.02,
        noise_p: float = 0.5,
        jpeg_quality: tuple[float, float] = (30.0, 95.0),
        jpeg_p: float = 0.3,
        chosen_only: bool = True,
    ):
        super().__init__()
        _check_range("brightness", brightness, 0, 1)
        _check_range("contrast", contrast, 0, 1)
        _check_range("saturation", saturation, 0, 1)
        _check_range("hue", hue, 0, 0.5)
        _check_range("noise_std", noise_std, 0, 1)
        if not 0 <= gamma < 1:
            raise ValueError(f"gamma must be in [0, 1), got {gamma}")
        if not 1 <= jpeg_quality[0] <= jpeg_quality[1] <= 100:
            raise ValueError(f"jpeg_quality must be (min, max) with 1 <= min <= max <= 100, got {jpeg_quality}")
        if not 0 < blur_sigma[0] <= blur_sigma[1]:
            raise ValueError(f"blur_sigma must be (min, max) with 0 < min <= max, got {blur_sigma}")
        if blur_kernel < 3 or blur_kernel % 2 == 0:
            raise ValueError(f"blur_kernel must be an odd size >= 3, got {blur_kernel}")
        if motion_blur_kernel < 3 or motion_blur_kernel % 2 == 0:
            raise ValueError(f"motion_blur_kernel must be an odd size >= 3, got {motion_blur_kernel}")
        ops = [
            (K.RandomBrightness, {"brightness": (1 - brightness, 1 + brightness)}, brightness_p),
            (K.RandomContrast, {"contrast": (1 - contrast, 1 + contrast)}, contrast_p),
            (K.RandomSaturation, {"saturation": (1 - saturation, 1 + saturation)}, saturation_p),
            (K.RandomHue, {"hue": (-hue, hue)}, hue_p),
            (K.RandomGamma, {"gamma": (1 - gamma, 1 + gamma)}, gamma_p),
            (K.RandomGaussianBlur, {"kernel_size": blur_kernel, "sigma": blur_sigma}, blur_p),
            (K.RandomMotionBlur,
             {"kernel_size": motion_blur_kernel, "angle": 180.0, "direction": (-1.0, 1.0)}, motion_blur_p),
            (K.RandomGaussianNoise, {"std": noise_std}, noise_p),
        ]
        # Kornia 0.9 runs each op on the whole batch, then keeps its result by the op's probability; run on
        # the images it is applied to, a training batch's augmentation costs 30 % less (benchmarks/
        # bench_train_step.py). chosen_only=False keeps Kornia's draws, which made the held-out scenes.
        if chosen_only:
            self.ops = nn.Sequential(*(OnRandomSubset(op(**kwargs, p=1.0), p) for op, kwargs, p in ops))
        else:
            self.ops = K.ImageSequential(*(op(**kwargs, p=p) for op, kwargs, p in ops))
        # a model of libjpeg (8x8 DCT quantisation, halved chroma); last, as a camera codes its noisy frame
        self.jpeg = OnRandomSubset(K.RandomJPEG(jpeg_quality=tuple(float(q) for q in jpeg_quality), p=1.0), jpeg_p)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """images: (B, 3, H, W) float in [0, 1] -> augmented (B, 3, H, W) float in [0, 1]."""
        if images.ndim != 4 or images.shape[1] != 3 or not images.is_floating_point():
            raise ValueError(f"expected a (B, 3, H, W) float batch, got {tuple(images.shape)} {images.dtype}")
        return self.jpeg(self.ops(images)).clamp(0.0, 1.0)


class OnRandomSubset(nn.Module):
    """``op`` applied to each image of a batch with probability ``p``, to those images only. Kornia 0.9 runs an
    op on the whole batch and then keeps the result by its probability; for JPEG (~30 ms per 256 px image on
    a CPU thread) running it on the chosen images only saves most of that."""

    def __init__(self, op: nn.Module, p: float):
        super().__init__()
        _check_range("p", p, 0, 1)
        self.op, self.p = op, p

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        chosen = (torch.rand(len(images), device=images.device) < self.p).nonzero()[:, 0]
        if len(chosen) == 0:
            return images
        out = images.clone()
        out[chosen] = self.op(images[chosen])
        return out


def _check_range(name: str, value: float, low: float, high: float) -> None:
    if not low <= value <= high:
        raise ValueError(f"{name} must be in [{low}, {high}], got {value}")
