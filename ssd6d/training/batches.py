"""Training batches: detection samples collated with their default-box targets.

Targets are assigned in the DataLoader's collate function, so worker processes do the matching in parallel
with the training step. Shapes: images (B, 3, S, S) float RGB in [0, 1]; ground truth one dict per image
(``ssd6d.data.dataset`` sample keys, boxes xyxy in S x S pixels); targets ``Targets`` stacked to (B, A).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler

from ssd6d.data.dataset import collate_detection
from ssd6d.data.targets import Targets, assign_targets_batch
from ssd6d.model.box_pose import box_deltas, jitter_boxes


class TrainingBatch(NamedTuple):
    images: torch.Tensor
    ground_truth: list[dict]
    targets: Targets

    def to(self, device: torch.device) -> TrainingBatch:
        """Images and targets on ``device`` (ground truth stays where it is: it is only read for metrics)."""
        targets = Targets(*(field.to(device, non_blocking=True) for field in self.targets))
        return TrainingBatch(self.images.to(device, non_blocking=True), self.ground_truth, targets)


def instance_pose_targets(ground_truth: list[dict], device: torch.device | str, jitter: float = 0.0,
                          reference: Callable[[torch.Tensor], torch.Tensor] | None = None,
                          ) -> tuple[list[torch.Tensor], list[torch.Tensor], tuple[torch.Tensor, ...]]:
    """The instances of a batch for a box pose head (``ssd6d.model.box_pose``): their boxes, one (n_i, 4) tensor
    per image on ``device`` (corners moved by up to ``jitter`` of the box size, ``jitter_boxes``: a detector's
    boxes), their 0-based classes, one (n_i,) tensor per image, and their (views (N,), inplanes (N,),
    box deltas (N, 4): from each given box, or from ``reference`` of it (the head's ``reference_boxes``), to the
    instance's, ``box_deltas``) labels, images in order."""
    truth = [g["boxes"].float() for g in ground_truth]
    boxes = [jitter_boxes(b, amount=jitter) for b in truth] if jitter > 0 else truth
    classes = [(g["labels"] - 1).to(device) for g in ground_truth]
    labels = tuple(torch.cat([g[key] for g in ground_truth]).to(device) for key in ("views", "inplanes"))
    if truth:
        given = torch.cat(boxes)
        deltas = box_deltas(given if reference is None else reference(given), torch.cat(truth)).to(device)
    else:
        deltas = torch.zeros(0, 4, device=device)
    return [b.to(device) for b in boxes], classes, (*labels, deltas)


class CollateWithTargets:
    """``collate_detection`` plus ``assign_targets_batch`` against ``priors`` (A, 4) xyxy pixels."""

    def __init__(self, priors: torch.Tensor, iou_threshold: float = 0.5):
        self.priors, self.iou_threshold = priors.cpu(), iou_threshold

    def __call__(self, samples: list[dict]) -> TrainingBatch:
        images, ground_truth = collate_detection(samples)
        return TrainingBatch(images, ground_truth, assign_targets_batch(self.priors, ground_truth, self.iou_threshold))


def training_loader(
    dataset: Dataset,
    collate: CollateWithTargets,
    batch_size: int,
    num_workers: int = 0,
    seed: int = 0,
    rank: int = 0,
    world_size: int = 1,
) -> DataLoader:
    """Shuffled batches of ``batch_size`` per rank (the last incomplete batch dropped), a disjoint share
    of the dataset per rank. Workers start with the platform's default method (fork on Linux: a forked
    worker opens its own GL context, safe with ``ssd6d.render``'s LP_NUM_THREADS=0) anew each epoch (an
    epoch of online scenes is long; this keeps their shutdown orderly)."""
    if len(dataset) < batch_size * world_size:
        raise ValueError(f"the training set has {len(dataset)} images, fewer than one batch of {batch_size} "
                         f"on each of {world_size} ranks")
    # also for one rank: its set_epoch gives a reproducible shuffle per epoch, so a resumed run reshuffles alike
    sampler = ResumableSampler(dataset, world_size, rank, shuffle=True, seed=seed, drop_last=True)
    # its own generator seeds the workers (endless_batches reseeds it per epoch), not torch's global one, whose
    # draws then do not depend on which step an epoch started at
    return DataLoader(dataset, batch_size, sampler=sampler, collate_fn=collate, num_workers=num_workers,
                      drop_last=True, generator=torch.Generator())


class ResumableSampler(DistributedSampler):
    """A ``DistributedSampler`` whose next epoch can start part-way: ``skip`` indices are left out of it (then
    ``skip`` is 0 again), so a run resumed mid-epoch reads the batches an unbroken run would, without
    loading the ones before."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.skip = 0

    def __iter__(self):
        indices, self.skip = list(super().__iter__())[self.skip:], 0
        return iter(indices)


def endless_batches(loader: DataLoader, first_epoch: int = 0, first_batch: int = 0) -> Iterator[TrainingBatch]:
    """The loader's batches epoch after epoch, starting at batch ``first_batch`` of ``first_epoch`` (reshuffled
    per epoch; ``first_batch`` > 0 needs a ``ResumableSampler``). A loader's own generator is reseeded per
    epoch from (sampler seed, rank, epoch): its workers' seeds are the same whenever the epoch starts.
    ``close()`` the generator when done: that shuts the current epoch's workers down in order (workers
    left to the interpreter's exit are killed, possibly mid-render)."""
    epoch, sampler = first_epoch, loader.sampler
    if first_batch:
        if not isinstance(sampler, ResumableSampler):
            raise ValueError(f"starting at batch {first_batch} of an epoch needs a ResumableSampler")
        sampler.skip = first_batch * loader.batch_size
    while True:
        if isinstance(sampler, DistributedSampler):
            sampler.set_epoch(epoch)
            if loader.generator is not None:
                state = np.random.SeedSequence([sampler.seed, sampler.rank, epoch]).generate_state(1, np.uint64)[0]
                loader.generator.manual_seed(int(state))
        yield from loader
        epoch += 1


def validation_loader(dataset: Dataset, collate: CollateWithTargets, batch_size: int, num_workers: int = 0) -> DataLoader:
    """The validation set in order, every image kept (workers started as for training)."""
    return DataLoader(dataset, batch_size, shuffle=False, collate_fn=collate, num_workers=num_workers)


class LoaderBatches:
    """Training batches from a DataLoader (``training_loader``): ``batches(first_step)`` starts at batch
    ``first_step`` of the endless sequence of epochs (mid-epoch: ``training_loader``'s ``ResumableSampler``)."""

    def __init__(self, loader: DataLoader):
        self.loader = loader

    def __call__(self, first_step: int = 0) -> Iterator[TrainingBatch]:
        epoch, batch = divmod(first_step, len(self.loader))
        return endless_batches(self.loader, first_epoch=epoch, first_batch=batch)


class ComposedBatches:
    """Endless training batches composed by a ``SceneComposer`` on its device, targets assigned there.

    Batch ``k`` of rank ``r`` is a pure function of ``(seed, r, k)``, so a resumed run continues the same
    stream and no two batches (or ranks) are alike. With ``prefetch``, a background thread composes the
    next batch while the training step runs (torch releases the GIL in its kernels, so on a CPU the two
    overlap on two cores).
    """

    def __init__(self, composer, priors: torch.Tensor, batch_size: int, seed: int = 0, rank: int = 0,
                 iou_threshold: float = 0.5, prefetch: bool = True):
        self.composer, self.batch_size, self.seed, self.rank = composer, batch_size, seed, rank
        self.priors, self.iou_threshold, self.prefetch = priors.to(composer.device), iou_threshold, prefetch

    def batch(self, step: int) -> TrainingBatch:
        """The batch of training step ``step`` (0-based)."""
        state = np.random.SeedSequence([self.seed, self.rank, step]).generate_state(1, np.uint64)[0]
        generator = torch.Generator().manual_seed(int(state) >> 1)
        images, ground_truth = self.composer.compose(generator, self.batch_size)
        targets = assign_targets_batch(self.priors, ground_truth, self.iou_threshold)
        return TrainingBatch(images, ground_truth, targets)

    def __call__(self, first_step: int = 0) -> Iterator[TrainingBatch]:
        if not self.prefetch:
            step = first_step
            while True:
                yield self.batch(step)
                step += 1
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="compose") as pool:
            step, pending = first_step, pool.submit(self.batch, first_step)
            try:
                while True:
                    batch = pending.result()
                    step += 1
                    pending = pool.submit(self.batch, step)
                    yield batch
            finally:
                pending.cancel()
