# python -m ssd6d.train data.root=/path/to/bop/lmo             small backbone, online synthetic renders
# python -m ssd6d.train +exp=linemod data.root=/path/to/bop/lm  the paper's settings (InceptionV4 at 299)
# python -m ssd6d.train +exp=demo                              a few CPU minutes
# python -m ssd6d.train -m +exp=demo loss.alpha=1.0,1.5         a sweep: runs/multirun/<time>/<job number>/
# torchrun --nproc_per_node=2 -m ssd6d.train +exp=demo         DistributedDataParallel (gloo on CPU, nccl on GPU)
# python -m ssd6d.train +exp=demo resume=runs/<time>           continue a run (a run directory or a .pt file)
# An experiment picks its dataset (conf/dataset/{lm,lmo,icmi,demo}.yaml: root, object ids, names, camera, test
# split), and so can the command line (+dataset=lmo; dataset=icmi over an experiment's); without one, data.root
# (and data.obj_ids, data.camera) name it.
defaults:
  - data: composed
  - views: default    # the (view, in-plane) classes (conf/views/): labels, scenes, checkpoint meta
  - model: small
  - loss: ssd6d
  - optim: adam
  - augment: photometric
  - infer: default    # the test stage's decoding: thresholds, NMS, pool size (conf/infer/)
  - refine: rgb       # the test stage's refinement and verification (conf/refine/)
  - paths: default    # the cache folder of view banks, reference tables and templates (conf/paths/)
  - override hydra/output: ssd6d   # the run directory (conf/hydra/output/ssd6d.yaml)
  - _self_

seed: 0
device: auto          # auto = the GPU when there is one; cpu, cuda, cuda:1, ...
torch_threads: null   # intra-op CPU threads of the training process (null = the cores not busy at start); on a
                      # small CPU shared with loader workers, 1 avoids threads waiting on a busy core
resume: null          # a run directory (its checkpoints/last.pt) or a checkpoint file; optim and train
                      # settings may change (printed), model, labels and data settings must match
init_weights: null    # a checkpoint (a path or a shipped name, e.g. lmo) whose network weights the run starts from:
                      # a fine-tune; the optimiser, schedule and step start anew, the architecture and labels must match
test: null            # after training, detect (the infer group) + refine (the refine group) + evaluate a BOP
                      # split (conf/exp/lmo.yaml)

train:
  steps: 20000
  batch_size: 16      # per process
  num_workers: 2      # DataLoader processes (they render the online scenes)
  log_every: 20
  val_every: 500
  checkpoint_every: 500
  max_minutes: null   # stop (validate, checkpoint) after this many minutes
  monitor: val/mean_accuracy   # the returned score and the best.pt criterion (any val/ metric)
  monitor_mode: max
  grad_clip_norm: null
  score_threshold: 0.5         # for the validation detections (precision, recall, F1, pictures)
  num_pictures: 4
  progress: true

hydra:
  run:
    dir: runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
