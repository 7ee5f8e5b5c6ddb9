"""Each command's run directory (conf/hydra/output/ssd6d.yaml, and the commands that set their own): where
Hydra writes its log and .hydra/ folder, and train its checkpoints. The commands never change directory."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import ssd6d.inputs  # noqa: F401  (registers ${ssd6d_writable_dir:})
from ssd6d.configs import CONF_DIR

NOW = "${now:%Y-%m-%d_%H-%M-%S}"
HYDRA_SWEEP = {"dir": "multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}", "subdir": "${hydra.job.num}"}
RUN_DIRS = {  # command: (its required settings, run.dir, sweep)
    "train": ([], f"runs/{NOW}", {"dir": f"runs/multirun/{NOW}", "subdir": "${hydra.job.num}"}),
    "synth": (["dataset_root=a", "out_dir=b"], f"runs/synth/{NOW}", HYDRA_SWEEP),
    "detect": (["checkpoint=x", "input=y"], "${ssd6d_writable_dir:${out_dir}}", HYDRA_SWEEP),
    "evaluate": (["dataset_root=a", "results=r"], "${out_dir}", HYDRA_SWEEP),
    "diagnose": (["checkpoint=x", "dataset_root=a"], "${out_dir}", HYDRA_SWEEP),
}


@pytest.mark.parametrize("command", sorted(RUN_DIRS))
def test_each_command_writes_to_its_run_directory_and_stays_where_it_started(command, tmp_path):
    required, run_dir, sweep = RUN_DIRS[command]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(command, overrides=required, return_hydra_config=True)
    hydra = OmegaConf.to_container(cfg.hydra, resolve=False)
    assert (hydra["run"]["dir"], hydra["sweep"]) == (run_dir, sweep)
    assert not hydra["job"]["chdir"]  # null: no chdir under version_base 1.3
    if "out_dir" in run_dir:
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(command, overrides=[*required, f"out_dir={tmp_path}"], return_hydra_config=True)
        assert cfg.hydra.run.dir == str(tmp_path)
