"""ssd6d.model.checkpoint (save/load of networks with meta) and ssd6d.training.checkpoints (resume paths)."""

from pathlib import Path

import pytest
import torch

from ssd6d.model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from ssd6d.model.ssd6d import build_ssd6d
from ssd6d.training.checkpoints import resume_checkpoint_path

MODEL_CONFIG = {"backbone": "mobilenetv3_small_100", "num_classes": 2, "num_views": 5, "num_inplanes": 3,
                "image_size": 64, "freeze_backbone": False, "aspect_ratios": None, "scales": None}
META = {"obj_ids": [3, 7], "view_level": 1, "hemisphere": True, "inplane_min_deg": -30.0, "inplane_max_deg": 30.0,
        "inplane_step_deg": 30.0, "image_size": 64, "K": [[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]],
        "width": 64, "height": 48, "dataset_root": "/somewhere"}


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    net = build_ssd6d(**MODEL_CONFIG)
    with torch.no_grad():  # BatchNorm running statistics are state too: make them non-default
        net.train()(torch.rand(2, 3, 64, 64))
    return net.eval()


def test_round_trip_restores_outputs_meta_and_training_state(model, tmp_path):
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.rand(1, 3, 64, 64))["cls_logits"].sum().backward()
    optimizer.step()
    path = save_checkpoint(tmp_path / "sub" / "a.pt", model, MODEL_CONFIG, META, optimizer, step=17,
                           extra={"best": 0.5})
    loaded, meta = load_checkpoint(path)
    images = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        expected, got = model(images), loaded(images)
    for key in expected:
        torch.testing.assert_close(got[key], expected[key])
    assert not loaded.training
    assert meta == dict(META, step=17)
    payload = read_checkpoint(path)
    assert payload["step"] == 17 and payload["extra"] == {"best": 0.5}
    assert payload["optimizer"]["state"][0]["step"] == 1
    assert [p.name for p in path.parent.iterdir()] == ["a.pt"]  # no temporary file left


def test_failed_write_leaves_previous_checkpoint_intact(model, tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "last.pt", model, MODEL_CONFIG, META, step=1)

    def broken_save(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, model, MODEL_CONFIG, META, step=2)
    monkeypatch.undo()
    assert read_checkpoint(path)["step"] == 1


def test_bad_arguments_and_files_are_named(model, tmp_path):
    with pytest.raises(ValueError, match="meta lacks.*'K'"):
        save_checkpoint(tmp_path / "x.pt", model, MODEL_CONFIG, {k: v for k, v in META.items() if k != "K"})
    with pytest.raises(ValueError, match="pretrained"):
        save_checkpoint(tmp_path / "x.pt", model, dict(MODEL_CONFIG, pretrained=True), META)
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="junk.pt is not a readable ssd6d checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(ValueError, match="not an ssd6d checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_weights_that_do_not_fit_the_config_are_refused(model, tmp_path):
    path = save_checkpoint(tmp_path / "a.pt", model, dict(MODEL_CONFIG, num_views=6), META)
    with pytest.raises(ValueError, match="do not fit the saved model_config"):
        load_checkpoint(path)


def test_build_rejects_an_image_too_small_for_the_backbone():
    with pytest.raises(ValueError, match="too small"):
        build_ssd6d(**dict(MODEL_CONFIG, backbone="inception_v4", image_size=32))


def test_resume_path_from_run_directory_or_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        resume_checkpoint_path(tmp_path / "missing")
    with pytest.raises(FileNotFoundError, match="checkpoints/last.pt"):
        resume_checkpoint_path(tmp_path)
    last = tmp_path / "checkpoints" / "last.pt"
    last.parent.mkdir()
    last.write_bytes(b"")
    assert resume_checkpoint_path(tmp_path) == last
    assert resume_checkpoint_path(last) == last


def test_the_shipped_checkpoint_resumes_under_its_recipe_though_its_data_target_was_renamed():
    """lmo.pt resumes under +exp=lmo_cpu with no fixed setting changed, and so does a checkpoint that stores
    data._target_ = ssd6d.training.synthetic_data.SyntheticTrainingData, the module's old name (lmo.pt until
    2026-12-20): resume checks read it as the current one."""
    import copy

    from hydra import compose, initialize_config_dir

    from ssd6d.configs import CONF_DIR
    from ssd6d.model.checkpoint import resolve_checkpoint
    from ssd6d.train import data_settings
    from ssd6d.training.checkpoints import fixed_setting_changes

    payload = read_checkpoint(resolve_checkpoint("lmo"))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["+exp=lmo_cpu", "data.root=/any/lmo"])
    data = data_settings(cfg.data)
    assert data["_target_"] == "ssd6d.training.data_source.SyntheticTrainingData"
    old_name = copy.deepcopy(payload)
    old_name["extra"]["data"]["_target_"] = "ssd6d.training.synthetic_data.SyntheticTrainingData"
    for stored in (payload, old_name):
        assert fixed_setting_changes(stored, stored["model_config"], stored["meta"], data, stored["objects"]) == []
    assert fixed_setting_changes(payload, payload["model_config"], payload["meta"], {**data, "_target_": "x.Y"},
                                 payload["objects"]) == [("data._target_", data["_target_"], "x.Y")]
