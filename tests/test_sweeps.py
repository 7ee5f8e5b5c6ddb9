"""ssd6d.sweeps: hand-written job folders with known scalars (final and best values), missing events, bad
input; and a real tiny 2-job multirun of ``python -m ssd6d.train -m`` collected end to end."""

import csv
import functools
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from torch.utils.tensorboard import SummaryWriter
from training.toy_bop import TINY_OVERRIDES, write_toy_bop_root

from ssd6d.model.checkpoint import read_checkpoint
from ssd6d.sweeps import collect_sweep, main, sweep_table, swept_params


@functools.cache
def tiny_multirun(base: Path) -> Path:
    """A 2-job multirun (loss.alpha=1.0,1.5) of 4 tiny steps each, made once per test session under ``base``."""
    work = base / "tiny_multirun"
    work.mkdir(exist_ok=True)
    root, sweep = write_toy_bop_root(work / "toy_bop"), work / "multirun"
    command = [
        sys.executable,
        "-m",
        "ssd6d.train",
        "-m",
        "+exp=demo",
        f"data.root={root}",
        "data.obj_ids=null",
        "loss.alpha=1.0,1.5",
        f"hydra.sweep.dir={sweep}",
        *TINY_OVERRIDES,
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYOPENGL_PLATFORM="egl", HYDRA_FULL_ERROR="1")
    done = subprocess.run(
        command, cwd=work, env=env, capture_output=True, text=True, timeout=400, check=False
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return sweep


def write_job(
    sweep: Path, name: str, overrides: list[str], config: dict, scalars: dict[str, list[float]] | None
):
    """A job folder like train writes: config.yaml, .hydra/overrides.yaml, tensorboard/ with ``scalars``
    logged at steps 10, 20, ..."""
    job = sweep / name
    (job / ".hydra").mkdir(parents=True)
    (job / "config.yaml").write_text(yaml.safe_dump(config))
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if scalars is not None:
        with SummaryWriter(str(job / "tensorboard")) as writer:
            for tag, values in scalars.items():
                for i, value in enumerate(values):
                    writer.add_scalar(tag, value, 10 * (i + 1))
    return job


CONFIG = {
    "loss": {"alpha": 1.5, "beta": 2.5, "gamma": 1.5},
    "augment": {"_target_": "torch.nn.Identity"},
    "train": {"monitor": "val/f1"},
}


@pytest.fixture
def hand_sweep(tmp_path):
    sweep = tmp_path / "sweep"
    for name, beta, f1, loss in (
        ("0", 2.0, [0.2, 0.5, 0.4], [3.0, 1.0, 2.0]),
        ("1", 3.0, [0.1, 0.3], [2.5, 2.0]),
    ):
        config = {**CONFIG, "loss": {**CONFIG["loss"], "beta": beta}}
        write_job(
            sweep,
            name,
            ["+exp=demo", f"loss.beta={beta}", "augment=none", "hydra.verbose=true"],
            config,
            {"val/f1": f1, "val/loss_total": loss, "loss/total": [9.0, 8.0, 7.0]},
        )
    return sweep


def test_rows_hold_overrides_config_params_and_final_and_best_metrics(hand_sweep):
    rows = collect_sweep(hand_sweep)
    assert [r["job"] for r in rows] == ["0", "1"]
    first, second = rows
    assert (first["loss.beta"], second["loss.beta"]) == (2.0, 3.0)
    assert first["loss.alpha"] == 1.5 and first["loss.gamma"] == 1.5  # from config.yaml, not overridden
    assert first["exp"] == "demo" and first["augment"] == "none"  # group choices by name, not contents
    assert "hydra.verbose" not in first
    assert first["val/f1"] == pytest.approx(0.4) and first["val/f1 (best)"] == pytest.approx(0.5)
    assert first["val/loss_total"] == pytest.approx(2.0) and first["val/loss_total (best)"] == pytest.approx(
        1.0
    )
    assert second["val/f1 (best)"] == pytest.approx(0.3) and second["step"] == 20 and first["step"] == 30
    assert "loss/total" not in first  # training scalars are not validation metrics


def test_table_shows_only_the_swept_parameters(hand_sweep):
    rows = collect_sweep(hand_sweep)
    assert swept_params(rows) == ["loss.beta"]
    lines = sweep_table(rows, "val/f1").splitlines()
    assert lines[0] == "| job | loss.beta | val/f1 | val/f1 (best) | step |"
    assert lines[2] == "| 0 | 2.0 | 0.4 | 0.5 | 30 |"
    with pytest.raises(ValueError, match=r"no job logged 'val/recall'.*'val/f1', 'val/loss_total'"):
        sweep_table(rows, "val/recall")
    with pytest.raises(ValueError, match="must be a val/ TensorBoard tag"):
        sweep_table(rows, "loss.beta")


def test_a_job_without_events_keeps_its_row_with_metrics_missing(hand_sweep):
    write_job(
        hand_sweep,
        "2",
        ["+exp=demo", "loss.beta=4.0", "augment=none"],
        {**CONFIG, "loss": {**CONFIG["loss"], "beta": 4.0}},
        None,
    )
    rows = collect_sweep(hand_sweep)
    assert rows[2]["loss.beta"] == 4.0 and "val/f1" not in rows[2]
    assert sweep_table(rows, "val/f1").splitlines()[-1] == "| 2 | 4.0 | n/a | n/a | n/a |"


def test_jobs_sort_by_number_and_bad_folders_are_named(tmp_path):
    for name in ("10", "2"):
        write_job(tmp_path / "s", name, [f"loss.alpha={name}"], CONFIG, {"val/f1": [0.1]})
    assert [r["job"] for r in collect_sweep(tmp_path / "s")] == ["2", "10"]
    with pytest.raises(FileNotFoundError, match="no_such_sweep does not exist"):
        collect_sweep(tmp_path / "no_such_sweep")
    (tmp_path / "empty" / "junk").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"empty: no job folders"):
        collect_sweep(tmp_path / "empty")
    bad = write_job(tmp_path / "bad", "0", [], CONFIG, None)
    (bad / ".hydra" / "overrides.yaml").write_text("just: a mapping\n")
    with pytest.raises(ValueError, match=r"overrides.yaml: expected a list of 'key=value'"):
        collect_sweep(tmp_path / "bad")


@pytest.mark.slow  # a subprocess trains two jobs; the hand-made sweeps above check the collection itself
def test_a_real_tiny_multirun_collects_one_row_per_job(tmp_path_factory, capsys):
    sweep = tiny_multirun(tmp_path_factory.getbasetemp())
    rows = collect_sweep(sweep)
    assert [(r["job"], r["loss.alpha"], r["loss.beta"]) for r in rows] == [("0", 1.0, 2.5), ("1", 1.5, 2.5)]
    for row in rows:
        assert math.isfinite(row["val/mean_accuracy"]) and 0.0 <= row["val/mean_accuracy"] <= 1.0
        assert row["step"] == 4  # train.steps=4, validated at the end
        # the best value the trainer itself kept (best.pt) is the best one read back from TensorBoard
        best = read_checkpoint(Path(row["run_dir"]) / "checkpoints" / "best.pt")["extra"]["best"]
        assert row["val/mean_accuracy (best)"] == pytest.approx(best)

    table = main([str(sweep)])  # the CLI: default metric = the jobs' train.monitor
    assert (
        table.splitlines()[0] == "| job | loss.alpha | val/mean_accuracy | val/mean_accuracy (best) | step |"
    )
    assert table in capsys.readouterr().out and table in (sweep / "sweep.md").read_text()
    with (sweep / "sweep.csv").open() as f:
        saved = list(csv.DictReader(f))
    assert [float(r["loss.alpha"]) for r in saved] == [1.0, 1.5]
    assert [float(r["val/mean_accuracy"]) for r in saved] == pytest.approx(
        [r["val/mean_accuracy"] for r in rows]
    )
