"""The one resize into the network (``ssd6d.data.network_input``), against PIL's antialiased bilinear resize."""

import numpy as np
import pytest
import torch
from PIL import Image

from ssd6d.data.network_input import resize_to_network_input


def pil_resize(image: torch.Tensor, size: int) -> np.ndarray:
    """(3, size, size) of a (3, H, W) float image, channel by channel through PIL (mode F, BILINEAR)."""
    return np.stack([np.asarray(Image.fromarray(channel.numpy().astype(np.float32), mode="F")
                                .resize((size, size), Image.BILINEAR)) for channel in image])


@pytest.mark.parametrize("height, width, size", [(48, 64, 32), (24, 32, 40), (30, 90, 30)])
def test_the_resize_is_pils_antialiased_bilinear(height, width, size):
    image = torch.rand(3, height, width, generator=torch.Generator().manual_seed(height))
    resized = resize_to_network_input(image, size)
    assert resized.shape == (3, size, size)
    np.testing.assert_allclose(resized.numpy(), pil_resize(image, size), atol=1e-5)  # without antialiasing: 0.26
    batched = resize_to_network_input(torch.stack([image, image.flip(0)]), size)
    assert torch.equal(batched[0], resized) and torch.equal(batched[1], resize_to_network_input(image.flip(0), size))


def test_values_stay_in_range_and_an_image_of_the_size_is_kept():
    image = torch.zeros(3, 31, 57)
    image[:, ::2] = 1.0  # saturated stripes: the resampling kernel sums to 1 only up to rounding
    resized = resize_to_network_input(image, 20)
    assert resized.min() >= 0 and resized.max() <= 1
    square = torch.rand(3, 20, 20)
    assert resize_to_network_input(square, 20) is square
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\) or \(3, H, W\), got \(20, 20\)"):
        resize_to_network_input(square[0], 10)
