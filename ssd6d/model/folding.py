"""A fixed network's BatchNorm folded into its convolutions: the same maps, a quarter less CPU time.

A frozen backbone (``freeze_backbone``, ``trainable_stages=0``: both shipped recipes) runs its BatchNorm layers
in eval mode, where each is an affine map of its convolution's output. ``FoldedCopies.of(module)`` gives a copy
of such a module whose convolutions carry that affine map in their weights and bias, and whose BatchNorm layers
keep only their activation: with channels-last maps, the demo network's detection forward on one CPU thread
runs 25-27 % faster than without either (benchmarks/bench_frozen.py, docs/benchmarks.md). The module itself, its
state dict and its checkpoints stay as they are; the copy is rebuilt whenever a parameter or statistic of the
module changes (a loaded state dict, a move to a device).

A BatchNorm layer is folded into the last convolution registered before it, the order timm's blocks run them
in (conv, norm; a squeeze-excitation's convolutions come before the convolution its norm follows). A copy whose
maps differ from the module's on a test input is not used (``FoldingError``): a network whose norms do not
follow their convolutions must not be folded silently.
"""

from __future__ import annotations

import copy

import torch
from timm.layers.norm_act import BatchNormAct2d
from torch import Tensor, nn

TOLERANCE = 1e-3  # the largest difference between folded and unfolded maps, relative to the maps' scale


class FoldingError(RuntimeError):
    """The folded copy does not compute what the module does."""


def is_fixed(module: nn.Module) -> bool:
    """Whether ``module`` computes a fixed function: every BatchNorm in eval mode and no parameter training
    (so no gradient is needed through its weights, only, where its input has one, through its input)."""
    norms = [m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    return not any(m.training for m in norms) and not any(p.requires_grad for p in module.parameters())


def fold_batchnorm(module: nn.Module) -> nn.Module:
    """A copy of the fixed ``module`` with each BatchNorm folded into the convolution before it."""
    folded = copy.deepcopy(module)
    last_conv: nn.Conv2d | None = None
    for name, child in list(folded.named_modules()):
        if isinstance(child, nn.Conv2d):
            last_conv = child
        elif isinstance(child, nn.BatchNorm2d):  # BatchNormAct2d included
            if last_conv is None or last_conv.out_channels != child.num_features:
                raise FoldingError(f"{name}: no convolution of {child.num_features} channels before it")
            _fold_into(last_conv, child)
            parent_name, _, attr = name.rpartition(".")
            parent = folded.get_submodule(parent_name) if parent_name else folded
            setattr(parent, attr, nn.Sequential(child.drop, child.act) if isinstance(child, BatchNormAct2d)
                    else nn.Identity())
            last_conv = None  # one norm per convolution
    return folded.requires_grad_(False)


def _fold_into(conv: nn.Conv2d, norm: nn.BatchNorm2d) -> None:
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
    bias = conv.bias if conv.bias is not None else torch.zeros_like(norm.running_mean)
    conv.weight = nn.Parameter(conv.weight * scale.view(-1, 1, 1, 1))
    conv.bias = nn.Parameter(norm.bias + (bias - norm.running_mean) * scale)


def check_folded(module: nn.Module, folded: nn.Module, sample: Tensor) -> None:
    """Raises FoldingError when ``folded`` does not reproduce ``module``'s outputs on ``sample``."""
    with torch.no_grad():
        expected, got = module(sample), folded(sample)
    expected, got = (list(x) if isinstance(x, (list, tuple)) else [x] for x in (expected, got))
    for index, (e, g) in enumerate(zip(expected, got)):
        if e.shape != g.shape or (e - g).abs().max() > TOLERANCE * max(float(e.abs().max()), 1.0):
            raise FoldingError(f"the folded copy's output {index} differs from the module's")


class FoldedCopies:
    """The folded copy of each fixed module it is asked for, kept while the module's tensors are unchanged.
    ``sample_shape``: the (B, C, H, W) input of the check that each new copy computes what its module does."""

    def __init__(self, sample_shape: tuple[int, int, int, int] = (1, 3, 64, 64)):
        self.sample_shape = sample_shape
        self._copies: dict[int, tuple[tuple, nn.Module]] = {}

    @staticmethod
    def _signature(module: nn.Module) -> tuple:
        # a loaded state dict bumps each tensor's version, a move to a device gives it new storage
        return tuple((t.data_ptr(), t._version) for t in (*module.parameters(), *module.buffers()))

    def of(self, module: nn.Module) -> nn.Module:
        """``module``'s folded copy when it is fixed (``is_fixed``), else ``module`` itself."""
        if not is_fixed(module):
            return module
        signature = self._signature(module)
        kept = self._copies.get(id(module))
        if kept is None or kept[0] != signature:
            folded = fold_batchnorm(module)
            reference = next(module.parameters())
            sample = torch.rand(self.sample_shape, generator=torch.Generator().manual_seed(0))
            check_folded(module, folded, sample.to(reference.device, reference.dtype))
            kept = self._copies[id(module)] = (signature, folded)
        return kept[1]
