import pytest
import torch

from ssd6d.model.heads import PredictionHeads
from ssd6d.model.priors import default_boxes


def test_output_order_matches_default_boxes():
    """Prediction a reads the map cell under default box a, and box j of a location comes j-th."""
    sizes, ratios, image_size = [4, 3], [[1.0], [1.0, 2.0]], 48
    heads = PredictionHeads([2, 2], [2, 3], num_classes=1, num_views=1, num_inplanes=1)
    per_box = 2 + 1 + 1 + 4
    with torch.no_grad():
        for conv, k in zip(heads.convs, [2, 3]):
            conv.weight.zero_()
            conv.bias.zero_()
            for j in range(k):
                conv.weight[j * per_box + 4, 0, 1, 1] = 1.0  # box offset 0 <- input channel 0 (column)
                conv.weight[j * per_box + 5, 1, 1, 1] = 1.0  # box offset 1 <- input channel 1 (row)
                conv.bias[j * per_box + 6] = j  # box offset 2 <- the box's index in its location
    maps = []
    for f in sizes:
        rows, cols = torch.meshgrid(torch.arange(float(f)), torch.arange(float(f)), indexing="ij")
        maps.append(torch.stack([cols, rows])[None])
    cls, view, inplane, offsets = heads(maps)
    assert cls.shape == (1, 4 * 4 * 2 + 3 * 3 * 3, 2) and view.shape[-1] == inplane.shape[-1] == 1
    priors = default_boxes(sizes, image_size, [0.2, 0.4, 0.6], ratios)
    centres = (priors[:, :2] + priors[:, 2:]) / 2
    steps = torch.cat([torch.full((32,), 48 / 4), torch.full((27,), 48 / 3)])
    cells = torch.floor(centres / steps[:, None])  # (column, row) of each default box's cell
    unclipped = (priors > 0).all(1) & (priors < image_size).all(1)  # clipping moves centres
    assert unclipped.sum() > 10
    torch.testing.assert_close(offsets[0, unclipped, :2], cells[unclipped])
    box_index = torch.cat([torch.arange(32) % 2, torch.arange(27) % 3]).float()
    torch.testing.assert_close(offsets[0, :, 2], box_index)


def test_bad_arguments():
    with pytest.raises(ValueError, match="feature maps but"):
        PredictionHeads([8, 8], [4], 3, 5, 2)
    with pytest.raises(ValueError, match=">= 1 class"):
        PredictionHeads([8], [4], 0, 5, 2)
    heads = PredictionHeads([8], [4], 3, 5, 2)
    with pytest.raises(ValueError, match="expected 1 feature maps"):
        heads([torch.zeros(1, 8, 2, 2)] * 2)


def test_hidden_layer_heads_keep_the_output_layout_and_widen_the_receptive_field():
    heads = PredictionHeads([3, 5], [2, 1], num_classes=2, num_views=4, num_inplanes=3, hidden_channels=8)
    maps = [torch.randn(2, 3, 6, 6), torch.randn(2, 5, 2, 2)]
    cls, view, inplane, offsets = heads(maps)
    assert cls.shape == (2, 6 * 6 * 2 + 2 * 2, 3) and view.shape[-1] == 4 and inplane.shape[-1] == 3
    assert offsets.shape == (2, 76, 4)
    heads.eval()
    # two stacked 3x3 convolutions see 5x5: a change two cells away reaches the output, three cells not
    probe = [maps[0].clone(), maps[1]]
    probe[0][:, :, 0, 0] += 10.0
    changed = (heads(probe)[0] - heads(maps)[0]).abs().sum(-1)[0, :72].reshape(6, 6, 2).sum(-1) > 1e-6
    assert changed[2, 2] and not changed[3, 3]
