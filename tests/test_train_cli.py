"""``python -m ssd6d.train``: every experiment composes and builds; missing data stops early; a 2-job
multirun and a 2-process torchrun run go through end to end (subprocesses, tiny settings)."""

import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from training.toy_bop import TINY_OVERRIDES, write_toy_bop_root

from ssd6d.configs import CONF_DIR
from ssd6d.data.bop import read_results_csv
from ssd6d.data.dataset import BopDetectionDataset
from ssd6d.infer import DecoderConfig
from ssd6d.model.checkpoint import load_checkpoint, read_checkpoint
from ssd6d.pipeline import build_detector
from ssd6d.train import architecture_config, data_settings, train
from ssd6d.training.batches import CollateWithTargets, LoaderBatches

EXPERIMENTS = sorted(p.stem for p in (Path(CONF_DIR) / "exp").glob("*.yaml"))
# small renders of the toy objects (as TINY_OVERRIDES), for tests that write scenes
SMALL_SCENES = ["data.width=64", "data.height=48", "model.image_size=64", "data.scene.max_objects=2",
                "data.scene.distance_range=[0.3,0.5]", "data.scene.min_visib_pixels=10"]



@pytest.fixture(scope="module")
def toy_root(tmp_path_factory):
    return write_toy_bop_root(tmp_path_factory.mktemp("toy_bop"))


def compose_train(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides)


def subprocess_env():
    return dict(os.environ, OMP_NUM_THREADS="1", PYOPENGL_PLATFORM="egl", HYDRA_FULL_ERROR="1")


def test_experiments_are_there():
    assert {"demo", "linemod"} <= set(EXPERIMENTS)


def test_demo_trains_on_the_models_shipped_in_the_package():
    from ssd6d.assets import LMO_DEMO_ROOT
    from ssd6d.training.data_source import check_dataset_objects

    cfg = compose_train(["+exp=demo"])
    assert Path(cfg.data.root) == LMO_DEMO_ROOT
    assert check_dataset_objects(cfg.data.root, cfg.data.obj_ids) == [1, 9, 11]


@pytest.mark.parametrize("exp", EXPERIMENTS)
def test_every_experiment_composes_and_instantiates(exp, toy_root):
    cfg = compose_train([f"+exp={exp}", f"data.root={toy_root}", "data.obj_ids=[3,7]", "model.pretrained=false"])
    data = instantiate(cfg.data, _convert_="all")
    labeler = data.labeler
    model = instantiate(cfg.model, num_classes=labeler.num_classes, num_views=labeler.num_views,
                        num_inplanes=labeler.num_inplanes, _convert_="all")
    optimizer = instantiate(cfg.optim.optimizer)(model.parameters())
    assert optimizer.param_groups[0]["lr"] == cfg.optim.optimizer.lr
    loss, augment = instantiate(cfg.loss), instantiate(cfg.augment, _convert_="all")
    images = torch.rand(1, 3, cfg.model.image_size, cfg.model.image_size)
    assert augment(images).shape == images.shape
    assert loss.alpha == 1.5 and loss.beta == 2.5 and loss.gamma == 1.5
    assert architecture_config(cfg.model, 2, 3, 4)["num_views"] == 3
    if exp == "linemod":  # the paper's settings
        assert cfg.model.backbone == "inception_v4" and cfg.model.image_size == 299
        assert (labeler.num_views, labeler.num_inplanes) == (337, 19)
        assert cfg.optim.optimizer._target_ == "torch.optim.Adam" and cfg.optim.optimizer.lr == 3e-4
        assert model.num_default_boxes(299) == 29870
    if exp == "demo":
        assert cfg.model.backbone == "efficientnet_lite0" and cfg.model.image_size <= 160
        assert cfg.data.compose is not None and cfg.model.head_channels > 0
        assert labeler.num_views < 100 and cfg.train.max_minutes is not None


def test_an_explicit_data_group_wins_over_the_experiments_composition(tmp_path, toy_root):
    # +exp=demo sets data.compose keys; data=pregenerated names the batches' source and so decides it
    folder = tmp_path / "synth"
    cfg = compose_train(["+exp=demo", "data=pregenerated", f"data.folder={folder}", f"data.root={toy_root}",
                         "data.obj_ids=[3,7]", "data.num_images=2", "data.workers=0", *SMALL_SCENES])
    assert cfg.data.batches == "pregenerated" and cfg.data.compose.bank_view_level == 2
    with pytest.warns(UserWarning, match="data.batches=pregenerated: the data.compose settings are not used"):
        data = instantiate(cfg.data, _convert_="all")
    data.prepare()  # writes the folder, renders no view bank
    assert data.compose is None and data._bank is None
    batches = data.train_batches(CollateWithTargets(torch.tensor([[0.0, 0.0, 32.0, 32.0]])), batch_size=2)
    dataset = batches.loader.dataset
    assert isinstance(batches, LoaderBatches) and isinstance(dataset, BopDetectionDataset) and len(dataset) == 2
    assert all(folder.resolve() in Path(f.rgb_path).parents for f in dataset.frames)  # read from the folder
    assert "compose" not in data_settings(cfg.data)  # a resume checks the settings it trained with


def test_a_folder_without_the_pregenerated_group_is_refused(toy_root):
    cfg = compose_train(["+exp=demo", "data.folder=/tmp/synth", f"data.root={toy_root}"])
    with pytest.raises(Exception, match=r"data.folder=/tmp/synth is set, but the training batches are composed "
                                        r"\(data=composed\): choose data=pregenerated"):
        instantiate(cfg.data, _convert_="all")


def test_linemod_needs_a_root_on_the_command_line():
    cfg = compose_train(["+exp=linemod"])
    assert OmegaConf.is_missing(cfg.data, "root")


def test_missing_root_stops_before_anything_is_built(tmp_path):
    cfg = compose_train([f"data.root={tmp_path / 'no_such_dataset'}", *TINY_OVERRIDES])
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with pytest.raises(Exception, match=r"dataset root .*no_such_dataset does not exist"):
        train(cfg, run_dir)
    assert list(run_dir.iterdir()) == []


def test_unknown_object_id_stops_with_the_available_ids(tmp_path, toy_root):
    cfg = compose_train([f"data.root={toy_root}", "data.obj_ids=[3,12]", *TINY_OVERRIDES])
    with pytest.raises(Exception, match=r"object ids \[12\] are not models of .*\(it has \[3, 7\]\)"):
        train(cfg, tmp_path)


def test_resume_from_a_run_directory_continues_its_step_count(tmp_path, toy_root):
    overrides = [f"data.root={toy_root}", *TINY_OVERRIDES]
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir(), second.mkdir()
    train(compose_train([*overrides, "train.steps=2", "infer.score_threshold=0.2", "refine=none"]), first)
    payload = read_checkpoint(first / "checkpoints" / "last.pt")
    assert payload["step"] == 2
    # the test stage's decoding and refinement ship with the checkpoint, and a detector starts from them
    stored = payload["extra"]["inference"]
    assert stored["decoder"] == asdict(DecoderConfig(score_threshold=0.2)) and stored["refine"]["mode"] == "none"
    detector, meta, _ = build_detector(first / "checkpoints" / "last.pt")
    assert detector.decoder.config == DecoderConfig(score_threshold=0.2) and meta["inference"] == stored
    explicit, _, _ = build_detector(first / "checkpoints" / "last.pt", {"top_k": 7})  # over the stored ones
    assert explicit.decoder.config == DecoderConfig(score_threshold=0.2, top_k=7)
    train(compose_train([*overrides, "train.steps=4", f"resume={first}"]), second)
    resumed = read_checkpoint(second / "checkpoints" / "last.pt")
    assert resumed["step"] == 4 and resumed["optimizer"]["state"][0]["step"] == 4
    events = EventAccumulator(str(second / "tensorboard")).Reload()
    assert [e.step for e in events.Scalars("loss/total")] == [3, 4]


def test_a_resumed_cli_run_with_photometric_augmentation_equals_an_unbroken_one(tmp_path, toy_root):
    # composed batches (prefetched in a thread) and augmentation drawing from torch's global generator
    overrides = [f"data.root={toy_root}", *TINY_OVERRIDES, "augment=photometric", "train.checkpoint_every=1"]
    runs = {name: tmp_path / name for name in ("unbroken", "first", "resumed")}
    for run in runs.values():
        run.mkdir()
    train(compose_train([*overrides, "train.steps=4"]), runs["unbroken"])
    train(compose_train([*overrides, "train.steps=3"]), runs["first"])
    torch.rand(5)  # a resuming process has drawn other numbers before
    train(compose_train([*overrides, "train.steps=4", f"resume={runs['first']}"]), runs["resumed"])
    expected = read_checkpoint(runs["unbroken"] / "checkpoints" / "last.pt")["state_dict"]
    resumed = read_checkpoint(runs["resumed"] / "checkpoints" / "last.pt")["state_dict"]
    assert [name for name, value in expected.items() if not torch.equal(resumed[name], value)] == []


@pytest.mark.slow  # a subprocess trains two jobs; the launcher tests keep the sweep's composition in the default suite
def test_multirun_sweep_gives_each_job_its_own_run(tmp_path, toy_root):
    sweep = tmp_path / "multirun"
    command = [sys.executable, "-m", "ssd6d.train", "-m", "+exp=demo", f"data.root={toy_root}", "data.obj_ids=null",
               "loss.alpha=1.0,1.5", f"hydra.sweep.dir={sweep}", *TINY_OVERRIDES]
    done = subprocess.run(command, cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True, timeout=400, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir()) == ["0", "1"]
    for job, alpha in (("0", 1.0), ("1", 1.5)):
        assert OmegaConf.load(sweep / job / "config.yaml").loss.alpha == alpha
        assert any((sweep / job / "tensorboard").iterdir())
        model, meta = load_checkpoint(sweep / job / "checkpoints" / "last.pt")
        assert meta["step"] == 4 and meta["obj_ids"] == [3, 7] and meta["image_size"] == 64
        assert (meta["width"], meta["height"], meta["view_level"]) == (64, 48, 1)
        assert model.num_classes == 2 and model.num_inplanes == 5


@pytest.mark.slow  # torchrun starts two training processes
@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch without distributed support")
def test_torchrun_two_cpu_processes(tmp_path, toy_root):
    run_dir = tmp_path / "ddp"
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m",
               "ssd6d.train", "+exp=demo", f"data.root={toy_root}", "data.obj_ids=null", f"hydra.run.dir={run_dir}",
               "device=cpu", *TINY_OVERRIDES]
    done = subprocess.run(command, cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True, timeout=400, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 process(es) on cpu" in done.stdout
    assert read_checkpoint(run_dir / "checkpoints" / "last.pt")["step"] == 4
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ddp"]  # rank 1 wrote nothing of its own


def test_training_with_a_test_split_detects_and_evaluates_it(tmp_path, toy_root):
    from ssd6d.data.bop import load_models
    from ssd6d.data.synthetic_dataset import write_synthetic_dataset
    from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator

    config = SceneConfig(width=64, height=48, max_objects=2, distance_range=(0.3, 0.5), min_visib_pixels=10)
    root = write_synthetic_dataset(tmp_path / "data", SceneGenerator(load_models(toy_root), config), 2, seed=5,
                                   split="test", progress=False)
    test = f"test={{root: {root}, split: test}}"
    (tmp_path / "run").mkdir()
    decoding = ["infer.score_threshold=0.0", "infer.top_k=2"]
    train(compose_train([f"data.root={toy_root}", *TINY_OVERRIDES, test, *decoding, "refine=none"]), tmp_path / "run")
    assert len(read_results_csv(tmp_path / "run" / "test" / "results.csv")) == 4  # 2 per image at threshold 0
    assert (tmp_path / "run" / "test" / "eval" / "metrics.md").is_file()
    assert len(list((tmp_path / "run" / "test" / "overlays").glob("*.png"))) == 2
