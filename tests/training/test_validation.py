"""ssd6d.training.validation: accuracies on positive boxes and detection F1 for known network outputs."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from ssd6d.loss import SSD6DLoss
from ssd6d.model.priors import default_boxes
from ssd6d.training.batches import CollateWithTargets
from ssd6d.training.validation import validate

S, C, V, R = 64, 2, 4, 3
PRIORS = default_boxes([8, 4, 2], S, [0.15, 0.3, 0.6, 0.9], [[1.0, 2.0], [1.0, 2.0], [1.0]])
# two images; boxes far apart, so no two of the same class overlap (NMS keeps one detection per object)
SAMPLES = [
    {"image": torch.rand(3, S, S), "boxes": torch.tensor([[4.0, 4, 20, 24], [36, 30, 60, 60]]),
     "labels": torch.tensor([1, 2]), "views": torch.tensor([0, 3]), "inplanes": torch.tensor([2, 1])},
    {"image": torch.rand(3, S, S), "boxes": torch.tensor([[10.0, 8, 40, 30]]),
     "labels": torch.tensor([2]), "views": torch.tensor([1]), "inplanes": torch.tensor([0])},
]


class FixedOutputs(nn.Module):
    """Returns the same network outputs whatever the input."""

    def __init__(self, outputs):
        super().__init__()
        self.outputs = outputs

    def forward(self, images):
        return self.outputs


@pytest.fixture(scope="module")
def batch():
    return CollateWithTargets(PRIORS)(SAMPLES)


def oracle_outputs(targets, view_shift=0):
    """Confident outputs equal to the targets (views off by ``view_shift``)."""
    return {
        "cls_logits": 10.0 * F.one_hot(targets.labels, C + 1).float(),
        "view_logits": 10.0 * F.one_hot((targets.views.clamp(min=0) + view_shift) % V, V).float(),
        "inplane_logits": 10.0 * F.one_hot(targets.inplanes.clamp(min=0), R).float(),
        "box_offsets": targets.box_offsets.clone(),
    }


def run(outputs, batch, num_pictures=4):
    return validate(FixedOutputs(outputs), [batch], PRIORS, SSD6DLoss(), obj_ids=[3, 7], device=torch.device("cpu"),
                    num_pictures=num_pictures)


def test_outputs_equal_to_the_targets_score_perfectly(batch):
    result = run(oracle_outputs(batch.targets), batch)
    m = result.metrics
    assert m["val/class_accuracy"] == m["val/view_accuracy"] == m["val/inplane_accuracy"] == 1.0
    assert m["val/precision"] == m["val/recall"] == m["val/f1"] == 1.0
    assert m["val/num_positive_boxes"] == batch.targets.positive.sum().item()
    assert m["val/loss_fit"] == pytest.approx(0.0, abs=1e-6)
    assert m["val/loss_total"] < 0.01
    assert result.pictures.shape == (2, 3, S, S) and result.pictures.dtype == torch.uint8
    # the detection of box [4, 4, 20, 24] is drawn in red over the ground truth: its top edge is row 4
    assert result.pictures[0][:, 4, 8:16].T.tolist() == [[255, 0, 0]] * 8


def test_wrong_views_count_against_view_accuracy_only(batch):
    m = run(oracle_outputs(batch.targets, view_shift=1), batch).metrics
    assert m["val/view_accuracy"] == 0.0
    assert m["val/class_accuracy"] == m["val/inplane_accuracy"] == m["val/f1"] == 1.0
    assert m["val/mean_accuracy"] == pytest.approx(2 / 3)


def test_swapped_classes_make_every_detection_false(batch):
    outputs = oracle_outputs(batch.targets)
    labels = batch.targets.labels
    swapped = torch.where(labels > 0, 3 - labels, 0)  # 1 <-> 2
    outputs["cls_logits"] = 10.0 * F.one_hot(swapped, C + 1).float()
    m = run(outputs, batch).metrics
    assert m["val/class_accuracy"] == 0.0
    assert m["val/precision"] == m["val/recall"] == m["val/f1"] == 0.0


def test_half_the_objects_found(batch):
    outputs = oracle_outputs(batch.targets)
    # the second image's object becomes background: 2 of 3 objects found, no false positive
    outputs["cls_logits"][1] = 10.0 * F.one_hot(torch.zeros(len(PRIORS), dtype=torch.long), C + 1).float()
    m = run(outputs, batch, num_pictures=1).metrics
    assert m["val/precision"] == 1.0
    assert m["val/recall"] == pytest.approx(2 / 3)
    assert m["val/f1"] == pytest.approx(2 * 2 / (2 + 3))


def test_recall_by_visible_fraction_counts_each_bin_on_its_own():
    """Visible fractions 0.9 and 0.6 in the first image, 0.3 in the second; the second image's object becomes
    background, so the bin under 0.5 finds none of its one and the others all of theirs."""
    samples = [dict(SAMPLES[0], visib_fract=torch.tensor([0.9, 0.6])), dict(SAMPLES[1], visib_fract=torch.tensor([0.3]))]
    batch = CollateWithTargets(PRIORS)(samples)
    outputs = oracle_outputs(batch.targets)
    outputs["cls_logits"][1] = 10.0 * F.one_hot(torch.zeros(len(PRIORS), dtype=torch.long), C + 1).float()
    m = run(outputs, batch, num_pictures=1).metrics
    assert (m["val/recall_visib_0-0.5"], m["val/recall_visib_0.5-0.8"], m["val/recall_visib_0.8-1"]) == (0.0, 1.0, 1.0)
    plain = CollateWithTargets(PRIORS)(SAMPLES)  # no visible fractions given: no such recall reported
    assert not any(key.startswith("val/recall_visib") for key in run(oracle_outputs(plain.targets), plain).metrics)


class FixedBoxHeadOutputs(FixedOutputs):
    """SSD heads of classes and boxes only (``ssd_pose=False``) and a box pose head that gives each instance
    the given (view, in-plane) logits."""

    box_pose = type("BoxHead", (), {"reference_boxes": staticmethod(lambda boxes: boxes)})()

    def __init__(self, outputs, views, inplanes):
        super().__init__(outputs)
        self.views, self.inplanes = views, inplanes

    def forward(self, images, boxes=None, classes=None):
        return {**self.outputs, "box_view_logits": 10.0 * F.one_hot(self.views, V).float(),
                "box_inplane_logits": 10.0 * F.one_hot(self.inplanes, R).float()}


def test_ssd_heads_without_views_are_scored_on_classes_and_the_box_heads_views(batch):
    outputs = {k: v for k, v in oracle_outputs(batch.targets).items() if k in ("cls_logits", "box_offsets")}
    views = torch.cat([s["views"] for s in SAMPLES])
    inplanes = torch.cat([s["inplanes"] for s in SAMPLES])
    model = FixedBoxHeadOutputs(outputs, (views + torch.tensor([0, 1, 0])) % V, inplanes)  # one view wrong
    m = validate(model, [batch], PRIORS, SSD6DLoss(), obj_ids=[3, 7], device=torch.device("cpu")).metrics
    assert "val/view_accuracy" not in m and "val/inplane_accuracy" not in m and "val/loss_view" not in m
    assert m["val/class_accuracy"] == m["val/box_inplane_accuracy"] == m["val/f1"] == 1.0
    assert m["val/box_view_accuracy"] == pytest.approx(2 / 3)
    assert m["val/mean_accuracy"] == pytest.approx((1 + 2 / 3 + 1) / 3)
