import math

import pytest
import torch
import torchvision

from ssd6d.geometry.boxes import boxes_of_masks, decode_boxes, encode_boxes


def _random_boxes(n: int, generator: torch.Generator, dtype=torch.float32) -> torch.Tensor:
    xy = torch.rand(n, 2, generator=generator, dtype=dtype) * 200
    wh = torch.rand(n, 2, generator=generator, dtype=dtype) * 100 + 1
    return torch.cat([xy, xy + wh], dim=1)


def test_hand_computed_offsets():
    default = torch.tensor([[10.0, 20.0, 30.0, 60.0]])  # centre (20, 40), size (20, 40)
    gt = torch.tensor([[12.0, 24.0, 36.0, 72.0]])  # centre (24, 48), size (24, 48)
    expected = torch.tensor([[4 / (0.1 * 20), 8 / (0.1 * 40), math.log(1.2) / 0.2, math.log(1.2) / 0.2]])
    torch.testing.assert_close(encode_boxes(gt, default), expected)
    # other variances scale the two halves independently
    torch.testing.assert_close(
        encode_boxes(gt, default, (1.0, 1.0)), expected * torch.tensor([0.1, 0.1, 0.2, 0.2])
    )


def test_identical_boxes_encode_to_zero():
    boxes = _random_boxes(7, torch.Generator().manual_seed(1))
    torch.testing.assert_close(encode_boxes(boxes, boxes), torch.zeros(7, 4))


def test_round_trip_both_ways():
    g = torch.Generator().manual_seed(0)
    gt, default = _random_boxes(50, g, torch.float64), _random_boxes(50, g, torch.float64)
    torch.testing.assert_close(decode_boxes(encode_boxes(gt, default), default), gt)
    offsets = torch.randn(3, 50, 4, generator=g, dtype=torch.float64)  # batched offsets broadcast
    decoded = decode_boxes(offsets, default)
    assert decoded.shape == (3, 50, 4)
    torch.testing.assert_close(encode_boxes(decoded[1], default), offsets[1])


def test_gradcheck_float64():
    g = torch.Generator().manual_seed(2)
    gt = _random_boxes(4, g, torch.float64).requires_grad_()
    default = _random_boxes(4, g, torch.float64).requires_grad_()
    offsets = torch.randn(4, 4, generator=g, dtype=torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(encode_boxes, (gt, default))
    assert torch.autograd.gradcheck(decode_boxes, (offsets, default))


def test_bad_input_raises():
    box = torch.tensor([[0.0, 0.0, 10.0, 10.0]])
    with pytest.raises(ValueError, match="x2 > x1"):
        encode_boxes(torch.tensor([[5.0, 0.0, 5.0, 10.0]]), box)
    with pytest.raises(ValueError, match="differ"):
        encode_boxes(box.repeat(2, 1), box)
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        decode_boxes(torch.zeros(1, 3), box)


def test_boxes_of_masks_by_hand_with_nan_for_an_empty_mask():
    masks = torch.zeros(2, 6, 8, dtype=torch.bool)
    masks[0, 1:4, 2:7] = True  # rows 1..3, columns 2..6
    masks[0, 5, 0] = True  # one more pixel: rows 1..5, columns 0..6
    boxes = boxes_of_masks(masks)
    assert boxes.dtype == torch.float32 and boxes.shape == (2, 4)
    assert boxes[0].tolist() == [0.0, 1.0, 7.0, 6.0]  # pixel edges: x2 = last column + 1
    assert boxes[1].isnan().all()  # the empty mask has no box
    assert boxes_of_masks(masks[0]).tolist() == [0.0, 1.0, 7.0, 6.0]  # a single (H, W) mask


def test_boxes_of_masks_match_torchvision_on_random_masks_with_leading_dims():
    generator = torch.Generator().manual_seed(0)
    masks = torch.rand(3, 4, 20, 30, generator=generator) > 0.97
    masks[1, 2] = False
    boxes = boxes_of_masks(masks)
    assert boxes.shape == (3, 4, 4)
    flat, flat_boxes = masks.flatten(0, 1), boxes.flatten(0, 1)
    filled = flat.flatten(1).any(1)
    reference = torchvision.ops.masks_to_boxes(flat[filled]) + torch.tensor([0.0, 0.0, 1.0, 1.0])
    torch.testing.assert_close(flat_boxes[filled], reference)
    assert flat_boxes[~filled].isnan().all() and (~filled).sum() == 1
