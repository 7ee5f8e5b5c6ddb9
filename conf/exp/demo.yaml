# @package _global_
# A CPU-sized run: python -m ssd6d.train +exp=demo   (the three LM-O models shipped in ssd6d/assets)
# ImageNet EfficientNet-Lite0 (frozen; trained: its extra layers and two-layer heads) at 128 px, coarse
# views (level 1 hemisphere: 25 views), in-plane -30..30 every 15 (5 bins), batches composed from a level-2
# view bank (89 views, so views between the label views are seen too); views and in-plane angles decided by
# a head that sees each box (model.box_pose). docs/view_accuracy.md: what each of these choices did to the
# validation view accuracy at the same budget.
defaults:
  - /dataset: demo       # the three LM-O models shipped in ssd6d/assets (conf/dataset/demo.yaml)
  - override /model: lite0
  - override /optim: adam_cosine
  - override /infer: top20  # both tests' decoding: score 0.3, the top 20 (conf/infer/top20.yaml)

views:
  level: 1
  inplane_min_deg: -30.0
  inplane_max_deg: 30.0
  inplane_step_deg: 15.0

data:
  val_images: 48         # full 3D renders (training batches are composed from the view bank)
  width: 160
  height: 120
  scene:
    max_objects: 4       # more instances per picture: more positives per step for the same compute
    distance_range: [0.3, 0.6]
    min_visib_pixels: 20
  compose:
    bank_view_level: 2
    num_lights: 2
    # its test scenes are synthetic renders: none of the real-photo randomization (+exp=lmo_cpu has it)
    background_color_jitter: 0.0
    procedural_background_p: 0.0
    max_distractors: 0

augment:
  gamma_p: 0.0
  motion_blur_p: 0.0
  jpeg_p: 0.0

model:
  image_size: 128
  trainable_stages: 0    # frozen: three times the steps of fine-tuning its last four stages, as accurate per step
  head_channels: 128
  box_pose: crop         # the pool's views from each box cut out at 96 px (ssd6d.model.box_pose): validation view
                         # accuracy 0.17 -> 0.42 (docs/view_accuracy.md)
  ssd_pose: false        # so the SSD heads predict classes and boxes only: a step 16 % cheaper, the same figures
                         # at 1400 steps within their spread (docs/view_accuracy.md, 2026-12-25)

# Sized for two CPU cores: one intra-op thread for the step, the other core composes the next batch (and a
# loader worker renders the validation scenes once). With two threads each step waits on a busy core.
torch_threads: 1

optim:
  optimizer:
    lr: 1.0e-3

train:
  steps: 1400            # the cosine schedule's length: what 12 minutes allow on two quiet cores (2.1 steps/s)
  batch_size: 8
  num_workers: 1        # renders the validation scenes (training batches are composed in this process)
  log_every: 10
  val_every: 250
  checkpoint_every: 250
  max_minutes: 12

demo:                    # python -m ssd6d.demo (make demo): train, then test on held-out synthetic scenes
  run_dir: null          # null = runs/demo/<time>
  test_images: 24        # detected (the infer group), refined and verified as the refine group says (rgb)
  test_width: 640        # their render size: LM-O's Kinect (data.width x data.height, 160 x 120, is the same
  test_height: 480       # camera scaled down, for fast training): the network input is the same, the
                         # refinement sees 4x the pixels
  real_frames:           # then the shipped LM-O checkpoint on three real LM-O frames (ssd6d/assets/lmo_frames)
    checkpoint: lmo      # a shipped name or a path; null = skip
    refine: rgb          # the mode for these frames (none | rgb): ~20 s a frame (+ ~80 s once to build the 8
                         # objects' templates). Decoding and the refinement's settings are the ones the
                         # checkpoint stores (docs/lmo_cpu.md: on the 20 real frames AR_MSPD 0.244 against
                         # 0.115 with none)
