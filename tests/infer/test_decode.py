"""decode_detections against a per-image, per-class reference built on torchvision's nms; hand cases."""

import pytest
import torch
from torchvision.ops import nms

from ssd6d.geometry.boxes import decode_boxes, encode_boxes
from ssd6d.infer.decode import class_thresholds, decode_detections, rank_within_group


def random_outputs(B=3, A=200, C=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    centres = torch.rand(A, 2, generator=g) * 100
    sizes = 5 + torch.rand(A, 2, generator=g) * 30
    priors = torch.cat([centres - sizes / 2, centres + sizes / 2], dim=1)
    return torch.randn(B, A, C + 1, generator=g) * 2, torch.randn(B, A, 4, generator=g) * 0.5, priors


def reference_decode(cls_logits, offsets, priors, thresholds, iou, top_k, max_per_class=None):
    """Loop over images and classes with torchvision.ops.nms: (image, class, score, box) tuples."""
    out = []
    scores = cls_logits.softmax(-1)[..., 1:]
    for b in range(len(scores)):
        boxes = decode_boxes(offsets[b], priors)
        kept = []
        for c in range(scores.shape[-1]):
            idx = (scores[b, :, c] > thresholds[c]).nonzero().squeeze(1)
            keep = idx[nms(boxes[idx], scores[b, idx, c], iou)][:max_per_class]
            kept += [(b, c, scores[b, a, c].item(), a.item()) for a in keep]
        kept.sort(key=lambda k: -k[2])
        out += kept[:top_k]
    return out


@pytest.mark.parametrize("threshold", [0.3, [0.2, 0.5, 0.3, 0.9]])
def test_matches_per_image_per_class_reference(threshold):
    cls_logits, offsets, priors = random_outputs()
    thresholds = class_thresholds(threshold, 4)
    got = decode_detections(
        cls_logits, offsets, priors, thresholds, nms_iou=0.4, top_k=15, pre_nms_top_k=10**6
    )
    expected = reference_decode(cls_logits, offsets, priors, thresholds, 0.4, 15)
    assert len(got.scores) == len(expected) > 0
    assert [(b, c, a) for b, c, _, a in expected] == list(
        zip(got.image_idx.tolist(), got.labels.tolist(), got.prior_idx.tolist())
    )
    assert torch.allclose(
        got.boxes, decode_boxes(offsets[got.image_idx, got.prior_idx], priors[got.prior_idx])
    )


@pytest.mark.parametrize("max_per_class", [1, 3])
def test_max_per_class_matches_reference(max_per_class):
    cls_logits, offsets, priors = random_outputs()
    thresholds = class_thresholds(0.2, 4)
    got = decode_detections(cls_logits, offsets, priors, thresholds, nms_iou=0.4, top_k=10,
                            pre_nms_top_k=10**6, max_per_class=max_per_class)
    expected = reference_decode(cls_logits, offsets, priors, thresholds, 0.4, 10, max_per_class)
    assert [(b, c, a) for b, c, _, a in expected] == list(
        zip(got.image_idx.tolist(), got.labels.tolist(), got.prior_idx.tolist())
    )
    per_image_class = torch.bincount(got.image_idx * 4 + got.labels)
    assert per_image_class.max() == max_per_class  # the cap binds: the uncapped decode keeps more
    uncapped = decode_detections(cls_logits, offsets, priors, thresholds, nms_iou=0.4, top_k=10, pre_nms_top_k=10**6)
    assert torch.bincount(uncapped.image_idx * 4 + uncapped.labels).max() > max_per_class


def test_hand_case_nms_per_class_and_image():
    """Two identical boxes of class 0 -> one; the same box as class 1, or in the other image, survives."""
    priors = torch.tensor([[0.0, 0, 10, 10], [0, 0, 10, 10], [50, 50, 60, 60]])
    cls_logits = torch.full((2, 3, 3), -10.0)
    cls_logits[0, 0, 1], cls_logits[0, 1, 1], cls_logits[0, 2, 2] = 5.0, 4.0, 3.0
    cls_logits[1, 1, 1] = 6.0
    offsets = torch.zeros(2, 3, 4)
    offsets[0, 2] = encode_boxes(torch.tensor([[1.0, 1, 10, 10]]), priors[2:3])[0]  # moved onto box 0
    got = decode_detections(cls_logits, offsets, priors, class_thresholds(0.5, 2), nms_iou=0.5)
    assert got.image_idx.tolist() == [0, 0, 1]
    assert got.prior_idx.tolist() == [0, 2, 1]
    assert got.labels.tolist() == [0, 1, 0]
    assert torch.allclose(got.boxes[1], torch.tensor([1.0, 1, 10, 10]), atol=1e-4)


def test_top_k_and_empty():
    cls_logits, offsets, priors = random_outputs()
    got = decode_detections(cls_logits, offsets, priors, class_thresholds(0.0, 4), top_k=7)
    assert torch.bincount(got.image_idx).tolist() == [7, 7, 7]
    none = decode_detections(cls_logits, offsets, priors, class_thresholds(1.0, 4))
    assert none.boxes.shape == (0, 4) and none.scores.shape == (0,)


def test_rank_within_group():
    group = torch.tensor([1, 0, 1, 0, 1])
    scores = torch.tensor([0.1, 0.9, 0.8, 0.3, 0.5])
    order, rank = rank_within_group(group, scores)
    assert order.tolist() == [1, 3, 2, 4, 0]
    assert rank.tolist() == [0, 1, 0, 1, 2]


def test_threshold_validation():
    with pytest.raises(ValueError, match="one per class"):
        class_thresholds([0.5, 0.5], 3)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        class_thresholds(1.5, 3)
