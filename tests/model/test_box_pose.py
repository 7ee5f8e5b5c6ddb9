"""The box pose head: crops and RoIs of the right boxes, per-box logits in image order, its loss terms, and a
detector whose pool takes its views from it."""

import math

import pytest
import torch
import torch.nn.functional as F
import trimesh

from ssd6d.data.bop import object_model_from_mesh
from ssd6d.data.targets import assign_targets_batch
from ssd6d.geometry.views import inplane_angles, view_sphere
from ssd6d.infer import DecoderConfig, HypothesisDetector
from ssd6d.loss import SSD6DLoss
from ssd6d.model.backbone import build_backbone
from ssd6d.model.box_pose import (
    BoxPose,
    apply_box_deltas,
    box_deltas,
    box_mask,
    boxes_in_crops,
    jitter_boxes,
    square_boxes,
)
from ssd6d.model.ssd6d import SSD6D, build_ssd6d

S = 96


def small_model(source: str, per_class: bool = False, refine_box: bool = False) -> SSD6D:
    torch.manual_seed(0)
    return SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_pose=source,
                 box_pose_crop=64, box_pose_per_class=per_class, box_refine=refine_box).eval()


def two_instances() -> list[dict]:
    """Ground truth of two images, one instance each (classes 1 and 2)."""
    return [{"boxes": torch.tensor([[10.0, 10.0, 60.0, 60.0]]), "labels": torch.tensor([1]),
             "views": torch.tensor([3]), "inplanes": torch.tensor([2])},
            {"boxes": torch.tensor([[20.0, 30.0, 80.0, 90.0]]), "labels": torch.tensor([2]),
             "views": torch.tensor([7]), "inplanes": torch.tensor([0])}]


def test_square_boxes_keep_the_centre_and_take_the_longer_side():
    squares = square_boxes(torch.tensor([[10.0, 20.0, 50.0, 30.0]]), margin=1.5)
    assert torch.allclose(squares, torch.tensor([[0.0, -5.0, 60.0, 55.0]]))  # centre (30, 25), side 1.5 x 40


def test_jittered_corners_stay_within_their_share_of_the_box():
    boxes = torch.tensor([[10.0, 20.0, 50.0, 30.0]]).repeat(500, 1)
    moved = jitter_boxes(boxes, torch.Generator().manual_seed(0), amount=0.1)
    limit = torch.tensor([4.0, 1.0, 4.0, 1.0])
    assert ((moved - boxes).abs() <= limit + 1e-6).all() and ((moved - boxes).abs() > 0.9 * limit).any()


@pytest.mark.parametrize(("source", "per_class"), [("crop", False), ("roi", False), ("crop", True)])
def test_boxes_get_their_own_logits_in_image_order(source, per_class):
    model = small_model(source, per_class)
    images = torch.stack([torch.zeros(3, S, S), torch.rand(3, S, S)])
    boxes = [torch.tensor([[5.0, 5.0, 40.0, 50.0], [50.0, 40.0, 90.0, 80.0]]), torch.tensor([[10.0, 30.0, 60.0, 70.0]])]
    classes = [torch.tensor([0, 1]), torch.tensor([1])]
    with torch.no_grad():
        outputs = model(images, boxes, classes)
        assert outputs["box_view_logits"].shape == (3, 25) and outputs["box_inplane_logits"].shape == (3, 5)
        alone = model.box_pose_logits(images, outputs, torch.tensor([1]), boxes[1], torch.tensor([1])).view_logits
        other = model.box_pose_logits(images, outputs, torch.tensor([0]), boxes[1], torch.tensor([1]))[0]
        as_class_0 = model.box_pose_logits(images, outputs, torch.tensor([1]), boxes[1], torch.tensor([0]))[0]
        empty = model.box_pose_logits(images, outputs, torch.zeros(0, dtype=torch.long), torch.zeros(0, 4),
                                      torch.zeros(0, dtype=torch.long))
    assert torch.allclose(alone, outputs["box_view_logits"][2:], atol=1e-5)
    assert (other - alone).abs().max() > 1e-4  # the same box on the other image sees other pixels
    if per_class:  # each class has views of its own, chosen by the box's label
        assert (as_class_0 - alone).abs().max() > 1e-4
        assert model.box_pose.view.out_features == 2 * 25
    else:
        assert torch.equal(as_class_0, alone) and model.box_pose.view.out_features == 25
    assert empty[0].shape == (0, 25) and empty[1].shape == (0, 5)


def test_a_crop_sees_the_object_wherever_it_lies():
    """Crops are cut from the image: the same object moved by whole pixels gives the same logits."""
    model = small_model("crop")
    patch = torch.rand(3, 30, 24)
    images = torch.zeros(2, 3, S, S)
    images[0, :, 10:40, 12:36] = patch
    images[1, :, 50:80, 60:84] = patch
    boxes = torch.tensor([[12.0, 10.0, 36.0, 40.0], [60.0, 50.0, 84.0, 80.0]])
    with torch.no_grad():
        views = model.box_pose_logits(images, model(images), torch.tensor([0, 1]), boxes, torch.tensor([1, 1])).view_logits
    assert torch.allclose(views[0], views[1], atol=1e-4)


def test_the_finest_maps_alone_skip_the_extra_layers():
    backbone = build_backbone("mobilenetv3_small_100", default_image_size=S).eval()
    calls = []
    backbone.extras[0].register_forward_hook(lambda *_: calls.append(1))
    x = torch.rand(1, 3, S, S)
    with torch.no_grad():
        three, six = backbone(x, 3), backbone(x)
    assert len(calls) == 1 and len(three) == 3 and len(six) == 6
    assert all(torch.equal(a, b) for a, b in zip(three, six))


def test_loss_adds_the_box_terms_with_the_view_weights():
    model = small_model("crop").train()
    images = torch.rand(2, 3, S, S)
    gt = two_instances()
    targets = assign_targets_batch(model.priors(S), gt)
    outputs = model(images, [g["boxes"] for g in gt], [g["labels"] - 1 for g in gt])
    box_targets = (torch.tensor([3, 7]), torch.tensor([2, 0]))
    loss_fn = SSD6DLoss(beta=2.0, gamma=3.0)
    outputs = {k: v.detach() if torch.is_tensor(v) else v for k, v in outputs.items()}
    with_box = loss_fn(outputs, targets, box_targets)
    without = loss_fn({k: v for k, v in outputs.items() if k not in ("box_view_logits", "box_inplane_logits")}, targets)
    view = F.cross_entropy(outputs["box_view_logits"], box_targets[0])
    inplane = F.cross_entropy(outputs["box_inplane_logits"], box_targets[1])
    assert math.isclose(float(with_box["loss_box_view"]), float(view), rel_tol=1e-6)
    assert math.isclose(float(with_box["total"]), float(without["total"] + 2.0 * view + 3.0 * inplane), rel_tol=1e-5)
    with pytest.raises(ValueError, match="box_targets"):
        loss_fn(outputs, targets)


def test_detector_pool_takes_its_views_from_the_box_head(tmp_path):
    views, inplanes = view_sphere(1), inplane_angles(-30, 30, 15)
    mesh = object_model_from_mesh(3, trimesh.creation.box(extents=(0.1, 0.06, 0.04)))
    other = object_model_from_mesh(7, trimesh.creation.box(extents=(0.08, 0.05, 0.03)))
    model = small_model("roi")
    chosen_view, chosen_inplane = 11, 4

    def one_hot_pose(images, outputs, image_idx, boxes, labels):  # a box head sure of one (view, in-plane)
        v = F.one_hot(torch.full((len(boxes),), chosen_view), 25).float() * 50
        r = F.one_hot(torch.full((len(boxes),), chosen_inplane), 5).float() * 50
        return BoxPose(v, r)

    model.box_pose_logits = one_hot_pose
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    detector = HypothesisDetector(model, [3, 7], {3: mesh, 7: other}, views, inplanes,
                        DecoderConfig(score_threshold=0.0, top_k=4, top_views=3, top_inplanes=1, off_axis=False,
                                      cache_dir=str(tmp_path)), K_default=K, image_size=S)
    dets = detector.detect(torch.rand(1, 3, 480, 640))[0]
    table = detector.decoder.rotations  # (V, R, 3, 3)
    best = dets.pool_scores.argmax(dim=1)
    top_R = dets.pool_R[torch.arange(len(dets)), best]
    assert len(dets) == 4 and torch.allclose(top_R, table[chosen_view, chosen_inplane].expand_as(top_R), atol=1e-5)


def test_build_ssd6d_stores_the_head_and_rejects_an_unknown_source():
    model = build_ssd6d("mobilenetv3_small_100", 2, 25, 5, S, box_pose="crop", box_pose_crop=64)
    assert model.box_pose is not None and model.box_pose.crop_size == 64
    assert build_ssd6d("mobilenetv3_small_100", 2, 25, 5, S).box_pose is None
    with pytest.raises(ValueError, match="crop"):
        build_ssd6d("mobilenetv3_small_100", 2, 25, 5, S, box_pose="zoom")


@pytest.mark.parametrize("per_view", [False, True])
def test_the_head_round_trips_through_a_checkpoint(tmp_path, per_view):
    from ssd6d.model.checkpoint import load_checkpoint, save_checkpoint

    config = {"backbone": "mobilenetv3_small_100", "num_classes": 2, "num_views": 25, "num_inplanes": 5,
              "image_size": S, "box_pose": "crop", "box_pose_crop": 64, "box_inplane_per_view": per_view,
              "box_refine": True, "box_refine_frame": "square" if per_view else "box",
              "box_refine_features": "fine" if per_view else "shared"}
    meta = {"obj_ids": [1, 2], "view_level": 1, "hemisphere": True, "inplane_min_deg": -30.0, "inplane_max_deg": 30.0,
            "inplane_step_deg": 15.0, "image_size": S, "K": [[80.0, 0, 48], [0, 80.0, 48], [0, 0, 1]], "width": S,
            "height": S, "dataset_root": "/toy"}
    torch.manual_seed(0)
    model = build_ssd6d(**config).eval()
    if per_view:  # a trained per-view correction, not its zero start
        torch.nn.init.normal_(model.box_pose.inplane_per_view.weight, std=0.5)
    loaded, _ = load_checkpoint(save_checkpoint(tmp_path / "box.pt", model, config, meta))
    images, boxes, classes = torch.rand(1, 3, S, S), [torch.tensor([[10.0, 20.0, 50.0, 70.0]])], [torch.tensor([1])]
    with torch.no_grad():
        saved, restored = model(images, boxes, classes), loaded(images, boxes, classes)
    assert torch.allclose(restored["box_view_logits"], saved["box_view_logits"])
    assert torch.allclose(restored["box_inplane_logits"], saved["box_inplane_logits"], atol=1e-6)
    assert saved["box_inplane_logits"].shape == ((1, 25, 5) if per_view else (1, 5))
    assert loaded.box_pose.source == "crop" and loaded.box_pose.crop_size == 64
    assert loaded.box_pose.refine_frame == config["box_refine_frame"]
    assert loaded.box_pose.refine_features == config["box_refine_features"]
    assert torch.allclose(restored["box_deltas"], saved["box_deltas"], atol=1e-6)


def test_box_deltas_are_in_units_of_the_jitter_and_undone_by_applying_them():
    boxes = torch.tensor([[10.0, 20.0, 50.0, 30.0]])  # 40 x 10
    moved = torch.tensor([[14.0, 19.0, 50.0, 32.0]])  # x1 by 0.1 of the width, y1 by -0.1, y2 by 0.2 of the height
    deltas = box_deltas(boxes, moved)
    assert torch.allclose(deltas, torch.tensor([[1.0, -1.0, 0.0, 2.0]]))
    assert torch.allclose(apply_box_deltas(boxes, deltas), moved)


def test_a_refining_head_gives_deltas_and_the_loss_weighs_them_with_alpha():
    model = small_model("crop", refine_box=True).train()
    assert small_model("crop").box_pose.box is None
    images = torch.rand(2, 3, S, S)
    gt = two_instances()
    targets = assign_targets_batch(model.priors(S), gt)
    from ssd6d.training.batches import instance_pose_targets

    boxes, classes, box_targets = instance_pose_targets(gt, "cpu", jitter=0.1)
    truth = torch.cat([g["boxes"] for g in gt])
    assert not torch.allclose(torch.cat(boxes), truth)  # jittered ...
    assert torch.allclose(apply_box_deltas(torch.cat(boxes), box_targets[2]), truth, atol=1e-4)  # ... and led back
    outputs = {k: v.detach() if torch.is_tensor(v) else v for k, v in model(images, boxes, classes).items()}
    assert outputs["box_deltas"].shape == (2, 4)
    loss_fn = SSD6DLoss(alpha=1.5)
    with_fit = loss_fn(outputs, targets, box_targets)
    without = loss_fn({k: v for k, v in outputs.items() if k != "box_deltas"}, targets, box_targets[:2])
    fit = F.smooth_l1_loss(outputs["box_deltas"], box_targets[2], reduction="sum") / 2
    assert math.isclose(float(with_fit["loss_box_fit"]), float(fit), rel_tol=1e-6)
    assert math.isclose(float(with_fit["total"]), float(without["total"] + 1.5 * fit), rel_tol=1e-5)
    with pytest.raises(ValueError, match="box deltas"):
        loss_fn(outputs, targets, box_targets[:2])
    with pytest.raises(ValueError, match="box pose head"):
        build_ssd6d("mobilenetv3_small_100", 2, 25, 5, S, box_refine=True)


def test_the_detector_takes_the_translation_from_the_refined_box(tmp_path):
    """A head that shrinks every box by 0.1 of its size per side: the detections' boxes are the shrunk ones, and
    their depth grows by the inverse of the shrink, as the box -> translation step says; with two rounds the box
    shrinks twice, and the views stay those of the first round's crop; a correction to no box keeps the box."""
    views, inplanes = view_sphere(1), inplane_angles(-30, 30, 15)
    models = {3: object_model_from_mesh(3, trimesh.creation.box(extents=(0.1, 0.06, 0.04))),
              7: object_model_from_mesh(7, trimesh.creation.box(extents=(0.08, 0.05, 0.03)))}
    model = small_model("roi")
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    image = torch.rand(1, 3, 480, 640)

    def detections(deltas, rounds=1):
        calls = []

        def pose(images, outputs, image_idx, boxes, labels):  # sure of (view 11, in-plane 2), then of view 5
            v = F.one_hot(torch.full((len(boxes),), 5 if calls else 11), 25).float() * 50
            r = F.one_hot(torch.full((len(boxes),), 2), 5).float() * 50
            calls.append(len(boxes))
            return BoxPose(v, r, None if deltas is None else deltas.expand(len(boxes), 4))

        model.box_pose_logits = pose
        config = DecoderConfig(score_threshold=0.0, top_k=4, top_views=1, top_inplanes=1, off_axis=False,
                               box_fit_iterations=0, cache_dir=str(tmp_path), box_rounds=rounds)
        found = HypothesisDetector(model, [3, 7], models, views, inplanes, config, K_default=K,
                                   image_size=S).detect(image)[0]
        return found, len(calls)

    shrink = torch.tensor([1.0, 1.0, -1.0, -1.0])
    (plain, _), (refined, _), (twice, calls) = detections(None), detections(shrink), detections(shrink, rounds=2)
    size = (plain.boxes[:, 2:] - plain.boxes[:, :2]).repeat(1, 2)
    inside = (plain.boxes > 0).all(1) & (plain.boxes[:, 2] < 640) & (plain.boxes[:, 3] < 480)  # not clipped
    assert inside.any()
    expected = plain.boxes + shrink * 0.1 * size
    assert torch.allclose(refined.boxes[inside], expected[inside], atol=1e-3)
    depth_ratio = refined.pool_t[inside, 0, 2] / plain.pool_t[inside, 0, 2]
    assert torch.allclose(depth_ratio, torch.full_like(depth_ratio, 1 / 0.8), rtol=1e-3)
    assert calls == 2 * (len(twice.boxes) > 0)  # one pass per round (the tile's detections in one batch)
    expected_twice = expected + shrink * 0.1 * (expected[:, 2:] - expected[:, :2]).repeat(1, 2)
    assert torch.allclose(twice.boxes[inside], expected_twice[inside], atol=1e-3)
    assert torch.allclose(twice.pool_R, plain.pool_R)  # the first round's view 11, not the second's view 5
    inverted, _ = detections(shrink * 10)  # each corner past the opposite one: no box; the box stays
    assert torch.allclose(inverted.boxes, plain.boxes)


def test_box_outputs_averaged_over_moved_crops():
    """``averaged_box_pose``: every crop of a box (the box itself first, then moved within the offsets) in one
    batch; the view log-probabilities are the crops' mean and the corrected box the mean of the crops' boxes."""
    from ssd6d.infer.decode import BoxDetections
    from ssd6d.infer.detector import averaged_box_pose
    from ssd6d.model.box_pose import crop_offsets

    offsets = crop_offsets(5)
    assert offsets.shape == (5, 4) and (offsets[0] == 0).all() and (offsets[1:] != 0).all()
    assert offsets.abs().max() <= 0.05 and torch.equal(offsets, crop_offsets(5))  # small, and fixed
    assert crop_offsets(1).shape == (1, 4) and (crop_offsets(1) == 0).all()
    boxes = torch.tensor([[10.0, 20.0, 50.0, 40.0], [60.0, 10.0, 90.0, 70.0]])
    kept = BoxDetections(torch.tensor([0, 1]), torch.tensor([3, 4]), torch.tensor([0, 1]), torch.ones(2), boxes)
    target = torch.tensor([[12.0, 18.0, 52.0, 44.0], [58.0, 12.0, 92.0, 66.0]])
    seen = []

    def pose(batch):  # each crop corrected to the target plus a crop-dependent error; views differ by crop
        seen.append(batch)
        n = len(batch.boxes) // 2
        error = torch.arange(n, dtype=torch.float).repeat_interleave(2)[:, None] - (n - 1) / 2  # zero mean
        views = torch.randn(len(batch.boxes), 7, generator=torch.Generator().manual_seed(0))
        return BoxPose(views, torch.zeros(len(batch.boxes), 3), box_deltas(batch.boxes, target.repeat(n, 1) + error))

    views, inplanes, corrected = averaged_box_pose(pose, kept, offsets)
    (batch,) = seen
    assert torch.equal(batch.boxes[:2], boxes) and torch.equal(batch.image_idx, torch.tensor([0, 1]).repeat(5))
    sizes = (boxes[:, 2:] - boxes[:, :2]).repeat(1, 2)
    assert torch.allclose(batch.boxes[2:4], boxes + offsets[1] * sizes)
    assert torch.allclose(corrected, target, atol=1e-4)
    crops = torch.randn(10, 7, generator=torch.Generator().manual_seed(0)).log_softmax(-1).view(5, 2, 7)
    assert torch.allclose(views, crops.mean(0), atol=1e-6)
    assert torch.allclose(inplanes, torch.full((2, 3), -math.log(3)))  # equal logits: uniform in every crop


def test_a_square_frame_head_learns_and_answers_its_box_from_the_crop_square():
    """With ``box_refine_frame="square"`` the training targets lead the crop's square (not the box, whose
    shorter side the crop does not show) to the truth, and ``box_pose_logits`` turns the head's deltas back into
    deltas from the given boxes."""
    from ssd6d.training.batches import instance_pose_targets

    torch.manual_seed(0)
    model = SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_pose="crop",
                  box_pose_crop=64, box_refine=True, box_refine_frame="square").eval()
    gt = two_instances()
    boxes, _, box_targets = instance_pose_targets(gt, "cpu", 0.1, model.box_pose.reference_boxes)
    truth = torch.cat([g["boxes"] for g in gt])
    squares = square_boxes(torch.cat(boxes), 1.0)
    assert torch.allclose(model.box_pose.reference_boxes(torch.cat(boxes)), squares)
    assert torch.allclose(apply_box_deltas(squares, box_targets[2]), truth, atol=1e-4)
    constant = torch.tensor([1.0, -2.0, 0.5, 3.0])
    with torch.no_grad():
        model.box_pose.box.weight.zero_()
        model.box_pose.box.bias.copy_(constant)
        images = torch.rand(2, 3, S, S)
        given = torch.tensor([[10.0, 20.0, 60.0, 40.0]])
        pose = model.box_pose_logits(images, model(images), torch.tensor([0]), given, torch.tensor([1]))
    assert torch.allclose(apply_box_deltas(given, pose.box_deltas),
                          apply_box_deltas(square_boxes(given, 1.0), constant[None]), atol=1e-4)
    assert not torch.allclose(pose.box_deltas, constant[None])  # measured from the box, not the square
    with pytest.raises(ValueError, match="refine_frame"):
        SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_pose="roi",
              box_refine=True, box_refine_frame="square")


def test_box_mask_gives_each_cell_its_share_inside_the_box():
    mask = box_mask(torch.tensor([[0.125, 0.0, 0.5, 0.375]]), 4)[0, 0]  # x 0.5..2 cells, y 0..1.5 cells
    expected = torch.tensor([[0.5, 1.0, 0.0, 0.0], [0.5, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    expected[1] *= 0.5  # the second row is half inside
    assert torch.allclose(mask, expected)
    assert torch.allclose(box_mask(torch.tensor([[0.1, 0.2, 0.7, 0.9]]), 12).sum() / 144, torch.tensor(0.6 * 0.7))


def test_boxes_in_crops_place_each_box_in_its_square():
    in_crop = boxes_in_crops(torch.tensor([[10.0, 20.0, 50.0, 30.0]]), margin=2.0)  # square side 80 about (30, 25)
    assert torch.allclose(in_crop, torch.tensor([[0.25, 0.4375, 0.75, 0.5625]]))


def fine_model(features: str) -> SSD6D:
    torch.manual_seed(0)
    return SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_pose="crop",
                 box_pose_crop=64, box_refine=True, box_refine_features=features).eval()


def test_a_fine_branch_sees_the_given_box_that_the_crop_does_not_show():
    """Two boxes of the same centre and longer side give the same crop; only the fine branch, which draws the
    box in, can correct their shorter sides differently. It must still learn, and 'fine' needs crops."""
    images = torch.rand(1, 3, S, S)
    boxes = torch.tensor([[20.0, 30.0, 70.0, 50.0], [20.0, 20.0, 70.0, 60.0]])  # 50 x 20 and 50 x 40
    idx, labels = torch.zeros(2, dtype=torch.long), torch.zeros(2, dtype=torch.long)
    for features, differ in (("shared", False), ("fine", True)):
        model = fine_model(features)
        with torch.no_grad():
            pose = model.box_pose_logits(images, model(images), idx, boxes, labels)
        assert torch.allclose(pose.view_logits[0], pose.view_logits[1], atol=1e-5)  # the same crop
        assert torch.allclose(pose.box_deltas[0], pose.box_deltas[1], atol=1e-5) != differ
    model = fine_model("fine")
    model.box_pose.train()
    targets = torch.tensor([[1.0, -1.0, 0.5, 2.0], [-1.0, 0.5, 1.0, -2.0]])
    optimizer = torch.optim.Adam(model.box_pose.parameters(), lr=1e-3)
    losses = []
    for _ in range(40):
        pose = model.box_pose_logits(images, model(images), idx, boxes, labels)
        loss = F.smooth_l1_loss(pose.box_deltas, targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    assert losses[-1] < 0.2 * losses[0]
    with pytest.raises(ValueError, match="refine_features"):
        SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_pose="roi",
              box_refine=True, box_refine_features="fine")


def test_an_auxiliary_box_task_trains_the_view_trunk_without_touching_the_correction():
    """'fine' keeps the box loss out of the view trunk; 'fine_aux' sends it there through the trunk's own deltas,
    weighted by alpha, while the deltas that correct the box are still the fine branch's."""
    images = torch.rand(2, 3, S, S)
    gt = two_instances()
    from ssd6d.training.batches import instance_pose_targets

    boxes, classes, box_targets = instance_pose_targets(gt, "cpu", jitter=0.1)
    loss_fn = SSD6DLoss(alpha=1.5)
    trunk_grads = {}
    for features in ("fine", "fine_aux"):
        model = fine_model(features).train()
        outputs = model(images, boxes, classes)
        assert ("box_aux_deltas" in outputs) == (features == "fine_aux")
        losses = loss_fn(outputs, assign_targets_batch(model.priors(S), gt), box_targets)
        fits = [k for k in losses if k.startswith("loss_box_fit")]
        grad = torch.autograd.grad(sum(losses[k] for k in fits), model.box_pose.features[0].weight, allow_unused=True)
        trunk_grads[features] = grad[0]
        if features == "fine_aux":
            aux = F.smooth_l1_loss(outputs["box_aux_deltas"], box_targets[2], reduction="sum") / 2
            assert math.isclose(float(losses["loss_box_fit_aux"].detach()), float(aux.detach()), rel_tol=1e-6)
            assert not torch.allclose(outputs["box_aux_deltas"], outputs["box_deltas"])
            model.box_pose.aux_box = None  # the correction does not depend on the auxiliary output
            assert torch.allclose(model(images, boxes, classes)["box_deltas"], outputs["box_deltas"], atol=1e-6)
    assert trunk_grads["fine"] is None or float(trunk_grads["fine"].abs().sum()) == 0
    assert float(trunk_grads["fine_aux"].abs().sum()) > 0


def per_view_model() -> SSD6D:
    """A head with in-plane logits of each view whose per-view part is not zero (it starts at zero)."""
    model = SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_pose="crop",
                  box_pose_crop=64, box_pose_per_class=True, box_inplane_per_view=True).eval()
    torch.manual_seed(1)
    torch.nn.init.normal_(model.box_pose.inplane_per_view.weight, std=0.5)
    return model


def test_per_view_inplane_logits_start_as_the_shared_ones_and_differ_by_view_and_class():
    model = per_view_model()
    images, boxes, classes = torch.rand(2, 3, S, S), [torch.tensor([[10.0, 20.0, 50.0, 70.0]]),
                                                      torch.tensor([[30.0, 10.0, 90.0, 60.0]])], [torch.tensor([1]),
                                                                                                  torch.tensor([0])]
    with torch.no_grad():
        logits = model(images, boxes, classes)["box_inplane_logits"]
        torch.nn.init.zeros_(model.box_pose.inplane_per_view.weight)
        shared = model(images, boxes, classes)["box_inplane_logits"]
    assert logits.shape == (2, 25, 5)
    assert (logits[:, 0] - logits[:, 1]).abs().max() > 1e-3  # each view its own in-plane answer
    assert torch.allclose(shared, shared[:, :1].expand_as(shared))  # zero correction: one answer for all views
    with torch.no_grad():
        empty = model.box_pose_logits(images, {}, torch.zeros(0, dtype=torch.long), torch.zeros(0, 4),
                                      torch.zeros(0, dtype=torch.long))
    assert empty.inplane_logits.shape == (0, 25, 5)
    with pytest.raises(ValueError, match="box pose head"):
        SSD6D(build_backbone("mobilenetv3_small_100", default_image_size=S), 2, 25, 5, box_inplane_per_view=True)


def test_per_view_inplane_logits_are_read_at_the_true_view_in_the_loss_and_summed_for_the_accuracy():
    from ssd6d.model.box_pose import inplane_given_views, marginal_inplane_logits

    g = torch.Generator().manual_seed(0)
    view_logits, inplane_logits = torch.randn(3, 4, generator=g), torch.randn(3, 4, 5, generator=g)
    views = torch.tensor([2, 0, 3])
    assert torch.equal(inplane_given_views(inplane_logits, views), inplane_logits[torch.arange(3), views])
    flat = torch.randn(3, 5, generator=g)
    assert torch.equal(inplane_given_views(flat, views), flat)
    assert torch.equal(inplane_given_views(flat, views[:, None].repeat(1, 2)), flat[:, None].expand(3, 2, 5))
    marginal = marginal_inplane_logits(view_logits, inplane_logits).exp()
    expected = (view_logits.softmax(1)[:, :, None] * inplane_logits.softmax(2)).sum(1)
    assert torch.allclose(marginal, expected, atol=1e-6) and torch.allclose(marginal.sum(1), torch.ones(3))
    assert torch.equal(marginal_inplane_logits(view_logits, flat), flat)

    model = per_view_model().train()
    images, gt = torch.rand(2, 3, S, S), two_instances()
    outputs = model(images, [t["boxes"] for t in gt], [t["labels"] - 1 for t in gt])
    outputs = {k: v.detach() if torch.is_tensor(v) else v for k, v in outputs.items()}
    box_targets = (torch.tensor([3, 7]), torch.tensor([2, 0]))
    parts = SSD6DLoss()(outputs, assign_targets_batch(model.priors(S), gt), box_targets)
    at_true = F.cross_entropy(outputs["box_inplane_logits"][torch.arange(2), box_targets[0]], box_targets[1])
    at_other = F.cross_entropy(outputs["box_inplane_logits"][:, 0], box_targets[1])
    assert math.isclose(float(parts["loss_box_inplane"]), float(at_true), rel_tol=1e-6)
    assert abs(float(at_true) - float(at_other)) > 1e-4


def test_the_pool_takes_each_views_own_best_inplane_angles():
    from ssd6d.infer import ReferenceTable, hypothesis_pool

    views, inplanes = view_sphere(1), inplane_angles(-30, 30, 15)
    box = torch.tensor([[-0.05, -0.03, -0.02], [0.05, 0.03, 0.02]])
    points = torch.stack(torch.meshgrid(*box.T, indexing="ij"), -1).reshape(-1, 3)
    table = ReferenceTable.build(points, views, inplanes, cache_dir=None)
    view_logits = torch.full((1, 25), -20.0)
    view_logits[0, [4, 9]] = torch.tensor([3.0, 2.0])
    inplane_logits = torch.zeros(1, 25, 5)
    inplane_logits[0, 4, 1], inplane_logits[0, 9, 3] = 6.0, 6.0  # view 4 is sure of bin 1, view 9 of bin 3
    pool = hypothesis_pool(torch.tensor([[200.0, 150, 300, 260]]), torch.tensor([[[500.0, 0, 320], [0, 500, 240],
                                                                                  [0, 0, 1]]]),
                           torch.tensor([0]), view_logits, inplane_logits, table.rotations, table.diag[None],
                           table.centre_offset[None], torch.ones(1, 25, dtype=torch.bool), top_views=2,
                           top_inplanes=1)
    assert pool.view_idx.tolist() == [[4, 9]] and pool.inplane_idx.tolist() == [[1, 3]]
    pv, pr = view_logits.softmax(1)[0], inplane_logits.softmax(2)[0]
    assert torch.allclose(pool.scores[0], torch.stack([pv[4] * pr[4, 1], pv[9] * pr[9, 3]]))


def test_ssd_heads_without_views_give_classes_and_boxes_and_are_trained_on_them_only(tmp_path):
    """ssd_pose=False: the SSD heads' last convolutions predict C + 1 + 4 values per default box, the outputs
    have no SSD view or in-plane logits, the loss is the full one less the SSD view terms, and the detector's
    pool still takes its views from the box head."""
    torch.manual_seed(0)
    backbone = build_backbone("mobilenetv3_small_100", default_image_size=S)
    model = SSD6D(backbone, 2, 25, 5, box_pose="crop", box_pose_crop=64, ssd_pose=False).train()
    full = SSD6D(backbone, 2, 25, 5, box_pose="crop", box_pose_crop=64).train()
    assert [c.out_channels for c in model.heads.convs] == [c.out_channels // (3 + 25 + 5 + 4) * (3 + 4)
                                                          for c in full.heads.convs]
    gt = two_instances()
    images, targets = torch.rand(2, 3, S, S), assign_targets_batch(model.priors(S), gt)
    outputs = model(images, [g["boxes"] for g in gt], [g["labels"] - 1 for g in gt])
    assert "view_logits" not in outputs and "inplane_logits" not in outputs
    num_boxes = model.num_default_boxes(S)
    assert outputs["cls_logits"].shape[-1] == 3 and outputs["box_offsets"].shape == (2, num_boxes, 4)
    box_targets = (torch.tensor([3, 7]), torch.tensor([2, 0]))
    loss_fn = SSD6DLoss()
    losses = loss_fn(outputs, targets, box_targets)
    assert "loss_view" not in losses and "loss_inplane" not in losses
    expected = (losses["loss_cls_pos"] + losses["loss_cls_neg"] + 1.5 * losses["loss_fit"]
                + 2.5 * losses["loss_box_view"] + 1.5 * losses["loss_box_inplane"])
    assert math.isclose(float(losses["total"].detach()), float(expected.detach()), rel_tol=1e-6)
    with_views = {**outputs, "view_logits": torch.zeros(2, num_boxes, 25),
                  "inplane_logits": torch.zeros(2, num_boxes, 5)}
    uniform = loss_fn(with_views, targets, box_targets)  # uniform SSD views: log 25 and log 5 per positive
    added = float((uniform["total"] - losses["total"]).detach())
    assert math.isclose(added, 2.5 * math.log(25) + 1.5 * math.log(5), rel_tol=1e-5)
    losses["total"].backward()
    assert all(p.grad is not None for p in model.heads.parameters())
    with pytest.raises(ValueError, match="box pose head"):
        SSD6D(backbone, 2, 25, 5, ssd_pose=False)

    views, inplanes = view_sphere(1), inplane_angles(-30, 30, 15)
    meshes = {3: object_model_from_mesh(3, trimesh.creation.box(extents=(0.1, 0.06, 0.04))),
              7: object_model_from_mesh(7, trimesh.creation.box(extents=(0.08, 0.05, 0.03)))}
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    config = DecoderConfig(score_threshold=0.0, top_k=4, top_views=3, top_inplanes=1, off_axis=False,
                           cache_dir=str(tmp_path))
    detector = HypothesisDetector(model.eval(), [3, 7], meshes, views, inplanes, config, K_default=K,
                                  image_size=S)
    dets = detector.detect(torch.rand(1, 3, 480, 640))[0]
    assert len(dets) == 4 and dets.pool_R.shape[1] == 3
    with pytest.raises(ValueError, match="view_logits"):  # the SSD heads' views are needed without a box head
        detector.decoder.decode({k: v for k, v in outputs.items() if k in ("cls_logits", "box_offsets")},
                                K, (640, 480))


def test_ssd_heads_without_views_round_trip_through_a_checkpoint(tmp_path):
    from ssd6d.model.checkpoint import complete_model_config, load_checkpoint, save_checkpoint

    config = {"backbone": "mobilenetv3_small_100", "num_classes": 2, "num_views": 25, "num_inplanes": 5,
              "image_size": S, "box_pose": "crop", "box_pose_crop": 64, "ssd_pose": False}
    meta = {"obj_ids": [1, 2], "view_level": 1, "hemisphere": True, "inplane_min_deg": -30.0,
            "inplane_max_deg": 30.0, "inplane_step_deg": 15.0, "image_size": S,
            "K": [[80.0, 0, 48], [0, 80.0, 48], [0, 0, 1]], "width": S, "height": S, "dataset_root": "/toy"}
    torch.manual_seed(0)
    model = build_ssd6d(**config).eval()
    loaded, _ = load_checkpoint(save_checkpoint(tmp_path / "heads.pt", model, config, meta))
    images = torch.rand(1, 3, S, S)
    with torch.no_grad():
        saved, restored = model(images), loaded(images)
    assert "view_logits" not in restored
    assert torch.allclose(restored["cls_logits"], saved["cls_logits"], atol=1e-6)
    assert complete_model_config({k: v for k, v in config.items() if k != "ssd_pose"})["ssd_pose"] is True
