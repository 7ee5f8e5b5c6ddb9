"""ssd6d.training.loop: stepping, NaN stop, time limit, checkpoints, resume after a kill, TensorBoard logs."""

from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch import nn

from ssd6d.data.augment import PhotometricAugment
from ssd6d.loss import SSD6DLoss
from ssd6d.model.checkpoint import read_checkpoint
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.training.batches import CollateWithTargets, LoaderBatches, training_loader, validation_loader
from ssd6d.training.distributed import DistributedContext
from ssd6d.training.loop import NonFiniteLossError, Trainer, TrainSettings
from training.toy_bop import RandomDetectionDataset

S = 64
MODEL_CONFIG = {"backbone": "mobilenetv3_small_100", "num_classes": 2, "num_views": 4, "num_inplanes": 3,
                "image_size": S, "freeze_backbone": False, "aspect_ratios": None, "scales": None}
META = {"obj_ids": [3, 7], "view_level": 0, "hemisphere": True, "inplane_min_deg": -30.0, "inplane_max_deg": 30.0,
        "inplane_step_deg": 30.0, "image_size": S, "K": [[80.0, 0, 32], [0, 80.0, 24], [0, 0, 1]], "width": S,
        "height": 48, "dataset_root": "/toy"}
CPU = DistributedContext(rank=0, world_size=1, local_rank=0, device=torch.device("cpu"))


class NaNAt(torch.utils.data.Dataset):
    """A dataset whose image ``index`` is NaN."""

    def __init__(self, dataset, index):
        self.dataset, self.index = dataset, index

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, i):
        sample = self.dataset[i]
        return dict(sample, image=torch.full_like(sample["image"], float("nan"))) if i == self.index else sample


def make_trainer(run_dir: Path, dataset=None, augment=None, **settings) -> Trainer:
    torch.manual_seed(0)
    model = build_ssd6d(**MODEL_CONFIG)
    collate = CollateWithTargets(model.priors(S))
    dataset = dataset or RandomDetectionDataset(4, S, 2, 4, 3)
    settings = TrainSettings(**{"steps": 6, "batch_size": 2, "num_workers": 0, "log_every": 1, "val_every": 3,
                                "checkpoint_every": 2, "progress": False, **settings})
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=3, gamma=0.5)
    return Trainer(model, SSD6DLoss(), optimizer, scheduler, augment or nn.Identity(),
                   LoaderBatches(training_loader(dataset, collate, settings.batch_size, seed=1)),
                   validation_loader(RandomDetectionDataset(2, S, 2, 4, 3, seed=9), collate, 2),
                   model.priors(S), CPU, run_dir, MODEL_CONFIG, META, settings)


def test_run_writes_checkpoints_and_tensorboard_logs(tmp_path):
    trainer = make_trainer(tmp_path)
    best = trainer.fit()
    last, best_ckpt = read_checkpoint(tmp_path / "checkpoints" / "last.pt"), read_checkpoint(tmp_path / "checkpoints" / "best.pt")
    assert last["step"] == 6 and last["meta"]["step"] == 6
    assert best_ckpt["step"] in (3, 6) and best_ckpt["extra"]["best"] == best
    assert last["scheduler"]["last_epoch"] == 6
    events = EventAccumulator(str(tmp_path / "tensorboard")).Reload()
    scalars = events.Tags()["scalars"]
    for tag in ("loss/total", "loss/cls_pos", "loss/cls_neg", "loss/fit", "loss/view", "loss/inplane", "train/lr",
                "val/mean_accuracy", "val/f1", "val/loss_total"):
        assert tag in scalars, tag
    assert [e.step for e in events.Scalars("loss/total")] == [1, 2, 3, 4, 5, 6]
    assert [e.step for e in events.Scalars("val/mean_accuracy")] == [3, 6]
    lr = [e.value for e in events.Scalars("train/lr")]
    assert lr[1] == pytest.approx(1e-3) and lr[2] == pytest.approx(5e-4) and lr[5] == pytest.approx(2.5e-4)
    assert events.Tags()["images"] == ["val/detections"]
    assert best == pytest.approx(max(e.value for e in events.Scalars("val/mean_accuracy")))


def test_resume_after_a_kill_continues_at_the_last_checkpoint_step(tmp_path, monkeypatch):
    uninterrupted = make_trainer(tmp_path / "full")
    uninterrupted.fit()

    killed = make_trainer(tmp_path / "killed")
    train_step = Trainer.train_step

    def dies_at_step_5(self, batch):
        if self.step == 4:
            raise KeyboardInterrupt("killed")
        return train_step(self, batch)

    monkeypatch.setattr(Trainer, "train_step", dies_at_step_5)
    with pytest.raises(KeyboardInterrupt):
        killed.fit()
    monkeypatch.undo()
    assert read_checkpoint(tmp_path / "killed" / "checkpoints" / "last.pt")["step"] == 4

    resumed = make_trainer(tmp_path / "resumed")
    resumed.restore(tmp_path / "killed" / "checkpoints" / "last.pt")
    assert resumed.step == 4
    resumed.fit()
    final = read_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")
    assert final["step"] == 6
    assert final["optimizer"]["state"][0]["step"] == 6  # Adam's own count: the optimiser state was restored
    # step 4 ends an epoch (2 batches per epoch), so the resumed run sees the same data: the same weights
    expected = read_checkpoint(tmp_path / "full" / "checkpoints" / "last.pt")["state_dict"]
    for name, value in expected.items():
        torch.testing.assert_close(final["state_dict"][name], value, msg=name)


def kill_after_step(monkeypatch, last_step: int) -> None:
    """Training dies (as if killed) when it would start step ``last_step`` + 1."""
    train_step = Trainer.train_step

    def dies(self, batch):
        if self.step == last_step:
            raise KeyboardInterrupt("killed")
        return train_step(self, batch)

    monkeypatch.setattr(Trainer, "train_step", dies)


@pytest.mark.parametrize("killed_at", [6, 5])  # at an epoch's end (2 batches an epoch), and in the middle of one
def test_a_resumed_run_with_random_augmentation_equals_an_unbroken_one_bit_for_bit(tmp_path, monkeypatch, killed_at):
    # the photometric augmentation draws from torch's global generator (conf/augment/photometric.yaml's settings)
    settings = {"steps": 8, "checkpoint_every": 1, "val_every": 4, "augment": PhotometricAugment()}
    unbroken = make_trainer(tmp_path / "unbroken", **settings)
    unbroken.fit()

    killed = make_trainer(tmp_path / "killed", **settings)
    kill_after_step(monkeypatch, killed_at)
    with pytest.raises(KeyboardInterrupt):
        killed.fit()
    monkeypatch.undo()
    torch.rand(7)  # the process that resumes has drawn other numbers before

    resumed = make_trainer(tmp_path / "resumed", **settings)
    resumed.restore(tmp_path / "killed" / "checkpoints" / "last.pt")
    assert resumed.step == killed_at
    resumed.fit()
    expected = read_checkpoint(tmp_path / "unbroken" / "checkpoints" / "last.pt")["state_dict"]
    final = read_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")["state_dict"]
    assert expected.keys() == final.keys()
    assert [name for name, value in expected.items() if not torch.equal(final[name], value)] == []


def test_resume_refuses_another_architecture(tmp_path):
    make_trainer(tmp_path / "a", steps=2).fit()
    other = make_trainer(tmp_path / "b")
    other.model_config = dict(MODEL_CONFIG, num_views=5)
    with pytest.raises(ValueError, match="differs from the configured"):
        other.restore(tmp_path / "a" / "checkpoints" / "last.pt")


def test_nan_loss_stops_with_step_and_terms(tmp_path):
    # batches of 2 from 4 images: the NaN image is in the first or second batch of the first epoch
    trainer = make_trainer(tmp_path, dataset=NaNAt(RandomDetectionDataset(4, S, 2, 4, 3), index=0))
    with pytest.raises(NonFiniteLossError, match=r"non-finite loss at step [12]: total=nan, loss_cls_pos=nan") as err:
        trainer.fit()
    assert err.value.step in (1, 2) and set(err.value.losses) >= {"loss_fit", "loss_view", "loss_inplane"}
    assert trainer.step == err.value.step - 1  # the bad step was not taken
    assert not (tmp_path / "checkpoints" / "last.pt").exists()


def test_time_limit_ends_the_run_with_validation_and_checkpoint(tmp_path):
    trainer = make_trainer(tmp_path, max_minutes=0.0)
    best = trainer.fit()
    assert trainer.step == 1
    assert read_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"] == 1
    assert 0.0 <= best <= 1.0


def test_unknown_monitor_names_the_metrics(tmp_path):
    with pytest.raises(ValueError, match="monitor='val/nope'.*val/f1"):
        make_trainer(tmp_path, steps=1, monitor="val/nope").fit()
