"""The one resize into the network: training samples (``ssd6d.data.dataset``) and detection
(``ssd6d.infer.detector.HypothesisDetector``) take images to the network's ``S x S`` input here, so the same
image gives the same tensor on both sides.

Images are (B, 3, H, W) or (3, H, W) float RGB in [0, 1]. The resize is bilinear with antialiasing (a
downscale averages the pixels it merges instead of skipping them), non-uniform when H != W (the intrinsics
are scaled the same way by the caller), and clamped to [0, 1] (rounding may step just outside).
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor


def resize_to_network_input(images: Tensor, size: int) -> Tensor:
    """``images`` (B, 3, H, W) or (3, H, W) resized to (..., 3, size, size); returned as they are when already
    that size."""
    if images.dim() not in (3, 4) or images.shape[-3] != 3:
        raise ValueError(f"images must have shape (B, 3, H, W) or (3, H, W), got {tuple(images.shape)}")
    if tuple(images.shape[-2:]) == (size, size):
        return images
    batch = images if images.dim() == 4 else images[None]
    resized = F.interpolate(batch, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    resized = resized.clamp(0, 1)
    return resized if images.dim() == 4 else resized[0]
