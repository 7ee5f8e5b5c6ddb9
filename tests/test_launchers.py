"""Sweeps on an existing engine: ``hydra/launcher=slurm`` (hydra-submitit-launcher) and ``hydra/launcher=local``
(hydra-joblib-launcher), conf/hydra/launcher/. The Slurm config composes to the values it documents and a
``python -m ssd6d.train -m hydra/launcher=slurm`` sweep turns into the sbatch array submitit would submit (a
stand-in ``sbatch`` keeps the script); the local launcher runs a 2-job multirun in two worker processes at
once, and (slow) a 2-job ``python -m ssd6d.evaluate`` sweep of a toy dataset end to end. Subprocesses."""

import json
import os
import stat
import subprocess
import sys

import numpy as np
import pytest
import trimesh
import yaml
from hydra import compose, initialize_config_dir

from ssd6d.configs import CONF_DIR

pytest.importorskip("hydra_plugins.hydra_submitit_launcher", reason="needs pip install '.[launchers]'")
pytest.importorskip("hydra_plugins.hydra_joblib_launcher", reason="needs pip install '.[launchers]'")

SLURM_TARGET = "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher"
JOBLIB_TARGET = "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher"


def launcher_config(overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=overrides, return_hydra_config=True).hydra.launcher


def subprocess_env(**extra):
    return dict(os.environ, OMP_NUM_THREADS="1", PYOPENGL_PLATFORM="egl", HYDRA_FULL_ERROR="1", **extra)


def test_slurm_launcher_composes_to_its_documented_defaults():
    launcher = launcher_config(["hydra/launcher=slurm", "+exp=demo"])
    assert launcher._target_ == SLURM_TARGET
    assert launcher.partition is None and launcher.account is None  # the cluster's defaults
    assert (launcher.timeout_min, launcher.nodes, launcher.tasks_per_node, launcher.gpus_per_node) == (720, 1, 1, 1)
    assert (launcher.cpus_per_task, launcher.mem_gb, launcher.array_parallelism) == (8, 32, 16)
    assert launcher.max_num_timeout == 0
    # the plugin's fields we leave alone stay the plugin's (our file builds on submitit_slurm, not beside it)
    assert launcher.submitit_folder.startswith("runs/multirun/") and launcher.submitit_folder.endswith("/.submitit/%j")
    assert launcher.signal_delay_s == 120

    launcher = launcher_config(["hydra/launcher=slurm", "hydra.launcher.partition=gpu",
                                "hydra.launcher.timeout_min=60"])
    assert (launcher.partition, launcher.timeout_min) == ("gpu", 60)


def test_local_launcher_composes_to_joblib_with_two_jobs():
    launcher = launcher_config(["hydra/launcher=local"])
    assert launcher._target_ == JOBLIB_TARGET
    assert launcher.n_jobs == 2 and launcher.prefer == "processes"


@pytest.mark.slow  # a subprocess composes and submits the sweep
def test_slurm_sweep_of_train_becomes_one_sbatch_array(tmp_path):
    """``python -m ssd6d.train -m hydra/launcher=slurm ...`` as on a login node, with an ``sbatch`` that keeps
    the script it is given and refuses it: the array, resources and command are those of the config."""
    bin_dir, script = tmp_path / "bin", tmp_path / "submitted.sh"
    bin_dir.mkdir()
    for name, text in (("sbatch", 'cp "$1" "$KEEP_SBATCH_SCRIPT"\necho "sbatch: error: a test, not a cluster" >&2\nexit 1'),
                       ("srun", "exit 1")):  # submitit looks for srun to tell a Slurm node
        (bin_dir / name).write_text(f"#!/bin/sh\n{text}\n")
        (bin_dir / name).chmod((bin_dir / name).stat().st_mode | stat.S_IEXEC)
    sweep = tmp_path / "multirun"
    command = [sys.executable, "-m", "ssd6d.train", "-m", "hydra/launcher=slurm", "hydra.launcher.partition=gpu",
               "+exp=demo", "loss.alpha=1.0,1.5", f"hydra.sweep.dir={sweep}"]
    env = subprocess_env(KEEP_SBATCH_SCRIPT=str(script), PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode != 0 and "a test, not a cluster" in done.stderr, done.stderr[-3000:]
    text = script.read_text()
    for line in ("#SBATCH --partition=gpu", "#SBATCH --time=720", "#SBATCH --gpus-per-node=1",
                 "#SBATCH --cpus-per-task=8", "#SBATCH --mem=32GB", "#SBATCH --nodes=1", "#SBATCH --ntasks-per-node=1",
                 "#SBATCH --array=0-1%2", "#SBATCH --job-name=train"):  # %: at most min(16, 2 jobs) at once
        assert line in text.splitlines(), f"{line!r} not in the sbatch script:\n{text}"
    assert f"-m submitit.core._submit {sweep}/.submitit/" in text


@pytest.fixture(scope="module")
def toy_results(tmp_path_factory):
    """A 2-image BOP test split of one box (no depth) and two results files: its ground truth, and the
    ground truth moved 5 cm (twice the box's diameter: nothing is recalled)."""
    from ssd6d.data.bop import PoseEstimate, load_frames, object_model_from_mesh, write_results_csv
    from ssd6d.data.synthetic_dataset import write_synthetic_dataset
    from ssd6d.data.synthetic_scenes import SceneConfig, SceneGenerator

    root = tmp_path_factory.mktemp("launchers")
    mesh = trimesh.creation.box(extents=(0.08, 0.05, 0.03))
    mesh.visual.vertex_colors = np.tile([60, 200, 90, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    config = SceneConfig(width=64, height=48, min_objects=1, max_objects=1, distance_range=(0.3, 0.5),
                         min_visib_fract=0.5)
    dataset = write_synthetic_dataset(root / "toy", SceneGenerator({1: object_model_from_mesh(1, mesh)}, config),
                                      num_images=2, seed=3, split="test", progress=False, with_depth=False)
    truth = [PoseEstimate(f.scene_id, f.im_id, g.obj_id, 1.0, g.R, g.t)
             for f in load_frames(dataset, "test") for g in f.instances]
    moved = [PoseEstimate(e.scene_id, e.im_id, e.obj_id, 1.0, e.R, e.t + np.array([0.05, 0.0, 0.0])) for e in truth]
    write_results_csv(root / "truth.csv", truth)
    write_results_csv(root / "moved.csv", moved)
    return dataset, root / "truth.csv", root / "moved.csv"


# A Hydra app on conf/evaluate.yaml whose job only records itself: the joblib launcher without the cost of
# importing torch in every worker. Each job sleeps, so jobs that ran at once have overlapping times.
RECORDING_APP = """
import json, os, sys, time
import hydra
from ssd6d.configs import CONF_DIR

@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="evaluate")
def main(cfg):
    start = time.time()
    time.sleep(1.5)
    os.makedirs(cfg.out_dir, exist_ok=True)
    record = dict(pid=os.getpid(), results=cfg.results, start=start, end=time.time())
    with open(os.path.join(cfg.out_dir, "job.json"), "w") as f:
        json.dump(record, f)

if __name__ == "__main__":
    print(f"launcher pid {os.getpid()}", flush=True)
    main()
"""


def test_local_launcher_runs_two_jobs_at_once_in_worker_processes(tmp_path):
    (tmp_path / "app.py").write_text(RECORDING_APP)
    sweep = tmp_path / "multirun"
    command = [sys.executable, "app.py", "-m", "hydra/launcher=local", "dataset_root=unused", "results=a.csv,b.csv",
               "out_dir=${hydra:runtime.output_dir}", f"hydra.sweep.dir={sweep}"]
    done = subprocess.run(command, cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    launcher_pid = int(done.stdout.split("launcher pid ")[1].split()[0])
    jobs = [json.loads((sweep / job / "job.json").read_text()) for job in ("0", "1")]
    assert [job["results"] for job in jobs] == ["a.csv", "b.csv"]
    assert len({launcher_pid, jobs[0]["pid"], jobs[1]["pid"]}) == 3  # two worker processes
    assert max(job["start"] for job in jobs) < min(job["end"] for job in jobs)  # at the same time


@pytest.mark.slow  # three processes import torch: ~30 s on two quiet cores, over a minute on busy ones
def test_local_launcher_runs_a_two_job_evaluate_sweep(tmp_path, toy_results):
    dataset, truth, moved = toy_results
    sweep = tmp_path / "multirun"
    command = [sys.executable, "-m", "ssd6d.evaluate", "-m", "hydra/launcher=local", f"dataset_root={dataset}",
               f"results={truth},{moved}", "out_dir=${hydra:runtime.output_dir}", f"hydra.sweep.dir={sweep}"]
    done = subprocess.run(command, cwd=tmp_path, env=subprocess_env(), capture_output=True, text=True, timeout=300,
                          check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Joblib.Parallel(n_jobs=2" in done.stdout + done.stderr  # the joblib launcher, both jobs at once
    assert yaml.safe_load((sweep / "multirun.yaml").read_text())["hydra"]["launcher"]["_target_"] == JOBLIB_TARGET
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir()) == ["0", "1"]
    for job, results, recall in (("0", truth, 1.0), ("1", moved, 0.0)):
        assert f"results={results}" in (sweep / job / ".hydra" / "overrides.yaml").read_text()
        bop = json.loads((sweep / job / "metrics.json").read_text())["bop"]
        assert (bop["AR_MSSD"], bop["AR_MSPD"], bop["estimates_evaluated"]) == (recall, recall, 2)
        assert (sweep / job / "metrics.md").is_file() and any((sweep / job / "plots").glob("*.png"))
