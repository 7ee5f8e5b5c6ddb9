# Each job of a sweep as a Slurm job (hydra-submitit-launcher; pip install 'ssd6d[launchers]'):
#   python -m ssd6d.train -m hydra/launcher=slurm hydra.launcher.partition=gpu +exp=lmo data.root=... loss.alpha=1.0,1.5
# One GPU per job (device=auto takes it). The jobs' logs: <hydra.sweep.dir>/.submitit/<job id>/; their runs,
# as locally, <hydra.sweep.dir>/<job number>/ (python -m ssd6d.sweeps collects them). Slurm stops a job at
# timeout_min: set train.max_minutes below it, so the run validates and checkpoints first (resume= goes on).
# Every field: hydra_plugins.hydra_submitit_launcher.config.SlurmQueueConf (qos, constraint, gres, setup, ...).
defaults:
  - submitit_slurm

partition: null          # null = the cluster's default partition; e.g. hydra.launcher.partition=gpu
account: null
timeout_min: 720         # minutes before Slurm ends a job (12 h)
nodes: 1
tasks_per_node: 1        # one process per job (DistributedDataParallel is torchrun's, not submitit's)
gpus_per_node: 1
cpus_per_task: 8         # DataLoader workers and view-bank render processes beside the training process
mem_gb: 32
array_parallelism: 16    # jobs of the sweep running at once
max_num_timeout: 0       # no resubmission after a timeout (a resubmitted job would start from step 0)
