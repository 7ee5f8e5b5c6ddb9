"""DistributedDataParallel plumbing for ``torchrun`` (one process per device; plain runs are world size 1).

torchrun sets ``RANK``, ``WORLD_SIZE`` and ``LOCAL_RANK``; the process group uses NCCL on GPUs and gloo on
CPUs. Only rank 0 (``is_main``) writes logs and checkpoints and validates.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistributedContext:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def launched_rank() -> int:
    """This process's rank as set by torchrun (0 when not launched by it)."""
    return int(os.environ.get("RANK", "0"))


def resolve_device(device: str) -> torch.device:
    """``"auto"``: the GPU when there is one, else the CPU; anything else is taken as a torch device name."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except RuntimeError as err:
        raise ValueError(f"device={device!r} is not a torch device name (cpu, cuda, cuda:1, auto): {err}") from err
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but no CUDA GPU is available (use device=cpu or auto)")
    if resolved.type == "cuda" and resolved.index is not None and resolved.index >= torch.cuda.device_count():
        raise ValueError(f"device={device!r} but this machine has {torch.cuda.device_count()} CUDA GPU(s)")
    return resolved


def setup_distributed(device: str = "auto") -> DistributedContext:
    """Join torchrun's process group when launched by it; every rank of a GPU run gets GPU ``LOCAL_RANK``."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local_rank = launched_rank(), int(os.environ.get("LOCAL_RANK", "0"))
    resolved = resolve_device(device)
    if resolved.type == "cuda" and world_size > 1:
        resolved = torch.device("cuda", local_rank)
        torch.cuda.set_device(resolved)
    if world_size > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if resolved.type == "cuda" else "gloo")
    return DistributedContext(rank, world_size, local_rank, resolved)


def teardown_distributed() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def wrap_model(model: nn.Module, context: DistributedContext) -> nn.Module:
    """``model`` moved to the context's device, inside DistributedDataParallel when there are several ranks."""
    model = model.to(context.device)
    if not context.enabled:
        return model
    device_ids = [context.device.index] if context.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=device_ids)


def unwrap_model(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def average_across_ranks(values: torch.Tensor, context: DistributedContext) -> torch.Tensor:
    """Mean of ``values`` over the ranks (a copy; unchanged for one rank). A NaN on any rank reaches all,
    so every rank sees a non-finite loss at the same step and stops together."""
    values = values.detach().clone()
    if context.enabled:
        dist.all_reduce(values)
        values /= context.world_size
    return values


def any_rank(flag: bool, context: DistributedContext) -> bool:
    """True on every rank when ``flag`` is true on some rank (keeps ranks stopping at the same step)."""
    if not context.enabled:
        return flag
    value = torch.tensor([float(flag)], device=context.device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item())


def broadcast_from_main(value: float, context: DistributedContext) -> float:
    """Rank 0's ``value`` on every rank."""
    if not context.enabled:
        return value
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def barrier(context: DistributedContext) -> None:
    if context.enabled:
        dist.barrier()
