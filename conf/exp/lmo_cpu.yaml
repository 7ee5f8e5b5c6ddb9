# @package _global_
# The 8 Occluded-LineMOD objects, from their models only, in under two hours on two CPU cores:
#   python -m ssd6d.train +exp=lmo_cpu data.root=/path/to/bop/lmo
# (the models/ of any BOP LM-O copy; no real image is used for training or to choose the checkpoint:
# best.pt is chosen on held-out synthetic renders). ImageNet EfficientNet-Lite0, frozen, with two-layer
# heads and a box pose head (each box's view and in-plane angle per object, and its corrected corners from a
# finer branch of its own),
# at 256 px on 320 x 240 tiles of the camera (detection tiles test images the same way); batches
# composed from a level-2 view bank under randomized lights and materials, over randomized backgrounds with
# distractors (conf/data/composed.yaml), half of them with their objects gathered so they hide each other;
# boxes of the whole objects (data.box: whole, the default). Resumable: resume=<run dir>.
# docs/lmo_cpu.md: the shipped checkpoint (ssd6d/assets/checkpoints/lmo.pt), its curves and real-frame scores.
defaults:
  - /dataset: lmo         # LM-O's eight objects, its camera and test split (conf/dataset/lmo.yaml)
  - /test: dataset        # then the best checkpoint on its real test split (conf/test/dataset.yaml)
  - override /model: lite0
  - override /optim: adam_cosine

views:
  level: 1                # 25 views on the hemisphere; the refinement does the rest
  inplane_step_deg: 15.0  # -45..45: 7 bins

data:
  val_images: 64
  width: 640              # LM-O's Kinect (the dataset's camera.json, conf/dataset/lmo.yaml) ...
  height: 480
  tiles: 3                # ... of which the centre 320 x 240 tile of a 3 x 3 grid is rendered, resized to 256 x 256:
                          # objects twice the size in the network input; detection tiles test images the same way
  scene:
    min_objects: 2
    max_objects: 6        # LM-O scenes are cluttered
    distance_range: [0.6, 1.5]   # a tabletop Kinect's range (BOP's LM-O test depths: 0.35-1.5 m)
    min_visib_fract: 0.1  # LM-O's targets go down to 0.1 visible (BOP's rule); a third of them under 0.5
    min_visib_pixels: 30
    cluster_p: 0.5        # half the scenes gather their objects, so they hide each other as on LM-O's table: of the
                          # composed instances 34 % are under half visible (without: 23 %, and of those wholly in
                          # the tile 7 %, now 18 %); LM-O's 20 real frames: 22 % of the targets
  compose:
    bank_view_level: 2    # 89 views: appearances between the label views are seen too
    num_lights: 4
    max_lights: 3
    material_jitter: true

model:
  image_size: 256
  trainable_stages: 0
  head_channels: 128
  box_pose: crop          # the pool's views from each box cut out at 96 px, one set of outputs per object, and
  box_pose_per_class: true  # the box corrected by the same head (the translation comes from it): on held-out
  box_refine: true        # cluttered scenes approx. AR_MSSD top 0.048 -> 0.083, pool's best 0.226 -> 0.280, chosen
                          # 0.282 -> 0.312 against the SSD heads' views (docs/lmo_cpu.md, 2026-12-20)
  box_refine_features: fine  # the correction from a branch of its own (the two finest maps at 12 x 12, the box drawn
                          # in): held-out synthetic depth err with the GT rotation 0.071 / 0.071 / 0.087 -> 0.050 / 0.061
                          # / 0.066 (occluded / cluttered / third set; docs/lmo_cpu.md, 2026-12-24)
  scales: null            # SSD's 0.1..0.9: LM-O objects are 30-140 px of a 256 px tile

torch_threads: 1

optim:
  optimizer:
    lr: 1.0e-3

train:
  steps: 4000          # 2600 until 2026-12-19 (validation view accuracy still rising at its end)
  batch_size: 8
  num_workers: 1
  log_every: 20
  val_every: 500
  checkpoint_every: 250
  max_minutes: 120     # a cap: 4000 steps took 76 min on 2026-12-24's two cores with the box correction's own branch,
                       # 66 min on 2026-12-20's shared with other work (1.0 steps/s; the SSD heads alone: 42 min at
                       # 1.6-1.9 steps/s), ~110 min on 2026-12-17's

infer:                 # the test stage's decoding (conf/infer/), stored in the checkpoint
  score_threshold: 0.1 # a floor, not an operating point: it keeps 99 % of the true positives on held-out
                       # synthetic LM-O scenes (their 1st percentile score is 0.09); F1 sweeps its own threshold
  max_per_class: 2     # LM-O shows each object once: a class's clutter cannot crowd the others out of ...
  top_k: 20            # ... the 20 a frame that the refinement costs time for (3 per object gains only on held-out
                       # targets that share their image with a twin of their object; docs/lmo_cpu.md, 2026-12-24)

refine:                # the test stage's refinement (conf/refine/), stored in the checkpoint
  rescore: true        # detections scored by network score x their pose's verification: on the same synthetic
                       # scenes AR_MSSD 0.331 -> 0.343, AR_MSPD 0.577 -> 0.588, detection F1 0.886 -> 0.884
                       # The rest are conf/refine's defaults, chosen on these held-out sets (docs/lmo_cpu.md, 2026-12-24,
                       # third stop): the refinement's prior leaves the rotation free (1 rad), holds the image position
                       # (0.05 m at the depth) and leaves the depth all but free (0.3 m), with no depth search by
                       # verification after it (chosen approx. AR_MSSD over the three sets' 545 targets 0.398 -> 0.491);
                       # the chosen pose's polish keeps its 4 narrow rounds on sharper edges.
