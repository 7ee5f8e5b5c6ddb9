import pytest
import torch
from torch import nn

from ssd6d.model.backbone import build_backbone
from ssd6d.model.folding import FoldedCopies, FoldingError, check_folded, fold_batchnorm, is_fixed
from ssd6d.model.ssd6d import build_ssd6d


def randomize_norms(module: nn.Module, seed: int = 0) -> nn.Module:
    """BatchNorm statistics and affine parameters far from the identity, so a wrong fold shows."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in module.modules():
            if isinstance(m, nn.BatchNorm2d):
                n = m.num_features
                m.running_mean.copy_(torch.randn(n, generator=g) * 0.5)
                m.running_var.copy_(torch.rand(n, generator=g) * 2 + 0.2)
                m.weight.copy_(torch.rand(n, generator=g) + 0.5)
                m.bias.copy_(torch.randn(n, generator=g) * 0.3)
    return module


def unfolded_maps(backbone, x):
    """The maps with the timm modules run as they are (folding switched off)."""
    backbone.fold_fixed_norms = False
    try:
        return backbone(x)
    finally:
        del backbone.fold_fixed_norms


@pytest.mark.parametrize("name, size", [("efficientnet_lite0", 96), ("mobilenetv3_small_100", 96),
                                        ("resnet18", 96), ("inception_v4", 160)])
def test_a_frozen_backbone_gives_the_same_maps_folded(name, size):
    # eval: the extra layers' norms in training mode would normalise 1 x 1 maps over a batch of 2
    backbone = randomize_norms(build_backbone(name)).freeze().eval()
    x = torch.rand(2, 3, size, size, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        folded, plain = backbone(x), unfolded_maps(backbone, x)
    timm_module = backbone.features if name == "inception_v4" else backbone.body
    assert backbone.fixed(timm_module) is not timm_module  # the folded copy ran
    assert not any(isinstance(m, nn.BatchNorm2d) for m in backbone.fixed(timm_module).modules())
    assert backbone.train().fixed(timm_module) is not timm_module  # training keeps the frozen layers fixed
    for f, p in zip(folded, plain, strict=True):
        assert torch.allclose(f, p, rtol=1e-3, atol=1e-3 * float(p.abs().max()))


def test_a_training_or_unfrozen_module_is_not_folded():
    backbone = build_backbone("mobilenetv3_small_100")
    assert backbone.fixed(backbone.body) is backbone.body  # trainable
    backbone.freeze(trainable_stages=1)
    assert backbone.fixed(backbone.body) is backbone.body  # its last stage trains
    backbone.requires_grad_(False).eval()
    assert backbone.fixed(backbone.body) is not backbone.body
    backbone.body.blocks[0].train()  # one norm in training mode: its statistics move
    assert not is_fixed(backbone.body) and backbone.fixed(backbone.body) is backbone.body


def test_the_copy_follows_the_module_weights():
    backbone = build_backbone("efficientnet_lite0").freeze().eval()
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        before = backbone(x)
        first = backbone.fixed(backbone.body)
        assert backbone.fixed(backbone.body) is first  # kept while nothing changes
        state = randomize_norms(build_backbone("efficientnet_lite0"), seed=3).state_dict()
        backbone.load_state_dict(state)
        after = backbone(x)
        assert backbone.fixed(backbone.body) is not first
        assert not torch.allclose(before[0], after[0], atol=1e-3)
        assert torch.allclose(after[0], unfolded_maps(backbone, x)[0], rtol=1e-4, atol=1e-4)


def test_the_input_still_gets_its_gradient():
    backbone = randomize_norms(build_backbone("efficientnet_lite0")).freeze().eval()
    x = torch.rand(1, 3, 64, 64, generator=torch.Generator().manual_seed(4), requires_grad=True)
    backbone(x)[2].sum().backward()
    folded_grad = x.grad.clone()
    x.grad = None
    unfolded_maps(backbone, x)[2].sum().backward()
    assert torch.allclose(folded_grad, x.grad, rtol=1e-3, atol=1e-5 * float(x.grad.abs().max()))


def test_norms_that_do_not_follow_their_convolution_are_refused():
    conv_first = nn.Sequential(nn.Conv2d(3, 8, 3), nn.ReLU(), nn.BatchNorm2d(8))  # a ReLU between: wrong fold
    norm_first = nn.Sequential(nn.BatchNorm2d(3), nn.Conv2d(3, 8, 3))
    for module in (conv_first, norm_first):
        randomize_norms(module).requires_grad_(False).eval()
    sample = torch.rand(1, 3, 16, 16)
    with pytest.raises(FoldingError):
        check_folded(conv_first, fold_batchnorm(conv_first), sample)
    with pytest.raises(FoldingError, match="no convolution"):
        fold_batchnorm(norm_first)
    with pytest.raises(FoldingError):
        FoldedCopies((1, 3, 16, 16)).of(conv_first)


def test_channels_last_maps_give_the_same_outputs():
    torch.manual_seed(0)
    model = build_ssd6d("mobilenetv3_small_100", 3, 25, 5, 96, freeze_backbone=True, box_pose="crop").eval()
    images = torch.rand(2, 3, 96, 96, generator=torch.Generator().manual_seed(5))
    boxes, labels = [torch.tensor([[10.0, 12.0, 50.0, 70.0]])] * 2, [torch.tensor([1])] * 2
    with torch.no_grad():
        fast = model(images, boxes, labels)
        assert model.backbone_maps(images)[0].is_contiguous(memory_format=torch.channels_last)
        model.channels_last_on_cpu, model.backbone.fold_fixed_norms = False, False
        plain = model(images, boxes, labels)
    assert model.backbone_maps(images)[0].is_contiguous()  # the plain path really is NCHW
    for key in ("cls_logits", "box_offsets", "box_view_logits", "box_inplane_logits"):
        assert torch.allclose(fast[key], plain[key], rtol=1e-4, atol=1e-4 * float(plain[key].abs().max()))
