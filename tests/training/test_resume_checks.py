"""Resuming a run: changed optimiser and schedule settings apply (and are printed), fixed settings
(labels, data, meshes) and a step count with nothing left stop with a ValueError, and a diverged run
leaves a checkpoint from before the divergence that resumes."""

import math
import shutil

import pytest
import torch
import trimesh
from hydra import compose, initialize_config_dir
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import object_model_from_mesh, write_models
from ssd6d.model.checkpoint import read_checkpoint
from ssd6d.train import train
from ssd6d.training.loop import NonFiniteLossError, NonFiniteWeightsError, Trainer
from training.test_loop import make_trainer
from training.toy_bop import TINY_OVERRIDES, write_kinect_camera

ETA_MIN = 3.0e-6  # conf/optim/adam_cosine.yaml


def compose_train(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides)


def train_run(run_dir, toy_root, *overrides):
    """A tiny training run of the toy objects into ``run_dir``; returns it."""
    run_dir.mkdir(parents=True)
    train(compose_train([f"data.root={toy_root}", *TINY_OVERRIDES, *overrides]), run_dir)
    return run_dir


def resume_lines(capsys) -> list[str]:
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith("resume:")]


def logged_lr(run_dir) -> dict[int, float]:
    return {e.step: e.value for e in EventAccumulator(str(run_dir / "tensorboard")).Reload().Scalars("train/lr")}


def cosine_lr(step: int, base_lr: float, t_max: int) -> float:
    return ETA_MIN + (base_lr - ETA_MIN) * (1 + math.cos(math.pi * step / t_max)) / 2


@pytest.fixture(scope="module")
def adam_run(toy_root, tmp_path_factory):
    """Two steps with Adam at conf/optim/adam.yaml's lr 3e-4; last.pt at step 2."""
    return train_run(tmp_path_factory.mktemp("adam") / "run", toy_root, "train.steps=2")


@pytest.fixture(scope="module")
def cosine_run(toy_root, tmp_path_factory):
    """Two steps of a cosine schedule with lr 1e-3 and T_max = train.steps = 2; last.pt at step 2."""
    return train_run(tmp_path_factory.mktemp("cosine") / "run", toy_root, "train.steps=2", "optim=adam_cosine",
                     "optim.optimizer.lr=1e-3")


def test_resume_applies_and_prints_a_new_lr_and_keeps_adams_state(adam_run, toy_root, tmp_path, capsys):
    capsys.readouterr()
    resumed = train_run(tmp_path / "resumed", toy_root, "train.steps=4", "optim.optimizer.lr=5e-4",
                        f"resume={adam_run}")
    assert resume_lines(capsys) == ["resume: optimizer lr 0.0003 -> 0.0005"]
    assert logged_lr(resumed) == {3: pytest.approx(5e-4), 4: pytest.approx(5e-4)}
    last = read_checkpoint(resumed / "checkpoints" / "last.pt")
    assert last["optimizer"]["param_groups"][0]["lr"] == 5e-4
    assert last["optimizer"]["state"][0]["step"] == 4  # Adam's own count went on from the checkpoint's 2


def test_resumed_cosine_schedule_is_the_configured_one_at_the_resumed_step(cosine_run, toy_root, tmp_path, capsys):
    capsys.readouterr()
    resumed = train_run(tmp_path / "resumed", toy_root, "train.steps=4", "optim=adam_cosine",
                        "optim.optimizer.lr=5e-4", f"resume={cosine_run}")
    assert sorted(resume_lines(capsys)) == ["resume: optimizer lr 0.001 -> 0.0005",
                                            "resume: scheduler T_max 2 -> 4"]
    # the lr after steps 3 and 4 of a cosine from 5e-4 over 4 steps (the checkpoint's schedule was at its end)
    assert logged_lr(resumed) == {step: pytest.approx(cosine_lr(step, 5e-4, 4), rel=1e-6) for step in (3, 4)}
    assert read_checkpoint(resumed / "checkpoints" / "last.pt")["scheduler"]["last_epoch"] == 4


def test_resume_with_no_steps_left_stops_naming_both_numbers(adam_run, toy_root, tmp_path):
    with pytest.raises(ValueError, match=r"at step 2 and train\.steps=2, so there is nothing left to train"):
        train_run(tmp_path / "resumed", toy_root, "train.steps=2", f"resume={adam_run}")
    assert not (tmp_path / "resumed" / "checkpoints").exists()


def test_resume_with_other_inplane_bins_of_the_same_count_stops(adam_run, toy_root, tmp_path):
    # -60..60 every 30 degrees is 5 bins like the run's -30..30 every 15: the same heads, other meanings
    with pytest.raises(ValueError) as err:
        train_run(tmp_path / "resumed", toy_root, "views.inplane_min_deg=-60", "views.inplane_max_deg=60",
                  "views.inplane_step_deg=30", f"resume={adam_run}")
    message = str(err.value)
    assert "meta.inplane_min_deg: -30 in the checkpoint, -60 configured" in message
    assert "meta.inplane_step_deg: 15 in the checkpoint, 30 configured" in message
    assert "model." not in message  # the architecture is the same


def test_resume_with_another_scene_distance_range_stops(adam_run, toy_root, tmp_path):
    with pytest.raises(ValueError, match=r"data\.scene\.distance_range: \[0\.3, 0\.5\] in the checkpoint, "
                                         r"\[0\.3, 0\.6\] configured"):
        train_run(tmp_path / "resumed", toy_root, "data.scene.distance_range=[0.3,0.6]", f"resume={adam_run}")


def test_resume_on_other_meshes_under_the_same_ids_stops(adam_run, tmp_path):
    bigger_box, cone = trimesh.creation.box(extents=(0.1, 0.05, 0.03)), trimesh.creation.cone(0.03, 0.08)
    other_root = tmp_path / "other_bop"
    write_models(other_root, {3: object_model_from_mesh(3, bigger_box), 7: object_model_from_mesh(7, cone)})
    write_kinect_camera(other_root)
    with pytest.raises(ValueError, match=r"objects\.3\.diameter: 0\.09\d* in the checkpoint, 0\.11\d* configured"):
        train_run(tmp_path / "resumed", other_root, f"resume={adam_run}")


def test_resume_from_a_moved_dataset_with_other_runtime_settings(adam_run, toy_root, tmp_path, capsys):
    moved_root = shutil.copytree(toy_root, tmp_path / "moved_bop")
    capsys.readouterr()
    resumed = train_run(tmp_path / "resumed", moved_root, "data.compose.prefetch=false", f"resume={adam_run}")
    assert resume_lines(capsys) == []  # nothing that matters changed
    assert read_checkpoint(resumed / "checkpoints" / "last.pt")["step"] == 4


def test_a_checkpoint_without_data_settings_resumes_unchecked(adam_run, toy_root, tmp_path):
    payload = read_checkpoint(adam_run / "checkpoints" / "last.pt")
    del payload["extra"]["data"]  # as files written before the data settings were kept
    torch.save(payload, tmp_path / "old.pt")
    resumed = train_run(tmp_path / "resumed", toy_root, "data.scene.distance_range=[0.3,0.6]",
                        f"resume={tmp_path / 'old.pt'}")
    assert read_checkpoint(resumed / "checkpoints" / "last.pt")["step"] == 4


def test_a_checkpoint_from_before_tiles_resumes_as_whole_images_and_tiles_must_match(adam_run, toy_root, tmp_path):
    payload = read_checkpoint(adam_run / "checkpoints" / "last.pt")
    del payload["meta"]["tiles"], payload["extra"]["data"]["tiles"]  # as files written before data.tiles
    torch.save(payload, tmp_path / "old.pt")
    resumed = train_run(tmp_path / "resumed", toy_root, f"resume={tmp_path / 'old.pt'}")
    assert read_checkpoint(resumed / "checkpoints" / "last.pt")["step"] == 4
    with pytest.raises(ValueError, match=r"meta\.tiles: 1 in the checkpoint, 3 configured"):
        train_run(tmp_path / "tiled", toy_root, "data.tiles=3", f"resume={tmp_path / 'old.pt'}")


def test_divergence_keeps_last_pt_from_before_it_and_it_resumes(tmp_path, monkeypatch, capsys):
    trainer = make_trainer(tmp_path / "diverged", steps=8, checkpoint_every=1, val_every=100)
    before = {}
    train_step = Trainer.train_step

    def lr_explodes_at_step_3(self, batch):
        if self.step == 2:
            before.update({k: v.clone() for k, v in self.model.state_dict().items()})
            for group in self.optimizer.param_groups:  # as if configured so: StepLR keeps it as initial_lr
                group["lr"] = group["initial_lr"] = 1e30
        return train_step(self, batch)

    monkeypatch.setattr(Trainer, "train_step", lr_explodes_at_step_3)
    with pytest.raises(NonFiniteLossError) as err:
        trainer.fit()
    monkeypatch.undo()
    last_path = tmp_path / "diverged" / "checkpoints" / "last.pt"
    # step 3's update made the weights ~1e30, step 4's loss is NaN: step 3's last.pt gave way to step 2's
    assert err.value.step == 4
    last = read_checkpoint(last_path)
    assert last["step"] == 2
    assert not (tmp_path / "diverged" / "checkpoints" / "previous.pt").exists()
    for name, value in before.items():
        torch.testing.assert_close(last["state_dict"][name], value, msg=name)
    assert err.value.resumable == (last_path, 2)
    assert f"the newest checkpoint to resume from is {last_path} (step 2)" in str(err.value)

    resumed = make_trainer(tmp_path / "resumed", steps=4)  # Adam at lr 1e-3, as before the explosion
    resumed.restore(last_path)
    assert resumed.optimizer.param_groups[0]["lr"] == 1e-3
    resumed.fit()
    final = read_checkpoint(tmp_path / "resumed" / "checkpoints" / "last.pt")
    assert final["step"] == 4
    assert all(torch.isfinite(value).all() and value.abs().max() < 1e3
               for value in final["state_dict"].values() if value.is_floating_point())


def test_divergence_before_any_checkpoint_says_there_is_none(tmp_path):
    trainer = make_trainer(tmp_path, steps=4, checkpoint_every=1)  # step 1's weights: 1e30, written, then removed
    for group in trainer.optimizer.param_groups:
        group["lr"] = 1e30
    with pytest.raises(NonFiniteLossError) as err:
        trainer.fit()
    assert not any((tmp_path / "checkpoints").glob("*.pt"))
    assert err.value.resumable is None and "no checkpoint holds weights from before the divergence" in str(err.value)


def test_the_end_of_a_run_refuses_to_write_non_finite_weights(tmp_path, monkeypatch):
    trainer = make_trainer(tmp_path, steps=2, checkpoint_every=1, val_every=100)
    train_step = Trainer.train_step

    def last_update_gives_nan(self, batch):
        terms = train_step(self, batch)
        if self.step == 1:  # step 2 done: no later loss would see these weights
            next(self.model.parameters()).data.fill_(float("nan"))
        return terms

    monkeypatch.setattr(Trainer, "train_step", last_update_gives_nan)
    with pytest.raises(NonFiniteWeightsError, match=r"non-finite weights after step 2 .*best\.pt not written.*"
                                                    r"last\.pt \(step 1\)"):
        trainer.fit()
    assert read_checkpoint(tmp_path / "checkpoints" / "last.pt")["step"] == 1
    assert not (tmp_path / "checkpoints" / "best.pt").exists()


def test_resume_under_another_monitor_starts_the_best_score_over(tmp_path, capsys):
    make_trainer(tmp_path / "first", steps=2).fit()
    resumed = make_trainer(tmp_path / "resumed", steps=4, monitor="val/f1")
    capsys.readouterr()
    resumed.restore(tmp_path / "first" / "checkpoints" / "last.pt")
    assert resumed.best is None
    assert resume_lines(capsys) == [
        "resume: train.monitor 'val/mean_accuracy' -> 'val/f1': the best score starts over"]


def test_init_weights_starts_a_new_run_from_the_checkpoints_network(adam_run, toy_root, tmp_path, capsys):
    source = read_checkpoint(adam_run / "checkpoints" / "last.pt")
    # at lr 0 a step changes no weight: the fine-tune's network is the checkpoint's, its step and Adam's new
    tuned = train_run(tmp_path / "tuned", toy_root, "train.steps=1", "optim.optimizer.lr=0.0",
                      f"init_weights={adam_run / 'checkpoints' / 'last.pt'}")
    assert "init_weights: the network starts from" in capsys.readouterr().out
    last = read_checkpoint(tuned / "checkpoints" / "last.pt")
    assert last["step"] == 1 and last["optimizer"]["state"][0]["step"] == 1
    weights = [k for k in source["state_dict"] if not k.rsplit(".", 1)[-1].startswith(("running_", "num_batches"))]
    assert all(torch.equal(last["state_dict"][k], source["state_dict"][k]) for k in weights)  # (a step moves BN stats)
    fresh = read_checkpoint(train_run(tmp_path / "fresh", toy_root, "train.steps=1", "optim.optimizer.lr=0.0")
                            / "checkpoints" / "last.pt")
    assert not all(torch.equal(fresh["state_dict"][k], source["state_dict"][k]) for k in weights)


def test_init_weights_of_another_architecture_stops(adam_run, toy_root, tmp_path):
    with pytest.raises(ValueError, match="is not this run's"):  # 3 in-plane bins against the checkpoint's 5
        train_run(tmp_path / "tuned", toy_root, "train.steps=1", "views.inplane_step_deg=30",
                  f"init_weights={adam_run / 'checkpoints' / 'last.pt'}")
