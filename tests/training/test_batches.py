"""ssd6d.training.batches: targets in the collate function, per-rank shares, per-epoch reshuffling."""

import pytest
import torch

from ssd6d.data.targets import assign_targets
from ssd6d.model.priors import default_boxes
from ssd6d.training.batches import CollateWithTargets, endless_batches, training_loader
from training.toy_bop import RandomDetectionDataset

PRIORS = default_boxes([4, 2, 1], 32, [0.2, 0.5, 0.8, 0.95], [[1.0], [1.0, 2.0], [1.0]])


@pytest.fixture
def dataset():
    return RandomDetectionDataset(6, 32, num_classes=2, num_views=4, num_inplanes=3)


def test_collate_stacks_images_and_assigns_targets_per_image(dataset):
    samples = [dataset[0], dataset[1]]
    batch = CollateWithTargets(PRIORS)(samples)
    assert batch.images.shape == (2, 3, 32, 32)
    torch.testing.assert_close(batch.images[1], samples[1]["image"])
    for i, sample in enumerate(samples):
        expected = assign_targets(PRIORS, sample["boxes"], sample["labels"], sample["views"], sample["inplanes"])
        for got, want in zip(batch.targets, expected):
            assert torch.equal(got[i], want)
        assert torch.equal(batch.ground_truth[i]["boxes"], sample["boxes"])
    assert batch.targets.positive.any()


def test_ranks_get_disjoint_shares_of_the_dataset(dataset):
    shares = [list(training_loader(dataset, CollateWithTargets(PRIORS), 1, rank=r, world_size=2).sampler)
              for r in (0, 1)]
    assert len(shares[0]) == len(shares[1]) == 3
    assert sorted(shares[0] + shares[1]) == list(range(6))


def test_a_dataset_smaller_than_a_batch_per_rank_is_refused(dataset):
    with pytest.raises(ValueError, match="6 images, fewer than one batch of 4 on each of 2 ranks"):
        training_loader(dataset, CollateWithTargets(PRIORS), 4, world_size=2)


def test_epochs_reshuffle_reproducibly_so_a_resumed_run_sees_the_same_order(dataset):
    def order(first_epoch, num_batches):
        loader = training_loader(dataset, CollateWithTargets(PRIORS), 2, seed=5)
        batches = endless_batches(loader, first_epoch)
        return [s for _ in range(num_batches) for s in next(batches).images.sum(dim=(1, 2, 3)).tolist()]

    three_epochs = order(0, 9)  # 3 batches of 2 images per epoch
    assert sorted(three_epochs[:6]) == sorted(three_epochs[6:12])  # every image once per epoch...
    assert three_epochs[:6] != three_epochs[6:12]  # ...in another order
    assert order(1, 6) == three_epochs[6:]


def test_instance_pose_targets_keep_image_order_and_move_boxes_only_when_asked():
    from ssd6d.training.batches import instance_pose_targets

    none = torch.zeros(0, dtype=torch.long)
    gt = [{"boxes": torch.tensor([[0.0, 0.0, 10.0, 20.0], [5.0, 5.0, 45.0, 25.0]]), "labels": torch.tensor([2, 1]),
           "views": torch.tensor([4, 2]), "inplanes": torch.tensor([1, 0])},
          {"boxes": torch.zeros(0, 4), "labels": none, "views": none, "inplanes": none},
          {"boxes": torch.tensor([[1.0, 2.0, 3.0, 4.0]]), "labels": torch.tensor([3]), "views": torch.tensor([7]),
           "inplanes": torch.tensor([3])}]
    boxes, classes, (views, inplanes, deltas) = instance_pose_targets(gt, "cpu")
    assert [len(b) for b in boxes] == [2, 0, 1] and torch.equal(boxes[0], gt[0]["boxes"])
    assert torch.equal(deltas, torch.zeros(3, 4))  # unmoved boxes need no correction
    assert [c.tolist() for c in classes] == [[1, 0], [], [2]]  # 0-based foreground classes
    assert views.tolist() == [4, 2, 7] and inplanes.tolist() == [1, 0, 3]
    torch.manual_seed(0)
    moved, _, _ = instance_pose_targets(gt, "cpu", jitter=0.1)
    shift = (moved[0] - gt[0]["boxes"]).abs()
    limit = torch.tensor([[1.0, 2.0, 1.0, 2.0], [4.0, 2.0, 4.0, 2.0]])  # 10 % of each box's width and height
    assert (shift > 0).any() and (shift <= limit + 1e-6).all()
