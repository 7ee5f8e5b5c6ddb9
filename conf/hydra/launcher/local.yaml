# Jobs of a sweep in parallel on this machine (hydra-joblib-launcher; pip install 'ssd6d[launchers]'):
#   python -m ssd6d.train -m hydra/launcher=local hydra.launcher.n_jobs=4 +exp=demo loss.alpha=1.0,1.5
# Each job runs in its own worker process; outputs as with the default (sequential) launcher:
# <hydra.sweep.dir>/<job number>/. Every field: hydra_plugins.hydra_joblib_launcher.config.JoblibLauncherConf.
defaults:
  - joblib

n_jobs: 2                # jobs at once (-1 = one per CPU core); each job has its own threads and workers
