"""ssd6d.training: the pieces ``python -m ssd6d.train`` assembles — the source of its synthetic samples (``data_source``), batches with
default-box targets, the training loop with validation, TensorBoard logging and checkpoints, and the
DistributedDataParallel plumbing for torchrun."""

from ssd6d.training.batches import (
                                     CollateWithTargets,
                                     ComposedBatches,
                                     LoaderBatches,
                                     TrainingBatch,
                                     endless_batches,
                                     training_loader,
                                     validation_loader,
)
from ssd6d.training.checkpoints import resume_checkpoint_path
from ssd6d.training.data_source import SyntheticTrainingData, check_dataset_objects
from ssd6d.training.loop import NonFiniteLossError, Trainer, TrainSettings
from ssd6d.training.validation import ValidationResult, validate

__all__ = ["CollateWithTargets", "ComposedBatches", "LoaderBatches", "NonFiniteLossError", "SyntheticTrainingData", "TrainSettings", "Trainer",
           "TrainingBatch", "ValidationResult", "check_dataset_objects", "endless_batches", "resume_checkpoint_path",
           "training_loader", "validate", "validation_loader"]
