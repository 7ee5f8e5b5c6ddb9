# @package hydra
# Where every ssd6d command writes, chosen by its defaults list (override hydra/output: ssd6d): its out_dir (train
# and synth, which have none, set hydra.run.dir themselves; detect checks it writable first), and sweeps as
# Hydra places them. The commands run where they were started (hydra.job.chdir unset: no chdir under the
# version_base="1.3" every @hydra.main names; a group cannot set it, Hydra's own null wins), so relative paths
# mean what they say.
run:
  dir: ${out_dir}
sweep:
  dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
  subdir: ${hydra.job.num}
